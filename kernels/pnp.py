"""Batched PnP for N >= 3 known correspondences with a point mask (missing LEDs masked, static shapes).

Solves   min_{R, t} sum_i w_i rho(|r_i|^2),   r_i = tangent-plane residual of the predicted direction
R X_i + t against the observed unit bearing b_i (r_i = [e1_i . q_i, e2_i . q_i] / (b_i . q_i), q_i =
R X_i + t, (e1_i, e2_i, b_i) orthonormal), i.e. a reprojection error on the bearing sphere in rad, so it
works for any central camera (fisheye, omni). Pipeline:
1. P3P (kernels.p3p, Ding et al. 2023) on the first three unmasked points -> up to four hypotheses;
2. the hypothesis with the lowest robust cost over ALL unmasked points is kept (4th-point
   disambiguation);
3. Levenberg-Marquardt with IRLS weights for a Huber or Cauchy loss (Triggs et al., "Bundle adjustment
   -- a modern synthesis", section 3.3), left perturbation R <- exp(dw) R, t <- t + dt;
4. covariance ~ s^2 (J^T W J)^-1 with s^2 = sum w r^2 / (2 n - 6) (Gauss-Newton approximation).
Preconditions: bearings (*, N, 3) in the camera frame (normalized here), points_w (*, N, 3), mask (*, N).
Problems with fewer than three unmasked points (or no valid P3P hypothesis) give valid == False.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from . import so3
from .p3p import solve as p3p_solve

LOSSES = ("l2", "huber", "cauchy")


@dataclass(frozen=True)
class PnpSettings:
    """Settings of :func:`pnp` (all static: they change the compiled program)."""

    n_iterations: int = 10
    """Levenberg-Marquardt iterations (fixed count, vectorized)."""
    loss: str = "huber"
    """Robust loss on the angular residual: 'l2', 'huber' or 'cauchy'."""
    loss_scale_rad: float = 2e-3
    """Residual (rad on the bearing sphere) where the robust loss leaves the quadratic regime."""
    initial_damping: float = 1e-4
    """Initial Levenberg-Marquardt damping, relative to the diagonal of J^T W J."""

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"PnpSettings.loss: {self.loss!r} is not one of {LOSSES}")
        if self.n_iterations < 0 or self.loss_scale_rad <= 0 or self.initial_damping <= 0:
            raise ValueError("PnpSettings: n_iterations >= 0, loss_scale_rad > 0, initial_damping > 0 required")


class PnpResult(NamedTuple):
    """PnP solution per problem."""

    R: Array  # (*, 3, 3) R_cam_world
    t: Array  # (*, 3) t_cam_world (m)
    residual_rad: Array  # (*,) RMS angular residual over the unmasked points
    covariance: Array  # (*, 6, 6) of (dw rad, dt m) in the left perturbation
    n_used: Array  # (*,) int32 number of unmasked points
    ambiguous: Array  # (*,) bool: only three points, or another P3P hypothesis fits as well
    valid: Array  # (*,) bool


def tangent_basis(b: Array) -> tuple[Array, Array]:
    """Orthonormal tangent vectors (*, 3), (*, 3) of unit vectors b (*, 3)."""
    # e1 orthogonal to b from the axis least aligned with b; e2 = b x e1.
    helper = jnp.where(jnp.abs(b[..., :1]) < 0.9, jnp.array([1.0, 0, 0], b.dtype), jnp.array([0, 1.0, 0], b.dtype))
    e1 = jnp.cross(b, helper)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, jnp.cross(b, e1)


def _residuals(R: Array, t: Array, X: Array, b: Array, e1: Array, e2: Array) -> Array:
    """Tangent-plane residuals (N, 2) of one problem; points behind the bearing get a large residual."""
    q = X @ R.T + t
    depth = jnp.sum(q * b, axis=-1)
    ok = depth > 1e-12 * jnp.linalg.norm(q, axis=-1)
    inv = jnp.where(ok, 1 / jnp.where(ok, depth, 1), 0)
    r = jnp.stack([jnp.sum(q * e1, -1) * inv, jnp.sum(q * e2, -1) * inv], -1)
    return jnp.where(ok[:, None], r, 1e3)


def _weights(r2: Array, settings: PnpSettings) -> Array:
    """IRLS weights rho'(r^2) of the robust loss."""
    k2 = settings.loss_scale_rad**2
    if settings.loss == "l2":
        return jnp.ones_like(r2)
    if settings.loss == "huber":
        return jnp.where(r2 <= k2, 1.0, jnp.sqrt(k2 / jnp.maximum(r2, k2)))
    return 1 / (1 + r2 / k2)


