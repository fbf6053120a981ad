"""P3P against ground truth, PoseLib and OpenCV on the standard protocol; PnP with masks and noise."""

import cv2
import jax
import numpy as np
import poselib
import pytest
from scipy.spatial.transform import Rotation

from evproc.kernels.p3p import p3p
from evproc.kernels.p3p import solve as p3p_solve
from evproc.kernels.pnp import PnpSettings, pnp


def _problems(rng, n, unit_t=True):
    R = Rotation.random(n, random_state=rng.integers(2**31)).as_matrix()
    t = rng.normal(size=(n, 3))
    if unit_t:
        t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.concatenate([rng.uniform(-1, 1, (n, 3, 2)), np.ones((n, 3, 1))], -1)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    Xc = b * rng.uniform(0.1, 100, (n, 3, 1))
    X = np.einsum("nji,nkj->nki", R, Xc - t[:, None, :])  # X = R^T (Xc - t)
    return b, X, R, t


def _best_error(Rs, ts, valid, R, t):
    err = np.abs(Rs - R[:, None]).sum((-1, -2)) + np.abs(ts - t[:, None]).sum(-1)
    return np.where(valid, err, np.inf).min(1)


def _success_rate(rng, n, unit_t):
    b, X, R, t = _problems(rng, n, unit_t)
    Rs, ts, valid = (np.asarray(a) for a in p3p(b, X))
    assert not np.isnan(Rs).any() and not np.isnan(ts).any()
    return np.mean(_best_error(Rs, ts, valid, R, t) < 1e-6), (b, X, R, t)


@pytest.mark.parametrize("unit_t", [True, False])
def test_p3p_standard_protocol_1e4(rng, unit_t):
    rate, (b, X, R, t) = _success_rate(rng, 10_000, unit_t)
    assert rate >= 0.9995
    # Same problems through PoseLib and OpenCV: ours is at least as reliable.
    ok_pl = ok_cv = 0
    for i in range(300):
        poses = poselib.p3p(list(b[i]), list(X[i]))
        ok_pl += any(np.abs(p.R - R[i]).sum() + np.abs(p.t - t[i]).sum() < 1e-6 for p in poses)
        uv = (b[i, :, :2] / b[i, :, 2:]).reshape(-1, 1, 2)
        n, rvecs, tvecs = cv2.solveP3P(X[i].reshape(-1, 1, 3), uv, np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
        ok_cv += any(
            np.abs(cv2.Rodrigues(r)[0] - R[i]).sum() + np.abs(tv.ravel() - t[i]).sum() < 1e-6
            for r, tv in zip(rvecs, tvecs)
        )
    assert ok_pl >= 295 and ok_cv >= 250


@pytest.mark.slow
def test_p3p_standard_protocol_1e6(rng):
    rates = [_success_rate(rng, 100_000, unit_t=bool(k % 2))[0] for k in range(10)]
    assert np.mean(rates) >= 0.99999


@pytest.mark.parametrize("batch", [(), (7,), (2, 3)])
def test_p3p_batch_shapes_and_poselib_solution_sets(rng, batch):
    """Odd, empty-of-axes and multi-axis batches (the solver splits batches in two halves internally)."""
    n = int(np.prod(batch))
    b, X, R, t = _problems(rng, n)
    Rs, ts, valid = (np.asarray(a) for a in p3p(b.reshape(*batch, 3, 3), X.reshape(*batch, 3, 3)))
    assert Rs.shape == (*batch, 4, 3, 3) and ts.shape == (*batch, 4, 3) and valid.shape == (*batch, 4)
    Rs, ts, valid = Rs.reshape(n, 4, 3, 3), ts.reshape(n, 4, 3), valid.reshape(n, 4)
    assert (_best_error(Rs, ts, valid, R, t) < 1e-6).all()
    for i in range(n):  # every PoseLib solution is one of ours
        for pose in poselib.p3p(list(b[i]), list(X[i])):
            err = _best_error(Rs[i : i + 1], ts[i : i + 1], valid[i : i + 1], pose.R[None], pose.t[None])
            assert err[0] < 1e-6


def test_p3p_compiles_to_one_single_pass_fusion():
    """The solver's DAG is evaluated once per problem (re-evaluating it per output, the XLA CPU failure
    mode, made it 10-50x slower): every expensive op sits in the one multi-output fusion, and the two
    Cardano cube roots appear once in the whole program."""
    x = np.ones((64, 3, 3))
    hlo = jax.jit(p3p_solve).lower(x, x).compile().as_text()
    stages = [blk for blk in hlo.split("\n\n") if " reduce(" in blk]
    assert len(stages) == 1 and hlo.count(" cbrt(") == 2
    for op in (" sqrt(", " divide(", " atan2("):
        assert stages[0].count(op) == hlo.count(op) > 0


def test_p3p_hard_case_and_float32():
    b = np.array([[0, 0, 1], [2, 0, 1], [0, 2, 1.0]])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    Rs, ts, valid = (np.asarray(a) for a in p3p(b, X))
    err = _best_error(Rs[None], ts[None], valid[None], np.eye(3)[None], np.array([[0, 0, 0.5]]))
    assert err[0] < 1e-6
    Rs32, ts32, valid32 = p3p(b.astype(np.float32), X.astype(np.float32))
    assert Rs32.dtype == np.float32 and np.asarray(valid32).any()


@pytest.mark.parametrize(
    "X",
    [
        [[0, 0, 0], [1, 0, 0], [2, 0, 0]],  # collinear
        [[0, 0, 0], [0, 0, 0], [0, 1, 0]],  # repeated
        [[1, 1, 1], [1, 1, 1], [1, 1, 1]],
    ],
)
def test_p3p_degenerate_is_nan_free_and_invalid(X):
    b = np.array([[0, 0, 1], [2, 0, 1], [0, 2, 1.0]])
    Rs, ts, valid = (np.asarray(a) for a in p3p(b, np.asarray(X, float)))
    assert not valid.any() and np.isfinite(Rs).all() and np.isfinite(ts).all()
    Rs, ts, valid = (np.asarray(a) for a in p3p(np.ones((3, 3)), np.eye(3)))  # repeated bearings
    assert not valid.any() and np.isfinite(Rs).all()


def _pnp_problems(rng, B, N):
    R = Rotation.random(B, random_state=rng.integers(2**31)).as_matrix()
    t = np.c_[rng.normal(size=(B, 2)), rng.uniform(4, 10, B)]
    X = rng.uniform(-0.5, 0.5, (B, N, 3))
    Xc = np.einsum("bij,bnj->bni", R, X) + t[:, None]
    return Xc / np.linalg.norm(Xc, axis=-1, keepdims=True), X, R, t


def test_pnp_exact_masked_and_against_opencv(rng):
    b, X, R, t = _pnp_problems(rng, 64, 6)
    mask = np.ones((64, 6), bool)
    mask[:20, 0] = False
    mask[20:30, 3:] = False
    res = pnp(b, X, mask)
    assert np.asarray(res.valid).all()
    np.testing.assert_allclose(np.asarray(res.t)[30:], t[30:], atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.R)[30:], R[30:], atol=1e-8)
    assert np.asarray(res.ambiguous)[20:30].all() and not np.asarray(res.ambiguous)[30:].any()  # 3 points: P3P only
    # Noisy bearings: LM result agrees with OpenCV's iterative PnP on the same (pinhole) data.
    noisy = b + rng.normal(scale=2e-4, size=b.shape)
    res = pnp(noisy, X, settings=PnpSettings(loss="l2"))
    for i in range(5):
        uv = (noisy[i, :, :2] / noisy[i, :, 2:]).reshape(-1, 1, 2)
        rv0, tv0 = cv2.Rodrigues(R[i])[0], t[i].reshape(3, 1).copy()
        _, rv, tv = cv2.solvePnP(
            X[i].reshape(-1, 1, 3), uv, np.eye(3), None, rv0, tv0, True, flags=cv2.SOLVEPNP_ITERATIVE
        )  # OpenCV's LM from the true pose: the least-squares optimum of the image-plane error
        assert np.abs(np.asarray(res.t)[i] - tv.ravel()).max() < 5e-3
    cov = np.asarray(res.covariance)
    assert cov.shape == (64, 6, 6) and (np.linalg.eigvalsh(cov) > 0).all()


