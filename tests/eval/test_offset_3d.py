"""The clock offset from the 3-D residual: right where the range correlation is confidently wrong,
an honest sigma, and a refusal (naming --clock-offset) where the offset is not determined."""

import numpy as np
import pytest
from evo.core.geometry import umeyama_alignment
from scipy.spatial.transform import Rotation

from evproc.cli.main import main
from evproc.errors import EvaluationError
from evproc.eval.offset import _aligned, refine_offset
from evproc.eval.poses import write_poses_parquet
from evproc.evaluate import evaluate
from evproc.gt.timealign import estimate_offset_xcorr
from evproc.gt.trajectory import Trajectory

OFFSET_S = 1.7e9 + 12.3456


def _sideways(t):
    """A sideways sweep at an almost constant 18 m range: the range signal barely moves."""
    x = 6 * np.sin(0.4 * t)
    return np.column_stack([x, 0.5 * np.sin(0.7 * t), np.sqrt(18.0 ** 2 - x ** 2) + 0.05 * np.sin(1.3 * t)])


def _two_clusters(rng, noise_m=0.15):
    """Poses in two short clusters (as a flight with the marker mostly hidden), GT at 10 Hz on a UTC-like clock."""
    t_gt = OFFSET_S + np.arange(-5, 40, 0.1)
    gt = Trajectory(t_gt, _sideways(t_gt - OFFSET_S) + rng.normal(0, 0.02, (t_gt.size, 3)), None, "camera")
    t = np.concatenate([np.arange(3, 4.5, 0.05), np.arange(20, 21.4, 0.05)])
    return t, _sideways(t) + rng.normal(0, noise_m, (t.size, 3)), gt


def _xcorr(t, p, gt):
    return estimate_offset_xcorr(t, np.linalg.norm(p, axis=1), gt.t_s, np.linalg.norm(gt.positions, axis=1))


def test_sideways_motion_the_range_peak_is_wrong_the_3d_residual_is_right():
    z, xcorr_errors = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        t, p, gt = _two_clusters(rng)
        coarse = _xcorr(t, p, gt)
        est = refine_offset(coarse, t_s=t, positions=p, gt=gt)
        xcorr_errors.append(abs(coarse.offset_s - OFFSET_S))
        assert abs(est.offset_s - OFFSET_S) < 0.08
        assert est.refined == "3d-residual" and est.coarse_offset_s == coarse.offset_s
        z.append((est.offset_s - OFFSET_S) / est.sigma_s)
    # The scalar range signal is useless here (seconds off), the 3-D residual is not.
    assert np.median(xcorr_errors) > 1.0
    # The Gauss-Newton sigma is honest: about 68 % of the errors within 1 sigma, about 95 % within 2.
    z = np.abs(np.array(z))
    assert 0.45 <= np.mean(z < 1) <= 0.85 and np.mean(z < 2) >= 0.8


def test_refined_offset_is_within_its_sigma_on_a_well_observed_flight():
    rng = np.random.default_rng(3)
    t_gt = OFFSET_S + np.arange(-5, 65, 0.1)
    truth = lambda t: np.column_stack([6 * np.sin(0.4 * t), 2 * np.sin(0.3 * t), 25 + 10 * np.sin(0.15 * t)])  # noqa: E731
    gt = Trajectory(t_gt, truth(t_gt - OFFSET_S), None, "camera")
    t = np.arange(0.5, 60, 0.05)
    p = truth(t) + rng.normal(0, 0.1, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)
    assert abs(est.offset_s - OFFSET_S) < 4 * est.sigma_s and est.sigma_s < 0.005
    assert est.fit_corr > 0.99 and est.contrast > 10
    assert est.residual_rms_m == pytest.approx(0.1 * np.sqrt(3), rel=0.1)


def test_hovering_uav_is_refused():
    rng = np.random.default_rng(5)
    t_gt = OFFSET_S + np.arange(-5, 40, 0.1)
    gt = Trajectory(t_gt, np.array([1.0, 0.5, 15.0]) + rng.normal(0, 0.02, (t_gt.size, 3)), None, "camera")
    t = np.arange(3, 20, 0.05)
    p = np.array([1.0, 0.5, 15.0]) + rng.normal(0, 0.1, (t.size, 3))
    with pytest.raises(EvaluationError, match="ill-determined.*--clock-offset"):
        refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)


