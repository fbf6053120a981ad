"""Batch trajectory estimation: one body pose per output window, all windows at once.

Solves the robust nonlinear least-squares problem (a factor graph on a chain)

    min_x  sum_(k, j) rho(|r_kj|^2) + sum_k |e_k|^2 + sum_k |a_k|^2

over the states x_k of the N windows: body position t (m) and rotation R in the camera frame
(p_cam = R p_body + t), their rates v (m/s) and w (rad/s, camera frame) and, under the
constant-acceleration prior, their second derivatives a (m/s^2) and alpha (rad/s^2, camera frame).

- r_kj = W_kj (u_kj - uv_kj): LED j's identified centroid (px) against its prediction
  u_kj = project(R_k p_j + t_k) through the camera model (any lens of ``evproc.kernels.camera``),
  whitened by its pixel noise: covariance sigma_kj^2 I + m_kj m_kj^T + q_kj q_kj^T (an isotropic
  part and two along image directions m_kj, q_kj), W = L^-1 with L L^T the covariance (2 x 2
  Cholesky; W^T W is the covariance's inverse). A blob that merged LED j with a neighbour i
  (``partner``) is the event-weighted mean of both LEDs' light: with i's share s_kj of its events,
  u_kj = (1 - s_kj) project(R_k p_j + t_k) + s_kj project(R_k p_i + t_k). rho is the Huber or
  Cauchy loss (iteratively reweighted, Triggs et al. 2000, Sec. 3.3).
- e_k: the motion prior between windows k and k+1, an exactly sparse Gaussian-process prior: per
  axis e = Q^-1/2 (s_(k+1) - Phi s_k) with s = (p, p', ..., p^(K-1)) the K derivatives of the state
  and white noise of PSD q on the K-th, Phi_ij = dt^(j-i) / (j-i)! (j >= i) and
  Q_ij = q dt^(2K-1-i-j) / ((2K-1-i-j) (K-1-i)! (K-1-j)!) (i, j from 0). K = 2 is the
  white-noise-on-acceleration ("constant velocity") prior of Barfoot, Tong & Sarkka (RSS 2014,
  eq. 11, 14); K = 3 the white-noise-on-jerk ("constant acceleration") prior of Tang, Yoon &
  Barfoot (RA-L 2019; its Q and Phi are this K = 3 case). p is the position and, for attitude,
  p_(k+1) - p_k is replaced by log(R_(k+1) R_k^T) (so(3)), the rates taken in the camera frame: a
  global-variable approximation of the local-variable SE(3) priors (Anderson & Barfoot, IROS
  2015; Tang et al. 2019), close where a window's rotation is a few degrees.
- a_k: a weak prior of every state on its initial value (sigmas ``anchor_*``) that keeps what the
  LEDs leave unobserved well posed; it is orders of magnitude weaker than the measurements. Padding
  windows (``anchored`` False) have none: the prior alone determines them.

Each factor touches one window or two neighbours, so the Gauss-Newton information matrix is
block tridiagonal (12 x 12 or 18 x 18 blocks) and each Levenberg-Marquardt step is one
block-Thomas solve (``evproc.kernels.banded``): cost linear in N. Rotations are perturbed on the left, R <- exp(d) R;
Jacobians are forward-mode derivatives of the residuals at d = 0. Static shapes: N windows and L
LEDs are padded and masked by the caller (a masked measurement contributes nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from evproc.kernels import banded, so3
from evproc.kernels.camera import Camera, project

MOTION_ORDER = {"constant_velocity": 2, "constant_acceleration": 3}
"""K of each motion prior: the white noise drives the K-th derivative of position and attitude."""


def state_dim(motion: str) -> int:
    """Tangent dimension of one window's state: (dt, dphi, dv, dw[, da, dalpha]), 3 each."""
    return 6 * MOTION_ORDER[motion]


