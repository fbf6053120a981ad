"""Umeyama against evo's, and ATE RMSE parity with evo's APE on the same TUM pair (1e-9)."""

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.core.geometry import umeyama_alignment
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from evproc.errors import EvaluationError
from evproc.eval.align import umeyama
from evproc.evaluate import evaluate
from evproc.gt.trajectory import Trajectory
from evproc.gt.tum import write_tum


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_matches_evo(rng, with_scale):
    x = rng.normal(0, 5, (100, 3))
    r = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    y = 1.7 * x @ r.T + rng.normal(0, 3, 3) + rng.normal(0, 0.1, (100, 3))
    a = umeyama(x, y, with_scale=with_scale)
    r_e, t_e, s_e = umeyama_alignment(x.T, y.T, with_scale)
    np.testing.assert_allclose(a.rotation, r_e, atol=1e-12)
    np.testing.assert_allclose(a.translation, t_e, atol=1e-10)
    assert a.scale == pytest.approx(s_e, abs=1e-12)
    with pytest.raises(EvaluationError, match="degenerate"):
        umeyama(np.zeros((5, 3)), np.zeros((5, 3)), with_scale=False)
    # Two pairs leave the rotation about their line free: refused by count, before any solve.
    with pytest.raises(EvaluationError, match=r">= 3 point pairs, got 2"):
        umeyama(x[:2], y[:2], with_scale=with_scale)


def _evo_rmse(ref_path, est_path, align: str) -> float:
    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est)
    if align != "none":
        est.align(ref, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return ape.get_statistic(metrics.StatisticsType.rmse), ape.get_all_statistics()


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
def test_ate_rmse_equals_evo_ape(tmp_path, rng, align):
    n = 400
    t = 1000.0 + np.cumsum(rng.uniform(0.04, 0.06, n))
    gt = np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0) + [0, 0, 20]
    q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    r = Rotation.from_euler("xyz", rng.normal(0, 0.1, 3)).as_matrix()
    est = 0.9 * gt @ r.T + rng.normal(0, 0.5, 3) + rng.normal(0, 0.2, (n, 3))
    write_tum(tmp_path / "gt.tum", Trajectory(t, gt, q))
    write_tum(tmp_path / "est.tum", Trajectory(t, est, q))
    want, evo_stats = _evo_rmse(tmp_path / "gt.tum", tmp_path / "est.tum", align)
    res = evaluate(poses=tmp_path / "est.tum", ground_truth=tmp_path / "gt.tum", gt_format="tum",
                   clock_offset=0.0, align=align)
    assert res.metrics["counts"]["matched"] == n
    assert abs(res.metrics["ate_m"]["rmse"] - want) < 1e-9
    for key in ("mean", "median", "std", "min", "max", "sse"):
        assert abs(res.metrics["ate_m"][key] - evo_stats[key]) < 1e-8, key


def test_attitude_errors_through_evaluate(tmp_path, rng):
    from evproc.eval.poses import write_poses_parquet
    from evproc.eval.stats import roll_pitch_rad

    n = 200
    t = np.arange(n) * 0.05 + 1.0
    gt_p = rng.normal(0, 2, (n, 3)) + [0, 0, 15]
    gt_q = Rotation.random(n, random_state=rng.integers(1 << 31))
    write_tum(tmp_path / "gt.tum", Trajectory(t, gt_p, gt_q.as_quat()))
    est_q = gt_q * Rotation.from_euler("y", 2.0, degrees=True)
    t_us = np.round(t * 1e6).astype(np.int64)
    write_poses_parquet(tmp_path / "q.parquet", t_us=t_us, positions=gt_p, quaternions=est_q.as_quat())
    r = evaluate(poses=tmp_path / "q.parquet", ground_truth=tmp_path / "gt.tum", gt_format="tum", clock_offset=0.0)
    assert r.metrics["attitude_deg"]["rotation"]["mean"] == pytest.approx(2.0, abs=1e-6)
    roll, pitch = roll_pitch_rad(gt_q.as_quat())
    write_poses_parquet(tmp_path / "rp.parquet", t_us=t_us, positions=gt_p, roll_rad=roll + np.radians(1.5),
                        pitch_rad=pitch - np.radians(0.5))
    r = evaluate(poses=tmp_path / "rp.parquet", ground_truth=tmp_path / "gt.tum", gt_format="tum", clock_offset=0.0)
    assert r.metrics["attitude_deg"]["roll_abs"]["mean"] == pytest.approx(1.5, abs=1e-6)
    assert r.metrics["attitude_deg"]["pitch_abs"]["mean"] == pytest.approx(0.5, abs=1e-6)
    assert "rotation" not in r.metrics["attitude_deg"]


def test_orbslam_style_tum_against_euroc_mocap_sim3_matches_evo(tmp_path, rng):
    from evproc.gt.euroc import write_euroc

    n = 300
    t = 1.4036e9 + np.arange(n) * 0.05
    gt = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    write_euroc(tmp_path / "data.csv", Trajectory(t, gt, q))
    # Monocular SLAM: unknown scale, rotation and origin.
    r = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    est = 0.37 * (gt - gt[0]) @ r.T + rng.normal(0, 0.003, (n, 3))
    write_tum(tmp_path / "orb.tum", Trajectory(t, est, q))
    ref = file_interface.read_euroc_csv_trajectory(str(tmp_path / "data.csv"))
    e = file_interface.read_tum_trajectory_file(str(tmp_path / "orb.tum"))
    ref, e = sync.associate_trajectories(ref, e)
    e.align(ref, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    res = evaluate(poses=tmp_path / "orb.tum", ground_truth=tmp_path / "data.csv", gt_format="euroc",
                   clock_offset=0.0, align="sim3")
    assert res.metrics["counts"]["matched"] == n
    # evo pairs nearest stamps; evproc interpolates, and float-second TUM stamps differ from the integer-ns EuRoC
    # ones by < 1 us, which moves the interpolated ground truth by nanometres.
    assert abs(res.metrics["ate_m"]["rmse"] - ape.get_statistic(metrics.StatisticsType.rmse)) < 1e-7
    assert res.alignment.scale == pytest.approx(1 / 0.37, rel=1e-2)