def _cost(r2: Array, settings: PnpSettings) -> Array:
    """Robust loss rho(r^2) (same units as r^2)."""
    k2 = settings.loss_scale_rad**2
    if settings.loss == "l2":
        return r2
    if settings.loss == "huber":
        return jnp.where(r2 <= k2, r2, 2 * jnp.sqrt(k2 * r2) - k2)
    return k2 * jnp.log1p(r2 / k2)


def refine_one(R, t, X, b, w_mask, settings: PnpSettings):
    """LM refinement of one pose (R (3, 3), t (3,)) on the bearing-sphere residuals of points X (N, 3)
    and unit bearings b (N, 3) with mask w_mask (N,); returns (R, t, rms, covariance). vmap it for batches."""
    e1, e2 = tangent_basis(b)

    def residual_delta(delta, R, t):
        return _residuals(so3.exp(delta[:3]) @ R, t + delta[3:], X, b, e1, e2)

    def total_cost(R, t):
        r = _residuals(R, t, X, b, e1, e2)
        return jnp.sum(w_mask * _cost(jnp.sum(r * r, -1), settings))

    zero = jnp.zeros(6, R.dtype)

    def step(_, state):
        R, t, lam, cost = state
        r = _residuals(R, t, X, b, e1, e2)
        J = jax.jacfwd(residual_delta)(zero, R, t)  # (N, 2, 6)
        w = w_mask * _weights(jnp.sum(r * r, -1), settings)
        Jw = J * w[:, None, None]
        H = jnp.einsum("nki,nkj->ij", Jw, J)
        g = jnp.einsum("nki,nk->i", Jw, r)
        Hd = H + lam * jnp.diag(jnp.diag(H) + jnp.finfo(R.dtype).tiny)
        delta = -jnp.linalg.solve(Hd, g)
        R_new = so3.exp(delta[:3]) @ R
        t_new = t + delta[3:]
        cost_new = total_cost(R_new, t_new)
        better = jnp.isfinite(cost_new) & (cost_new <= cost)
        return (
            jnp.where(better, R_new, R),
            jnp.where(better, t_new, t),
            jnp.where(better, lam * 0.1, lam * 10),
            jnp.where(better, cost_new, cost),
        )

    lam0 = jnp.asarray(settings.initial_damping, R.dtype)
    R, t, _, _ = jax.lax.fori_loop(0, settings.n_iterations, step, (R, t, lam0, total_cost(R, t)))
    r = _residuals(R, t, X, b, e1, e2)
    r2 = jnp.sum(r * r, -1)
    J = jax.jacfwd(residual_delta)(zero, R, t)
    w = w_mask * _weights(r2, settings)
    H = jnp.einsum("nki,nkj->ij", J * w[:, None, None], J)
    n = jnp.sum(w_mask)
    dof = jnp.maximum(2 * n - 6, 1)
    sigma2 = jnp.sum(w * r2) / dof
    cov = sigma2 * jnp.linalg.pinv(H)
    rms = jnp.sqrt(jnp.sum(w_mask * r2) / jnp.maximum(n, 1))
    return R, t, rms, cov