@dataclass(frozen=True)
class BatchSettings:
    """Static settings of the solver (one compiled program per value)."""

    motion: Literal["constant_acceleration", "constant_velocity"] = "constant_acceleration"
    """Motion prior between windows: white noise on jerk (18-D state per window) or on
    acceleration (12-D); its PSDs come with the problem (:class:`Problem`)."""
    loss: Literal["huber", "cauchy", "l2"] = "cauchy"
    """Robust loss on the whitened pixel residual norm."""
    loss_scale: float = 3.0
    """Whitened residual norm where the loss leaves the quadratic, 1 (sigmas)."""
    anchor_m: float = 100.0
    """Weak prior of each position on its initial value, m."""
    anchor_rad: float = 3.0
    """Weak prior of each attitude on its initial value, rad."""
    anchor_mps: float = 100.0
    """Weak prior of each velocity on its initial value, m/s."""
    anchor_radps: float = 100.0
    """Weak prior of each angular rate on its initial value, rad/s."""
    anchor_mps2: float = 100.0
    """Weak prior of each acceleration on its initial value (constant acceleration), m/s^2."""
    anchor_radps2: float = 100.0
    """Weak prior of each angular acceleration on its initial value (constant acceleration), rad/s^2."""
    max_iterations: int = 30
    """Levenberg-Marquardt iterations at most, iterations (17-28 meet ``rel_tol`` on the 5 s bench
    flights; a 20 s flight meets it in neither 30 nor 200, and 200 cost 4.7 instead of 0.9 CPU-s:
    bench/RESULTS.md, issue 17)."""
    rel_tol: float = 1e-10
    """Stop when an accepted step lowers the cost by less than this fraction, 1."""
    initial_damping: float = 1e-4
    """Initial Marquardt damping (multiplies the diagonal of the information), 1."""


class State(NamedTuple):
    """States of N windows: t (N, 3) m, R (N, 3, 3), v (N, 3) m/s, w (N, 3) rad/s, a (N, 3) m/s^2,
    alpha (N, 3) rad/s^2 (camera frame). Under the constant-velocity prior a and alpha are not
    estimated (they come back as given)."""

    t: Array
    R: Array
    v: Array
    w: Array
    a: Array
    alpha: Array


class Problem(NamedTuple):
    """Measurements and timing of N windows with at most L LEDs each (padded, masked)."""

    uv: Array
    """(N, L, 2) identified LED centroids, px."""
    sigma_px: Array
    """(N, L) isotropic centroid standard deviation, px."""
    along_px: Array
    """(N, L, 2) centroid noise along one image direction: its direction times its standard
    deviation, px (added to ``sigma_px`` in that direction; zeros: none)."""
    mask: Array
    """(N, L) bool: the measurement exists."""
    points_m: Array
    """(L, 3) LED positions in the body frame, m (column j of uv is LED j)."""
    dt_s: Array
    """(N - 1,) time from window k to k + 1, s."""
    anchored: Array
    """(N,) bool: the weak anchors hold this window's state (False for the padding windows a caller
    appends to reach a static shape: anchored there, a long padding would pull the end of the real
    windows toward the padding's initial values through the prior)."""
    psd_translation: Array
    """() PSD of the white noise on the position's K-th derivative: acceleration (constant
    velocity), m^2/s^3, or jerk (constant acceleration), m^2/s^5."""
    psd_rotation: Array
    """() the same for attitude: rad^2/s^3 (constant velocity) or rad^2/s^5 (constant acceleration)."""
    partner: Array | None = None
    """(N, L) int: the LED whose light merged into LED j's blob (column index; j itself: none). None:
    no merged blobs (the program without the merged-pair prediction)."""
    share: Array | None = None
    """(N, L) the partner's share of the blob's events, 1 (0: none)."""
    merge_px: Array | None = None
    """(N, L, 2) centroid noise along a second image direction (the share's uncertainty times the
    LEDs' separation), px; None: zeros."""


class Solution(NamedTuple):
    state: State
    cost: Array
    """Final robust cost, 1."""
    iterations: Array
    """LM iterations run."""
    cov: Array
    """(N, S, S) marginal covariance of each window's tangent (dt, dphi, dv, dw[, da, dalpha]), at the
    solution (S = :func:`state_dim`)."""
    residual_px: Array
    """(N, L, 2) reprojection residual at the solution, px (0 where masked)."""
    chi2_meas: Array
    """Squared whitened pixel residuals of the inliers (norm within ``loss_scale``), summed, 1."""
    redundancy_meas: Array
    """Inlier measurement rows less the parameters they determine (tr of their share of H C), 1."""
    chi2_prior: Array
    """(2,) squared whitened motion-prior residuals, summed: [translation, rotation], 1."""
    redundancy_prior: Array
    """(2,) motion-prior rows less the parameters they determine: [translation, rotation], 1.
    chi2 / redundancy of a group is its variance factor (Foerstner 1979): 1 when the group's noise
    model is right."""


