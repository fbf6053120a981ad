"""Statistics against literal brute-force references on fresh random inputs."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.eval import stats as st


def test_error_stats_and_cdf(rng):
    e = rng.exponential(0.3, 501)
    s = st.error_stats(np.concatenate([e, [np.nan]]))
    assert s["n"] == 501
    assert s["rmse"] == pytest.approx(np.sqrt(sum(v * v for v in e) / len(e)), rel=1e-12)
    assert s["median"] == sorted(e)[250]
    x, y = st.cdf(e)
    assert y[-1] == 1.0 and np.all(np.diff(x) >= 0)
    k = int(rng.integers(0, 501))
    assert y[np.searchsorted(x, x[k], side="right") - 1] == pytest.approx(np.mean(e <= x[k]))


def test_relative_axis_and_range_stats(rng):
    gt = rng.normal(0, 10, (300, 3)) + [0, 0, 30]
    est = gt + rng.normal(0, 0.5, gt.shape)
    rel = st.relative_axis_errors_pct(est, gt, min_abs_m=0.5)
    for k, a in enumerate("xyz"):
        vals = [abs(est[i, k] - gt[i, k]) / abs(gt[i, k]) * 100 for i in range(300) if abs(gt[i, k]) >= 0.5]
        assert rel[a]["mean_pct"] == pytest.approx(np.mean(vals), rel=1e-12)
        assert rel[a]["n"] + rel[a]["n_skipped"] == 300
    r = st.range_stats(est, gt)
    d = [abs(np.linalg.norm(est[i]) - np.linalg.norm(gt[i])) for i in range(300)]
    assert r["mae_m"] == pytest.approx(np.mean(d), rel=1e-12)
    assert r["relative_mean_pct"] == pytest.approx(np.mean([d[i] / np.linalg.norm(gt[i]) for i in range(300)]) * 100)


def test_error_vs_range_matches_brute_force(rng):
    e, r = rng.exponential(1, 1000), rng.uniform(0, 47, 1000)
    rows = st.error_vs_range(e, r, bin_m=5.0, min_count=3)
    for row in rows:
        sel = [e[i] for i in range(1000) if row["range_lo_m"] <= r[i] < row["range_hi_m"]]
        assert row["n"] == len(sel) >= 3
        assert row["median_m"] == pytest.approx(np.median(sel))
        assert row["rmse_m"] == pytest.approx(np.sqrt(np.mean(np.square(sel))))
    assert sum(row["n"] for row in rows) == 1000


def test_detection_rate_matches_brute_force(rng):
    t0 = np.sort(rng.uniform(0, 100, 300))
    t1 = t0 + rng.uniform(0.01, 0.6, 300)
    tv = rng.uniform(-1, 101, 2000)
    vis = rng.random(2000) < 0.8
    got = st.detection_rate(tv, vis, t0[::-1].copy(), t1[::-1].copy())
    covered = [any(a <= t < b for a, b in zip(t0, t1)) for t, v in zip(tv, vis) if v]
    assert got["n_visible"] == len(covered) and got["n_detected"] == sum(covered)


def test_attitude_errors(rng):
    gt = Rotation.random(100, random_state=rng.integers(1 << 31))
    delta = Rotation.from_euler("x", rng.normal(0, 0.02, (100, 1)))
    est = gt * delta
    err = st.attitude_errors_deg(est.as_quat(), gt.as_quat())
    np.testing.assert_allclose(err["angle"], np.degrees(delta.magnitude()), atol=1e-9)
    roll, pitch = st.roll_pitch_rad(gt.as_quat())
    e = gt.as_euler("ZYX")
    np.testing.assert_allclose(roll, e[:, 2]), np.testing.assert_allclose(pitch, e[:, 1])


@pytest.mark.parametrize("hop, length", [(0.05, 0.05), (0.025, 0.05)])
def test_detection_rate_on_the_window_grid_matches_brute_force(rng, hop, length):
    n_grid = 400
    starts = 10.0 + np.arange(n_grid) * hop
    have_pose = rng.random(n_grid) < 0.7
    have_pose[:2] = True
    tv = np.arange(9.0, 10.0 + n_grid * hop + 1.0, 0.005) + 0.001
    vis = (np.sin(tv * 0.9) > -0.3) & (rng.random(tv.size) < 0.9)
    got = st.detection_rate_windows(tv, vis, starts[have_pose], starts[have_pose] + length)
    # Brute force over a grid extended beyond the poses (visible windows outside them count as missed).
    ks = np.arange(-int(2 / hop), n_grid + int(2 / hop))
    vis_w = [k for k in ks if np.any(vis & (tv >= 10.0 + k * hop) & (tv < 10.0 + k * hop + length))]
    pose_k = set(np.flatnonzero(have_pose).tolist())
    assert got["n_visible"] == len(vis_w)
    assert got["n_detected"] == sum(k in pose_k for k in vis_w)
    assert got["n_not_visible_with_pose"] == len(pose_k - set(vis_w))


@pytest.mark.parametrize("n", [1, 64, 65, 129])
def test_roll_and_pitch_errors_against_scipy(rng, n):
    # Unrelated random attitudes (roll and pitch of est and gt all differ), at sizes on both sides
    # of the kernel's power-of-two padding: each error is est's angle minus gt's, wrapped, per
    # scipy's intrinsic ZYX decomposition.
    gt = Rotation.random(n, random_state=rng.integers(1 << 31))
    est = Rotation.random(n, random_state=rng.integers(1 << 31))
    err = st.attitude_errors_deg(est.as_quat(), gt.as_quat())
    e_est, e_gt = est.as_euler("ZYX"), gt.as_euler("ZYX")
    wrap = lambda a: np.degrees((a + np.pi) % (2 * np.pi) - np.pi)  # noqa: E731
    np.testing.assert_allclose(err["roll"], wrap(e_est[:, 2] - e_gt[:, 2]), atol=1e-7)
    np.testing.assert_allclose(err["pitch"], wrap(e_est[:, 1] - e_gt[:, 1]), atol=1e-7)
    np.testing.assert_allclose(err["angle"], np.degrees((gt.inv() * est).magnitude()), atol=1e-7)