@partial(jax.jit, static_argnames=("settings",))
def _pnp(bearings: Array, points_w: Array, mask: Array, settings: PnpSettings) -> PnpResult:
    batch = bearings.shape[:-2]
    b = bearings / jnp.linalg.norm(bearings, axis=-1, keepdims=True)
    b = jnp.where(mask[..., None], b, jnp.array([0, 0, 1], b.dtype))
    X = jnp.where(mask[..., None], points_w, 0)
    w_mask = mask.astype(b.dtype)
    n_used = jnp.sum(mask, axis=-1).astype(jnp.int32)
    # The first three unmasked points seed P3P (a stable sort keeps their order).
    order = jnp.argsort(~mask, axis=-1, stable=True)[..., :3]
    b3 = jnp.take_along_axis(b, order[..., None], axis=-2)
    X3 = jnp.take_along_axis(X, order[..., None], axis=-2)
    Rs, ts, ok = p3p_solve(b3, X3)  # (*, 4, 3, 3), (*, 4, 3), (*, 4)

    e1, e2 = tangent_basis(b)
    flat = lambda a: a.reshape(-1, *a.shape[len(batch) :])  # noqa: E731

    def hyp_costs(Rs, ts, X, b, e1, e2, w):
        r = jax.vmap(lambda R, t: _residuals(R, t, X, b, e1, e2))(Rs, ts)
        return jnp.sum(w * _cost(jnp.sum(r * r, -1), settings), -1)

    costs = jax.vmap(hyp_costs)(flat(Rs), flat(ts), flat(X), flat(b), flat(e1), flat(e2), flat(w_mask))
    costs = jnp.where(flat(ok), costs, jnp.inf)
    best = jnp.argmin(costs, axis=-1)
    sorted_costs = jnp.sort(costs, axis=-1)
    # Ambiguous when another hypothesis explains the points almost as well (or nothing constrains it).
    tie = sorted_costs[:, 1] <= 2 * sorted_costs[:, 0] + (settings.loss_scale_rad**2) * 1e-6
    R0 = jnp.take_along_axis(flat(Rs), best[:, None, None, None], axis=1)[:, 0]
    t0 = jnp.take_along_axis(flat(ts), best[:, None, None], axis=1)[:, 0]
    R, t, rms, cov = jax.vmap(lambda R, t, X, b, w: refine_one(R, t, X, b, w, settings))(
        R0, t0, flat(X), flat(b), flat(w_mask)
    )
    valid = jnp.isfinite(costs.min(-1)) & (flat(n_used) >= 3) & jnp.isfinite(rms)
    eye = jnp.eye(3, dtype=b.dtype)
    R = jnp.where(valid[:, None, None], R, eye)
    t = jnp.where(valid[:, None], t, 0)
    cov = jnp.where(valid[:, None, None], cov, jnp.inf)
    rms = jnp.where(valid, rms, jnp.inf)
    ambiguous = (flat(n_used) == 3) | (tie & jnp.isfinite(sorted_costs[:, 1]))
    unflat = lambda a: a.reshape(*batch, *a.shape[1:])  # noqa: E731
    return PnpResult(
        unflat(R), unflat(t), unflat(rms), unflat(cov), n_used, unflat(ambiguous & valid), unflat(valid)
    )


def pnp(bearings: Array, points_w: Array, mask: Array | None = None, settings: PnpSettings = PnpSettings()) -> PnpResult:
    """Pose (R_cam_world, t_cam_world) from bearings (*, N, 3) and world points (*, N, 3), N >= 3, with an
    optional point mask (*, N) (False = missing); see the module docstring for the method."""
    bearings = jnp.asarray(bearings)
    points_w = jnp.asarray(points_w)
    if bearings.ndim < 2 or bearings.shape[-1] != 3 or bearings.shape != points_w.shape or bearings.shape[-2] < 3:
        raise ValueError(f"pnp: expected bearings and points_w of equal shape (*, N>=3, 3), got {bearings.shape}, {points_w.shape}")
    if mask is None:
        mask = jnp.ones(bearings.shape[:-1], bool)
    mask = jnp.asarray(mask, bool)
    if mask.shape != bearings.shape[:-1]:
        raise ValueError(f"pnp: mask shape {mask.shape} must be {bearings.shape[:-1]}")
    dt = jnp.result_type(bearings, points_w)
    dt = dt if jnp.issubdtype(dt, jnp.floating) else jnp.float64
    return _pnp(bearings.astype(dt), points_w.astype(dt), mask, settings)