def retract(x: State, d: Array) -> State:
    """x (+) d for tangent steps d (N, 12) or (N, 18) (a, alpha kept where d has 12 columns)."""
    a, alpha = (x.a + d[:, 12:15], x.alpha + d[:, 15:18]) if d.shape[1] == 18 else (x.a, x.alpha)
    return State(x.t + d[:, 0:3], so3.exp(d[:, 3:6]) @ x.R, x.v + d[:, 6:9], x.w + d[:, 9:12], a, alpha)


def _rho(s: Array, settings: BatchSettings) -> tuple[Array, Array]:
    """(loss rho(s), IRLS weight rho'(s)) of squared whitened norms s."""
    c2 = settings.loss_scale**2
    if settings.loss == "cauchy":
        return c2 * jnp.log1p(s / c2), 1.0 / (1.0 + s / c2)
    if settings.loss == "huber":
        r = jnp.sqrt(s)
        c = settings.loss_scale
        inner = r <= c
        return jnp.where(inner, s, 2 * c * r - c2), jnp.where(inner, 1.0, c / jnp.maximum(r, c))
    return s, jnp.ones_like(s)


def _left_jacobian_inv(phi: Array) -> Array:
    """J_l^-1 (*, 3, 3) of so(3) (Barfoot, State Estimation for Robotics, eq. 7.87): d log(exp(d) X) / dd."""
    th2 = jnp.sum(phi * phi, axis=-1)[..., None, None]
    small = th2 < 1e-8
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    # 1/th^2 - (1 + cos th) / (2 th sin th), its series 1/12 + th^2/720 below 1e-4 rad.
    c = jnp.where(small, 1 / 12 + th2 / 720, 1 / (th * th) - (1 + jnp.cos(th)) / (2 * th * jnp.sin(th)))
    K = so3.hat(phi)
    return jnp.eye(3, dtype=phi.dtype) - 0.5 * K + c * (K @ K)


def _whitener(sigma: Array, along: Array, merge: Array | None) -> Array:
    """(L, 2, 2) W = L^-1, L L^T = sigma^2 I + m m^T + q q^T (m ``along``, q ``merge``; closed-form 2 x 2)."""
    cov = sigma[:, None, None] ** 2 * jnp.eye(2, dtype=sigma.dtype) + along[:, :, None] * along[:, None, :]
    if merge is not None:
        cov = cov + merge[:, :, None] * merge[:, None, :]
    l11 = jnp.sqrt(cov[:, 0, 0])
    l21 = cov[:, 1, 0] / l11
    l22 = jnp.sqrt(cov[:, 1, 1] - l21 * l21)
    zero = jnp.zeros_like(l11)
    return jnp.stack([jnp.stack([1.0 / l11, zero], -1), jnp.stack([-l21 / (l11 * l22), 1.0 / l22], -1)], -2)


def _meas(camera: Camera, t, R, uv_obs, sigma, along, mask, points_m, partner=None, share=None, merge=None):
    """Whitened residuals (L, 2) of one window and their Jacobian (L, 2, 6) on (dt, dphi).

    The model's validity flag is not used: dropping a residual where a pose pushes an LED out of
    the lens's domain would reward such poses; the formula stays finite there and penalises them.
    """
    p_rot = points_m @ R.T
    p = p_rot + t
    uv, _ = project(camera, p)
    J_p = jax.vmap(jax.jacfwd(lambda q: project(camera, q)[0]))(p)  # (L, 2, 3)
    # Left perturbation: exp(dphi) R p_j + t + dt ~ R p_j + t + dt - hat(R p_j) dphi.
    J = jnp.concatenate([J_p, -J_p @ so3.hat(p_rot)], axis=-1)
    if partner is not None:  # a merged blob: the share-weighted mean of both LEDs' images
        uv = (1.0 - share)[:, None] * uv + share[:, None] * uv[partner]
        J = (1.0 - share)[:, None, None] * J + share[:, None, None] * J[partner]
    W = jnp.where(mask[:, None, None], _whitener(sigma, along, merge), 0.0)
    return jnp.einsum("lab,lb->la", W, uv - uv_obs), W @ J


def _transition(dt, order: int) -> Array:
    """Phi (K, K): Phi_ij = dt^(j-i) / (j-i)! for j >= i (the module docstring)."""
    return jnp.stack([jnp.stack([dt ** (j - i) / math.factorial(j - i) if j >= i else jnp.zeros_like(dt)
                                 for j in range(order)]) for i in range(order)])