def test_periodic_motion_under_se3_alignment_is_ambiguous_and_refused():
    # Two clusters of a periodic sweep: with a free rotation the sweep fits one period later as well.
    t, p, gt = _two_clusters(np.random.default_rng(1))
    with pytest.raises(EvaluationError, match="another offset .* fits almost as well"):
        refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt, align="se3")


def test_batched_weighted_umeyama_matches_evo(rng):
    k, n = 5, 40
    x = rng.normal(0, 3, (k, n, 3))
    w = (rng.uniform(size=(k, n)) > 0.3).astype(float)
    r_true = Rotation.random(k, random_state=1).as_matrix()
    y = 1.7 * np.einsum("kij,knj->kni", r_true, x) + rng.normal(0, 1, (k, 1, 3)) + rng.normal(0, 0.05, (k, n, 3))
    x[1, :, 2] *= -1  # a reflected set: Umeyama's sign term (eq. 43) must keep R a rotation
    for mode, with_scale in (("se3", False), ("sim3", True)):
        got = _aligned(x, y, w, mode)
        for i in range(k):
            sel = w[i] > 0
            r, t, c = umeyama_alignment(x[i, sel].T, y[i, sel].T, with_scale=with_scale)
            np.testing.assert_allclose(got[i, sel], (c * r @ x[i, sel].T).T + t, atol=1e-9)


def _write_flight(folder, t, p, gt):
    folder.mkdir(parents=True, exist_ok=True)
    write_poses_parquet(folder / "poses.parquet", t_us=np.round(t * 1e6).astype(np.int64), positions=p,
                        window_us=50_000)
    q = np.tile([0, 0, 0, 1.0], (gt.t_s.size, 1))
    np.savetxt(folder / "gt.tum", np.column_stack([gt.t_s, gt.positions, q]), fmt="%.6f")


def test_evaluate_uses_the_3d_offset_and_reports_its_sigma(tmp_path, capsys):
    t, p, gt = _two_clusters(np.random.default_rng(2))
    _write_flight(tmp_path / "f", t, p, gt)
    kw = dict(poses=tmp_path / "f" / "poses.parquet", ground_truth=tmp_path / "f" / "gt.tum", gt_format="tum")
    r = evaluate(**kw)
    truth = evaluate(**kw, clock_offset=OFFSET_S)
    assert abs(r.offset.offset_s - OFFSET_S) < 0.08
    # At the 3-D offset the ATE is the ATE at the true offset (the range peak's offset gives metres).
    assert r.metrics["ate_m"]["rmse"] == pytest.approx(truth.metrics["ate_m"]["rmse"], rel=0.05)
    assert r.metrics["clock_offset"]["sigma_s"] == r.offset.sigma_s > 0
    assert main(["evaluate", str(kw["poses"]), "--gt", str(kw["ground_truth"])]) == 0
    out = capsys.readouterr().out
    assert "+- " in out and "ms (xcorr-range)" in out


