"""Batch pose estimation kernels against independent references: a dense numpy solve/inverse of the
block-tridiagonal system, and scipy.optimize.least_squares on the same objective written in numpy
(scipy's rotations, its own pinhole projection, the pixel covariance inverted by numpy) on small
problems, for both motion priors."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from evproc.kernels import banded
from evproc.kernels.batch_pose import (MOTION_ORDER, BatchSettings, Problem, State, dense_normal_equations, solve_batch,
                                       state_dim)
from evproc.kernels.camera import Camera

POINTS = np.array([[0.18, 0.18, -0.02], [0.18, -0.18, -0.02], [-0.18, -0.18, -0.02], [-0.18, 0.18, -0.02]])


def _random_tridiag(rng, n, b):
    """A random SPD block-tridiagonal matrix as blocks and dense."""
    A = rng.normal(size=(n * b, n * b))
    for i in range(n * b):
        for j in range(n * b):
            if abs(i // b - j // b) > 1:
                A[i, j] = 0.0
    S = 0.5 * (A + A.T)
    H = S + (np.abs(S).sum(axis=1).max() + 1.0) * np.eye(n * b)  # diagonally dominant: SPD (Gershgorin)
    D = np.stack([H[k * b:(k + 1) * b, k * b:(k + 1) * b] for k in range(n)])
    U = np.stack([H[k * b:(k + 1) * b, (k + 1) * b:(k + 2) * b] for k in range(n - 1)])
    return D, U, H


@pytest.mark.parametrize("n,b", [(2, 3), (7, 12), (30, 4)])
def test_banded_solve_and_inverse_match_dense(rng, n, b):
    D, U, H = _random_tridiag(rng, n, b)
    g = rng.normal(size=(n, b))
    x = np.asarray(banded.solve(D, U, g))
    np.testing.assert_allclose(x.reshape(-1), np.linalg.solve(H, g.reshape(-1)), rtol=1e-9, atol=1e-11)
    C = np.asarray(banded.diag_inverse(D, U))
    Hinv = np.linalg.inv(H)
    for k in range(n):
        np.testing.assert_allclose(C[k], Hinv[k * b:(k + 1) * b, k * b:(k + 1) * b], rtol=1e-9, atol=1e-12)
    _, Cup = banded.inverse_blocks(D, U)
    Cup = np.asarray(Cup)
    assert Cup.shape == (n - 1, b, b)
    for k in range(n - 1):
        np.testing.assert_allclose(Cup[k], Hinv[k * b:(k + 1) * b, (k + 1) * b:(k + 2) * b], rtol=1e-9, atol=1e-12)


def test_banded_rejects_bad_shapes():
    with pytest.raises(ValueError, match="U must be"):
        banded.solve(np.zeros((3, 2, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2)))


def _flight(rng, n, dt=0.02):
    """A smooth random flight 4-8 m in front of the camera and noisy LED pixels of a pinhole camera."""
    tt = np.arange(n) * dt
    c = np.array([0.3, -0.2, 6.0]) + rng.normal(scale=0.2, size=3)
    t = c + np.stack([0.8 * np.sin(1.3 * tt), 0.3 * np.cos(0.9 * tt), 1.0 * np.sin(0.7 * tt)], axis=1)
    base = Rotation.from_euler("xyz", [-100, 5, 30], degrees=True)
    R = (Rotation.from_rotvec(np.stack([0.1 * tt, 0.6 * tt, 0.05 * tt], axis=1)) * base).as_matrix()
    f, w, h = 900.0, 1280, 720
    cam = Camera("pinhole-radtan", w, h, np.array([f, f, (w - 1) / 2, (h - 1) / 2, 0, 0, 0, 0, 0.0]))
    p_cam = np.einsum("nij,lj->nli", R, POINTS) + t[:, None, :]
    uv = f * p_cam[..., :2] / p_cam[..., 2:] + np.array([(w - 1) / 2, (h - 1) / 2])
    sigma = rng.uniform(0.3, 1.0, size=(n, len(POINTS)))
    # A further error along a random image direction per measurement (covariance sigma^2 I + m m^T).
    along = rng.normal(scale=0.5, size=uv.shape)
    uv_obs = uv + sigma[..., None] * rng.normal(size=uv.shape) + along * rng.normal(size=uv.shape[:2] + (1,))
    mask = rng.random((n, len(POINTS))) < 0.6
    mask[n // 3: n // 3 + 4] = False  # a stretch without any LED
    prob = Problem(uv=uv_obs, sigma_px=sigma, along_px=along, mask=mask, points_m=POINTS, dt_s=np.full(n - 1, dt),
                   anchored=np.ones(n, bool), psd_translation=np.float64(4.0), psd_rotation=np.float64(20.0))
    return cam, t, R, prob, f


def _perturbed_init(rng, t, R, dt):
    n = len(t)
    t0 = t + rng.normal(scale=0.05, size=t.shape)
    R0 = Rotation.from_rotvec(rng.normal(scale=0.03, size=(n, 3))).as_matrix() @ R
    v0 = np.gradient(t0, dt, axis=0)
    zero = np.zeros((n, 3))
    return State(t0, R0, v0, zero, zero + 0.1, zero)


def _numpy_residuals(z, x0: State, prob: Problem, f, cx, cy, s: BatchSettings, robust: bool):
    """The objective, written independently: z = per window (t, rotvec, v, w[, a, alpha]) absolute."""
    n, order = len(x0.t), MOTION_ORDER[s.motion]
    z = z.reshape(n, 6 * order)
    t, rv = z[:, :3], z[:, 3:6]
    R = Rotation.from_rotvec(rv)
    p = np.einsum("nij,lj->nli", R.as_matrix(), prob.points_m) + t[:, None]
    uv = np.stack([f * p[..., 0] / p[..., 2] + cx, f * p[..., 1] / p[..., 2] + cy], axis=-1)
    cov = prob.sigma_px[..., None, None] ** 2 * np.eye(2) + prob.along_px[..., :, None] * prob.along_px[..., None, :]
    if prob.partner is not None:  # merged blobs: the share-weighted mean of both LEDs' images
        other = np.take_along_axis(uv, np.asarray(prob.partner)[..., None], axis=1)
        uv = (1 - prob.share[..., None]) * uv + prob.share[..., None] * other
        cov = cov + prob.merge_px[..., :, None] * prob.merge_px[..., None, :]
    W = np.linalg.cholesky(np.linalg.inv(cov)).swapaxes(-1, -2)  # W^T W = cov^-1
    r = np.einsum("nlab,nlb->nla", W, uv - prob.uv)
    r = np.where(prob.mask[..., None], r, 0.0)
    if robust:  # Cauchy on each LED's squared norm: scale the 2-vector so its squared norm is rho
        sq = np.sum(r * r, axis=-1)
        c2 = s.loss_scale**2
        ratio = np.where(sq > 0, c2 * np.log1p(sq / c2) / np.where(sq > 0, sq, 1.0), 1.0)
        r = r * np.sqrt(ratio)[..., None]
    out = [r.reshape(-1)]
    dt = float(prob.dt_s[0])
    Phi = np.array([[dt ** (j - i) / math.factorial(j - i) if j >= i else 0.0 for j in range(order)]
                    for i in range(order)])
    dpq = [[dt ** (2 * order - 1 - i - j) / ((2 * order - 1 - i - j) * math.factorial(order - 1 - i)
                                              * math.factorial(order - 1 - j)) for j in range(order)]
           for i in range(order)]
    for g, psd in enumerate((prob.psd_translation, prob.psd_rotation)):
        # Derivative i of group g is the tangent block 2 i + g; attitude's own difference is the rotvec.
        d = [z[:, 3 * (2 * i + g):3 * (2 * i + g) + 3] for i in range(order)]
        if g == 1:
            d[0] = np.zeros_like(d[0])
        e = np.stack([d[i][1:] - sum(Phi[i, j] * d[j][:-1] for j in range(i, order)) for i in range(order)], axis=1)
        if g == 1:
            e[:, 0] += (R[1:] * R[:-1].inv()).as_rotvec()
        Li = np.linalg.inv(np.linalg.cholesky(psd * np.array(dpq)))
        out.append(np.einsum("ij,njk->nik", Li, e).reshape(-1))
    R0 = Rotation.from_matrix(x0.R)
    sig = [s.anchor_m, s.anchor_rad, s.anchor_mps, s.anchor_radps, s.anchor_mps2, s.anchor_radps2]
    ref = [x0.t, None, x0.v, x0.w, x0.a, x0.alpha]
    for b in range(2 * order):
        d = (R * R0.inv()).as_rotvec() if b == 1 else z[:, 3 * b:3 * b + 3] - ref[b]
        out.append((d / sig[b]).reshape(-1))
    return np.concatenate(out)


def _z0(x0: State, motion: str) -> np.ndarray:
    parts = [x0.t, Rotation.from_matrix(x0.R).as_rotvec(), x0.v, x0.w, x0.a, x0.alpha]
    return np.concatenate(parts[:state_dim(motion) // 3], axis=1).reshape(-1)


MOTIONS = ["constant_velocity", "constant_acceleration"]


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_batch_solution_matches_scipy_least_squares(rng, loss, motion):
    n = 10
    cam, t, R, prob, f = _flight(rng, n)
    x0 = _perturbed_init(rng, t, R, 0.02)
    s = BatchSettings(loss=loss, motion=motion)
    sol = solve_batch(cam, x0, prob, s)
    cx, cy = (cam.width - 1) / 2, (cam.height - 1) / 2
    ref = least_squares(_numpy_residuals, _z0(x0, motion), args=(x0, prob, f, cx, cy, s, loss != "l2"),
                        method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=400)
    dim = state_dim(motion)
    zr = ref.x.reshape(n, dim)
    np.testing.assert_allclose(np.asarray(sol.state.t), zr[:, :3], atol=1e-6)
    ang = (Rotation.from_matrix(np.asarray(sol.state.R)) * Rotation.from_rotvec(zr[:, 3:6]).inv()).magnitude()
    assert ang.max() < 1e-6
    np.testing.assert_allclose(np.asarray(sol.state.v), zr[:, 6:9], atol=1e-5)
    if dim == 18:
        np.testing.assert_allclose(np.asarray(sol.state.a), zr[:, 12:15], atol=1e-3)
    else:  # not estimated: kept as given
        np.testing.assert_array_equal(np.asarray(sol.state.a), x0.a)
    # Same minimum: our cost is scipy's 2 * cost.
    assert abs(float(sol.cost) - 2 * ref.cost) <= 1e-8 * max(1.0, 2 * ref.cost)


@pytest.mark.parametrize("motion", MOTIONS)
def test_covariance_is_the_dense_inverse_and_steps_match_dense_solve(rng, motion):
    n = 10
    cam, t, R, prob, f = _flight(rng, n)
    x0 = _perturbed_init(rng, t, R, 0.02)
    s = BatchSettings(loss="l2", motion=motion)
    dim = state_dim(motion)
    H, g = dense_normal_equations(cam, x0, x0, prob, s)
    H, g = np.asarray(H), np.asarray(g)
    assert H.shape == (dim * n, dim * n)
    from evproc.kernels.batch_pose import _linearize, _prior_whiteners

    _, D, U, gb = _linearize(cam, x0, x0, prob, _prior_whiteners(prob, s), s)
    step = np.asarray(banded.solve(D, U, gb)).reshape(-1)
    # The white-jerk information spans dt^-5 (positions) to the anchors' 1e-4 (accelerations), a
    # condition number near 1e13: compare the backward error, and the steps themselves as far as
    # that conditioning allows (the dense solve is as inexact).
    assert np.linalg.norm(H @ step - g) <= 1e-9 * np.linalg.norm(H) * np.linalg.norm(step)
    np.testing.assert_allclose(step, np.linalg.solve(H, g), rtol=1e-7 if dim == 12 else 1e-3, atol=1e-10)
    sol = solve_batch(cam, x0, prob, s)
    Hs, _ = dense_normal_equations(cam, sol.state, x0, prob, s)
    Hinv = np.linalg.inv(np.asarray(Hs))
    cov = np.asarray(sol.cov)
    for k in range(n):
        blk = slice(dim * k, dim * k + dim)
        np.testing.assert_allclose(cov[k], Hinv[blk, blk], rtol=1e-6 if dim == 12 else 1e-3, atol=1e-14)
    # Independent of our Jacobians: scipy's finite-difference Jacobian of the numpy objective at its
    # minimum. Positions are coordinates of both parametrisations, so their marginals must agree.
    cx, cy = (cam.width - 1) / 2, (cam.height - 1) / 2
    ref = least_squares(_numpy_residuals, _z0(x0, motion), args=(x0, prob, f, cx, cy, s, False), xtol=1e-14,
                        ftol=1e-14, gtol=1e-14, max_nfev=200)
    Cref = np.linalg.inv(ref.jac.T @ ref.jac)
    # The groups' redundancies add up to rows - parameters plus the weak anchors' share of the
    # parameters (~0 under constant velocity; the accelerations of 10 windows are barely observed, so
    # their anchors determine part of them); each prior group's share is computed on its own (with
    # the neighbours' cross-covariance), so the sum checks it.
    from evproc.kernels.batch_pose import _anchor

    _, Jan = _anchor(sol.state, x0, prob.anchored, s)
    anchor_share = float(np.einsum("nki,nkj,nji->", np.asarray(Jan), np.asarray(Jan), cov))
    rows = 2 * prob.mask.sum() + dim * (n - 1)
    assert sol.redundancy_prior.shape == (2,) and sol.chi2_prior.shape == (2,)
    assert np.all(np.asarray(sol.redundancy_prior) > 0)
    total = float(sol.redundancy_meas + np.sum(sol.redundancy_prior))
    assert abs(total - (rows - dim * n + anchor_share)) < 1e-3 * rows
    for k in range(n):
        np.testing.assert_allclose(cov[k][:3, :3], Cref[dim * k:dim * k + 3, dim * k:dim * k + 3], rtol=2e-3)


def test_robust_loss_rejects_an_outlier_the_l2_solution_follows(rng):
    n = 10  # the shape of the tests above: their compiled programs are reused
    cam, t, R, prob, f = _flight(rng, n)
    mask = prob.mask.copy()
    mask[6] = True
    uv = prob.uv.copy()
    uv[6, 0] += 60.0  # one wrong centroid (e.g. a reflection taking an LED's identity)
    prob = prob._replace(uv=uv, mask=mask)
    x0 = _perturbed_init(rng, t, R, 0.02)
    err = {loss: np.linalg.norm(np.asarray(solve_batch(cam, x0, prob, BatchSettings(loss=loss)).state.t[6]) - t[6])
           for loss in ("l2", "cauchy", "huber")}
    assert err["cauchy"] < 0.5 * err["l2"] and err["huber"] < err["l2"], err


def test_pixel_variance_factor_leaves_out_the_outliers_the_loss_discards(rng):
    n = 10  # the shape of the tests above: their compiled programs are reused
    cam, t, R, prob, f = _flight(rng, n)
    x0 = _perturbed_init(rng, t, R, 0.02)
    clean = solve_batch(cam, x0, prob, BatchSettings())
    uv, mask = prob.uv.copy(), prob.mask.copy()
    for k, j in ((2, 0), (5, 1), (8, 2)):  # wrong centroids 60 px off (reflections taking LED identities)
        mask[k, j] = True
        uv[k, j] += 60.0
    dirty = solve_batch(cam, x0, prob._replace(uv=uv, mask=mask), BatchSettings())
    f_clean = float(clean.chi2_meas / clean.redundancy_meas)
    f_dirty = float(dirty.chi2_meas / dirty.redundancy_meas)
    # Each discarded outlier would add ~loss_scale^2 = 9 to the chi^2 and ~2 rows to the redundancy.
    assert abs(f_dirty - f_clean) < 0.1 * f_clean, (f_clean, f_dirty)


def _with_merged_pairs(rng, prob: Problem) -> Problem:
    """Half the measurements explained as blobs merged with another LED (random partner, share, noise)."""
    n, n_led = prob.mask.shape
    partner = (np.arange(n_led)[None, :] + rng.integers(1, n_led, size=(n, n_led))) % n_led
    merged = rng.random((n, n_led)) < 0.5
    partner = np.where(merged, partner, np.arange(n_led)[None, :])
    share = np.where(merged, rng.uniform(0.1, 0.4, size=(n, n_led)), 0.0)
    merge = np.where(merged[..., None], rng.normal(scale=0.4, size=(n, n_led, 2)), 0.0)
    return prob._replace(partner=partner, share=share, merge_px=merge)


@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_merged_pair_factor_matches_scipy_least_squares(rng, loss):
    """The merged-pair prediction (1 - s) u_j + s u_i with a third covariance direction: the same
    minimum as scipy on the numpy objective, and its Jacobian equal to finite differences."""
    n, motion = 10, "constant_acceleration"
    cam, t, R, prob, f = _flight(rng, n)
    prob = _with_merged_pairs(rng, prob)
    x0 = _perturbed_init(rng, t, R, 0.02)
    # The merged pairs' wide noise direction flattens the cost along the line of sight: converge tighter.
    s = BatchSettings(loss=loss, motion=motion, rel_tol=1e-14, max_iterations=200)
    sol = solve_batch(cam, x0, prob, s)
    cx, cy = (cam.width - 1) / 2, (cam.height - 1) / 2
    ref = least_squares(_numpy_residuals, _z0(x0, motion), args=(x0, prob, f, cx, cy, s, loss != "l2"),
                        method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=400)
    zr = ref.x.reshape(n, state_dim(motion))
    np.testing.assert_allclose(np.asarray(sol.state.t), zr[:, :3], atol=1e-6)
    ang = (Rotation.from_matrix(np.asarray(sol.state.R)) * Rotation.from_rotvec(zr[:, 3:6]).inv()).magnitude()
    assert ang.max() < 1e-6
    assert abs(float(sol.cost) - 2 * ref.cost) <= 1e-8 * max(1.0, 2 * ref.cost)
    # The residuals at the solution are the merged predictions' (not the LEDs' own images).
    from evproc.kernels.batch_pose import _meas

    k = int(np.argmax(prob.mask.sum(axis=1) * (prob.partner != np.arange(4)).sum(axis=1)))
    args = (np.asarray(prob.uv[k]), np.asarray(prob.sigma_px[k]), np.asarray(prob.along_px[k]), np.asarray(prob.mask[k]),
            POINTS, np.asarray(prob.partner[k]), np.asarray(prob.share[k]), np.asarray(prob.merge_px[k]))
    tk, Rk = np.asarray(sol.state.t[k]), np.asarray(sol.state.R[k])
    r0, J = (np.asarray(a) for a in _meas(cam, tk, Rk, args[0], *args[1:4], args[4], *args[5:]))
    h = 1e-6
    for c in range(6):
        d = np.zeros(6)
        d[c] = h
        rp = np.asarray(_meas(cam, tk + d[:3], Rotation.from_rotvec(d[3:]).as_matrix() @ Rk, args[0], *args[1:4],
                              args[4], *args[5:])[0])
        rm = np.asarray(_meas(cam, tk - d[:3], Rotation.from_rotvec(-d[3:]).as_matrix() @ Rk, args[0], *args[1:4],
                              args[4], *args[5:])[0])
        np.testing.assert_allclose(J[..., c], (rp - rm) / (2 * h), rtol=1e-5, atol=1e-6)
    assert np.any(np.asarray(prob.partner[k])[np.asarray(prob.mask[k])] != np.arange(4)[np.asarray(prob.mask[k])])
    assert np.all(np.isfinite(r0))