def _prior(xa: tuple, xb: tuple, dt, Linv, order: int):
    """Whitened motion-prior residual (6K,) between windows a, b and its Jacobians (6K, 6K) x 2.

    Rows: translation (K derivatives x 3 axes), then rotation; columns: the tangent (dt, dphi, dv,
    dw[, da, dalpha]), i.e. derivative i of group g (0 translation, 1 rotation) at 3 (2 i + g).
    """
    ta, Ra, va, wa, aa, ala = xa
    tb, Rb, vb, wb, ab, alb = xb
    X = Rb @ Ra.T
    phi = so3.log(X)
    Phi = _transition(dt, order)
    sa_t, sb_t = jnp.stack([ta, va, aa][:order]), jnp.stack([tb, vb, ab][:order])  # (K, 3)
    sa_r = jnp.stack([jnp.zeros_like(phi), wa, ala][:order])  # attitude enters through phi
    sb_r = jnp.stack([phi, wb, alb][:order])
    e_t = sb_t - Phi @ sa_t
    e_r = sb_r - Phi @ sa_r
    e = jnp.concatenate([(Linv[0] @ e_t).reshape(-1), (Linv[1] @ e_r).reshape(-1)])
    n = 6 * order
    I3 = jnp.eye(3, dtype=dt.dtype)
    Ja, Jb = jnp.zeros((n, n), dt.dtype), jnp.zeros((n, n), dt.dtype)
    for g in range(2):
        for i in range(order):
            row = slice(3 * (g * order + i), 3 * (g * order + i) + 3)
            Jb = Jb.at[row, 6 * i + 3 * g: 6 * i + 3 * g + 3].set(I3)
            for j in range(i, order):
                Ja = Ja.at[row, 6 * j + 3 * g: 6 * j + 3 * g + 3].add(-Phi[i, j] * I3)
    # Attitude: d log(Rb (exp(d) Ra)^T) / dd = -J_l^-1(phi) X, d log(exp(d) Rb Ra^T) / dd = J_l^-1(phi).
    Jl = _left_jacobian_inv(phi)
    r0 = slice(3 * order, 3 * order + 3)
    Ja = Ja.at[r0, 3:6].set(-Jl @ X)
    Jb = Jb.at[r0, 3:6].set(Jl)
    # Whitening mixes each axis's derivative rows: W = blockdiag(Linv_t (x) I3, Linv_r (x) I3).
    Z = jnp.zeros((3 * order, 3 * order), dt.dtype)
    W = jnp.block([[jnp.kron(Linv[0], I3), Z], [Z, jnp.kron(Linv[1], I3)]])
    return e, W @ Ja, W @ Jb


def _q_inv_sqrt(dt, psd, order: int):
    """(K, K) L^-1 with Q = L L^T (the module docstring's Q). Q = psd dt T C T with T = diag(dt^(K-1-i))
    and C a constant, well-conditioned matrix, so L = sqrt(psd dt) T chol(C) (Q itself spans dt^5 to dt)."""
    f = math.factorial
    C = jnp.array([[1.0 / ((2 * order - 1 - i - j) * f(order - 1 - i) * f(order - 1 - j)) for j in range(order)]
                   for i in range(order)], dtype=dt.dtype)
    Lc_inv = jnp.linalg.inv(jnp.linalg.cholesky(C))
    t_inv = jnp.stack([dt ** -(order - 1 - i) for i in range(order)])
    return Lc_inv * t_inv[None, :] / jnp.sqrt(psd * dt)