def test_pnp_robust_loss_rejects_an_outlier(rng):
    b, X, R, t = _pnp_problems(rng, 64, 6)  # same shapes as above: reuses the compiled program
    bad = b.copy()
    bad[:, 5] = bad[:, 5] + np.array([0.05, -0.04, 0.0])
    res_l2 = pnp(bad, X, settings=PnpSettings(loss="l2"))
    res_c = pnp(bad, X, settings=PnpSettings(loss="cauchy", loss_scale_rad=1e-3))
    err_l2 = np.abs(np.asarray(res_l2.t) - t).max()
    err_c = np.abs(np.asarray(res_c.t) - t).max()
    assert err_c < 0.1 * err_l2


def test_pnp_too_few_points_invalid(rng):
    b, X, R, t = _pnp_problems(rng, 64, 6)
    mask = np.zeros((64, 6), bool)
    mask[:, :2] = True
    res = pnp(b, X, mask)
    assert not np.asarray(res.valid).any() and np.isfinite(np.asarray(res.R)).all()
    with pytest.raises(ValueError, match="pnp"):
        pnp(b[:, :2], X[:, :2])
    # One problem without a batch axis, (N, 3): the docstring's (*, N, 3) with * empty.
    one = pnp(b[0], X[0])
    assert bool(one.valid)
    np.testing.assert_allclose(np.asarray(one.R), R[0], atol=1e-8)
    np.testing.assert_allclose(np.asarray(one.t), t[0], atol=1e-8)
    for bad in (0.0, -0.5):
        with pytest.raises(ValueError, match="initial_damping > 0"):
            PnpSettings(initial_damping=bad)