def test_ground_truth_of_another_flight_is_refused_in_one_line(tmp_path, capsys):
    rng = np.random.default_rng(4)
    t, p, _ = _two_clusters(rng)
    t_gt = OFFSET_S + np.arange(-5, 40, 0.1)
    wander = np.cumsum(rng.normal(0, 0.3, (t_gt.size, 3)), axis=0) + np.array([0.0, 0.0, 18.0])
    other = Trajectory(t_gt, wander, None, "camera")
    _write_flight(tmp_path / "f", t, p, other)
    rc = main(["evaluate", str(tmp_path / "f" / "poses.parquet"), "--gt", str(tmp_path / "f" / "gt.tum")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1
    assert "ill-determined" in err and "--clock-offset" in err


def test_hours_of_ground_truth_around_a_short_flight():
    # A 2 h, 10 Hz GNSS-like log and a 60 s flight at 50 Hz: the coarse grid is capped
    # (max_coarse_lags, max_coarse_poses), the refinement still uses every pose.
    rng = np.random.default_rng(11)
    # Chirped, so no stretch of the two hours repeats the flight (a periodic path would be ambiguous, and refused).
    truth = lambda t: np.column_stack([6 * np.sin(0.4 * t + 2e-4 * t * t), 2 * np.sin(0.3 * np.sqrt(2) * t),  # noqa: E731
                                       25 + 10 * np.sin(0.15 * np.pi / 3 * t)])
    t_gt = OFFSET_S - 3600 + np.arange(0, 7200, 0.1)
    gt = Trajectory(t_gt, truth(t_gt - OFFSET_S) + rng.normal(0, 0.02, (t_gt.size, 3)), None, "camera")
    t = np.arange(0.5, 60.5, 0.02)
    p = truth(t) + rng.normal(0, 0.1, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)
    assert abs(est.offset_s - OFFSET_S) < max(4 * est.sigma_s, 0.002)
    assert est.n_samples == t.size


def _sweep_truth(t):
    return np.column_stack([6 * np.sin(0.4 * t + 2e-3 * t * t), 2 * np.sin(0.3 * np.sqrt(2) * t),
                            25 + 10 * np.sin(0.15 * np.pi / 3 * t)])


def test_ground_truth_starting_after_the_first_pose_is_matched():
    # The log begins 3 s into a 40 s flight (it covers 92 % of the poses at the true offset).
    rng = np.random.default_rng(12)
    t_gt = OFFSET_S + np.arange(3.0, 60.0, 0.1)
    gt = Trajectory(t_gt, _sweep_truth(t_gt - OFFSET_S), None, "camera")
    t = np.arange(0.0, 40.0, 0.05)
    p = _sweep_truth(t) + rng.normal(0, 0.1, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)
    assert abs(est.offset_s - OFFSET_S) < 4 * est.sigma_s
    assert est.n_samples == int(np.sum(t + est.offset_s >= t_gt[0]))


def test_gaps_in_the_ground_truth_are_not_bridged():
    # A 2 s hole in the log: poses in it are left out, not compared with a straight line across it.
    rng = np.random.default_rng(13)
    t_gt = OFFSET_S + np.arange(-5.0, 50.0, 0.1)
    t_gt = t_gt[(t_gt < OFFSET_S + 10) | (t_gt > OFFSET_S + 12)]
    gt = Trajectory(t_gt, _sweep_truth(t_gt - OFFSET_S), None, "camera")
    t = np.arange(0.5, 40.0, 0.05)
    p = _sweep_truth(t) + rng.normal(0, 0.05, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)
    before, after = t_gt[t_gt < OFFSET_S + 10][-1], t_gt[t_gt > OFFSET_S + 12][0]
    hole = (t + est.offset_s > before) & (t + est.offset_s < after)
    assert est.n_samples == int(np.sum(~hole)) and abs(est.offset_s - OFFSET_S) < 4 * est.sigma_s


def test_range_only_residual_recovers_the_offset():
    # Observer attitude unknown: the ground truth is (0, 0, distance) and ranges are compared.
    rng = np.random.default_rng(14)
    t_gt = OFFSET_S + np.arange(-5.0, 50.0, 0.1)
    d = np.linalg.norm(_sweep_truth(t_gt - OFFSET_S), axis=1)
    gt = Trajectory(t_gt, np.column_stack([np.zeros_like(d), np.zeros_like(d), d]), None, "camera")
    t = np.arange(0.5, 40.0, 0.05)
    p = _sweep_truth(t) + rng.normal(0, 0.05, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt, range_only=True)
    assert abs(est.offset_s - OFFSET_S) < 4 * est.sigma_s and est.sigma_s < 0.02
    assert est.residual_rms_m < 0.1


def test_a_small_precise_motion_is_accepted():
    # Mocap-like: 2 cm sweeps seen with 1 mm noise; the scatter sum is far below 1 m^2 yet the fit is sharp.
    rng = np.random.default_rng(15)
    small = lambda t: 0.02 * _sweep_truth(t) * np.array([1.0, 1.0, 0.0]) + np.array([0.0, 0.0, 3.0])  # noqa: E731
    t_gt = OFFSET_S + np.arange(-2.0, 25.0, 0.01)
    gt = Trajectory(t_gt, small(t_gt - OFFSET_S), None, "camera")
    t = np.arange(0.5, 20.0, 0.05)
    p = small(t) + rng.normal(0, 0.001, (t.size, 3))
    est = refine_offset(_xcorr(t, p, gt), t_s=t, positions=p, gt=gt)
    assert abs(est.offset_s - OFFSET_S) < 4 * est.sigma_s and est.fit_corr > 0.9