def _anchor(x: State, x0: State, anchored: Array, settings: BatchSettings) -> tuple[Array, Array]:
    """Weak priors on the initial values: residuals (N, S) and diagonal-block Jacobians (N, S, S)."""
    s = settings
    dim = state_dim(s.motion)
    phi = so3.log(x.R @ jnp.swapaxes(x0.R, -1, -2))
    parts = [((x.t - x0.t), s.anchor_m), (phi, s.anchor_rad), ((x.v - x0.v), s.anchor_mps),
             ((x.w - x0.w), s.anchor_radps), ((x.a - x0.a), s.anchor_mps2), ((x.alpha - x0.alpha), s.anchor_radps2)]
    parts = parts[:dim // 3]
    a = jnp.concatenate([d / sig for d, sig in parts], axis=-1)
    n, dtype = x.t.shape[0], x.t.dtype
    J = jnp.zeros((n, dim, dim), dtype)
    for b, (_, sig) in enumerate(parts):
        J = J.at[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3].set(jnp.eye(3, dtype=dtype) / sig)
    J = J.at[:, 3:6, 3:6].set(_left_jacobian_inv(phi) / s.anchor_rad)
    return a * anchored[:, None], J * anchored[:, None, None]


def _factors(camera, x: State, x0: State, prob: Problem, Linv, settings: BatchSettings):
    if prob.partner is None:
        r, Jm = jax.vmap(lambda t, R, uv, sg, al, m: _meas(camera, t, R, uv, sg, al, m, prob.points_m))(
            x.t, x.R, prob.uv, prob.sigma_px, prob.along_px, prob.mask)
    else:
        merge = jnp.zeros_like(prob.along_px) if prob.merge_px is None else prob.merge_px
        r, Jm = jax.vmap(lambda t, R, uv, sg, al, m, pa, sh, mg: _meas(camera, t, R, uv, sg, al, m, prob.points_m,
                                                                      pa, sh, mg))(
            x.t, x.R, prob.uv, prob.sigma_px, prob.along_px, prob.mask, prob.partner, prob.share, merge)
    order = MOTION_ORDER[settings.motion]
    e, Ja, Jb = jax.vmap(partial(_prior, order=order))(tuple(f[:-1] for f in x), tuple(f[1:] for f in x),
                                                       prob.dt_s, Linv)
    a, Jan = _anchor(x, x0, prob.anchored, settings)
    return (r, Jm), (e, Ja, Jb), (a, Jan)


def _linearize(camera, x: State, x0: State, prob: Problem, Linv, settings: BatchSettings):
    """Cost and block-tridiagonal normal equations at x: (cost, D (N, S, S), U (N-1, S, S), g (N, S)).

    g = -J^T W r (the Gauss-Newton right-hand side); W the robust IRLS weights.
    """
    (r, Jm), (e, Ja, Jb), (a, Jan) = _factors(camera, x, x0, prob, Linv, settings)
    rho, w = _rho(jnp.sum(r * r, axis=-1), settings)
    cost = jnp.sum(rho) + jnp.sum(e * e) + jnp.sum(a * a)
    D = jnp.einsum("nl,nlai,nlaj->nij", w, Jm, Jm)
    extra = state_dim(settings.motion) - 6  # measurements see (dt, dphi) only
    D = jnp.pad(D, ((0, 0), (0, extra), (0, extra)))
    g = jnp.pad(-jnp.einsum("nl,nlai,nla->ni", w, Jm, r), ((0, 0), (0, extra)))
    D = D.at[:-1].add(jnp.einsum("nki,nkj->nij", Ja, Ja)).at[1:].add(jnp.einsum("nki,nkj->nij", Jb, Jb))
    U = jnp.einsum("nki,nkj->nij", Ja, Jb)
    g = g.at[:-1].add(-jnp.einsum("nki,nk->ni", Ja, e)).at[1:].add(-jnp.einsum("nki,nk->ni", Jb, e))
    D = D + jnp.einsum("nki,nkj->nij", Jan, Jan)
    g = g - jnp.einsum("nki,nk->ni", Jan, a)
    return cost, D, U, g


def _prior_whiteners(prob: Problem, settings: BatchSettings) -> Array:
    """(N-1, 2, K, K): [translation, rotation] Q^-1/2 per interval."""
    order = MOTION_ORDER[settings.motion]
    lt = jax.vmap(lambda dt: _q_inv_sqrt(dt, prob.psd_translation, order))(prob.dt_s)
    lr = jax.vmap(lambda dt: _q_inv_sqrt(dt, prob.psd_rotation, order))(prob.dt_s)
    return jnp.stack([lt, lr], axis=1)


@partial(jax.jit, static_argnames=("settings",))
def solve_batch(camera: Camera, x0: State, prob: Problem, settings: BatchSettings) -> Solution:
    """Levenberg-Marquardt from x0 over all windows; see the module docstring.

    Shapes: x0 as :class:`State` with N >= 2 windows, ``prob`` as :class:`Problem`. float64 advised
    (the information spans 1e-4 to 1e10). The returned covariance is the inverse of the (robustly
    weighted) Gauss-Newton information, without damping, at the last point linearised (the solution,
    or its predecessor when the last step changed the cost by less than ``rel_tol``).
    """
    Linv = _prior_whiteners(prob, settings)
    cost0, D0, U0, g0 = _linearize(camera, x0, x0, prob, Linv, settings)

    def body(carry):
        # One linearisation per iteration, at the candidate: it gives the candidate's cost and, if
        # the step is accepted, the next normal equations (one traced copy of the factors).
        x, cost, D, U, g, lam, it, done = carry
        diag = jnp.diagonal(D, axis1=1, axis2=2)
        step = banded.solve(D + jax.vmap(jnp.diag)(lam * (diag + 1e-12)), U, g)
        xn = retract(x, step)
        cost_n, Dn, Un, gn = _linearize(camera, xn, x0, prob, Linv, settings)
        better = jnp.isfinite(cost_n) & (cost_n < cost)
        small = better & (cost - cost_n <= settings.rel_tol * cost)
        pick = lambda a, b: jax.tree.map(lambda u, v: jnp.where(better, u, v), a, b)  # noqa: E731
        x, cost, D, U, g = pick((xn, cost_n, Dn, Un, gn), (x, cost, D, U, g))
        lam = jnp.where(better, jnp.maximum(lam / 3.0, 1e-12), lam * 4.0)
        return x, cost, D, U, g, lam, it + 1, small | (lam > 1e8)

    def cond(carry):
        return (carry[6] < settings.max_iterations) & ~carry[7]

    lam0 = jnp.asarray(settings.initial_damping, x0.t.dtype)
    init = (x0, cost0, D0, U0, g0, lam0, jnp.asarray(0), jnp.asarray(False))
    x, cost, D, U, _, _, it, _ = jax.lax.while_loop(cond, body, init)
    cov, cov_up = banded.inverse_blocks(D, U)
    uv, _ = project(camera, jnp.einsum("nij,lj->nli", x.R, prob.points_m) + x.t[:, None, :])
    if prob.partner is not None:
        uv = (1.0 - prob.share)[..., None] * uv + prob.share[..., None] * jnp.take_along_axis(
            uv, prob.partner[..., None], axis=1)
    res = jnp.where(prob.mask[..., None], uv - prob.uv, 0.0)
    # Variance components (Foerstner 1979): a group's redundancy is its rows less its share
    # tr(J_g^T J_g C) of the parameters. Measurements touch one window, so their share needs the
    # diagonal blocks of C; a prior factor joins windows k, k+1, so its share also needs C_(k,k+1).
    (r, Jm), (e, Ja, Jb), _ = _factors(camera, x, x0, prob, Linv, settings)
    s = jnp.sum(r * r, axis=-1)
    _, w = _rho(s, settings)
    # The pixel group's variance factor from its inliers (whitened norm within loss_scale; all
    # measurements under l2): an outlier the robust loss discards adds ~loss_scale^2 to the chi^2
    # but nothing to what it determines, and would inflate the factor (a chi^2(2) passes 3 sigma
    # with probability exp(-4.5) = 1 %, so trimming there barely biases it).
    inlier = prob.mask & ((s <= settings.loss_scale**2) | (settings.loss == "l2"))
    Hin = jnp.einsum("nl,nlai,nlaj->nij", jnp.where(inlier, w, 0.0), Jm, Jm)
    red_m = 2 * jnp.sum(inlier) - jnp.einsum("nij,nji->", Hin, cov[:, :6, :6])
    chi2_m = jnp.sum(jnp.where(inlier, s, 0.0))
    # Prior rows 0:3K are translation (position and its rates), 3K:6K rotation (attitude, rates).
    half = 3 * MOTION_ORDER[settings.motion]
    chi2_p, red_p = [], []
    for rows in (slice(0, half), slice(half, 2 * half)):
        A, B = Ja[:, rows], Jb[:, rows]
        share = (jnp.einsum("nki,nkj,nji->", A, A, cov[:-1]) + jnp.einsum("nki,nkj,nji->", B, B, cov[1:])
                 + 2 * jnp.einsum("nki,nkj,nij->", A, B, cov_up))
        chi2_p.append(jnp.sum(e[:, rows] ** 2))
        red_p.append(e[:, rows].size - share)
    return Solution(x, cost, it, cov, res, chi2_m, red_m, jnp.stack(chi2_p), jnp.stack(red_p))


def dense_normal_equations(camera: Camera, x: State, x0: State, prob: Problem, settings: BatchSettings):
    """(H (SN, SN), g (SN,)) assembled densely from the same blocks, for checks and small problems."""
    _, D, U, g = _linearize(camera, x, x0, prob, _prior_whiteners(prob, settings), settings)
    n, b = D.shape[0], D.shape[1]
    H = jnp.zeros((n * b, n * b), D.dtype)
    for k in range(n):
        s = slice(k * b, (k + 1) * b)
        H = H.at[s, s].set(D[k])
        if k + 1 < n:
            s2 = slice((k + 1) * b, (k + 2) * b)
            H = H.at[s, s2].set(U[k]).at[s2, s].set(U[k].T)
    return H, g.reshape(-1)
