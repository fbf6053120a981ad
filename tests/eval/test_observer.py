"""A camera on a moving UAV (thesis Sec. 4.3): relative ground truth from two tracks."""

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from evproc.errors import EvaluationError
from evproc.eval.poses import write_poses_parquet
from evproc.evaluate import evaluate
from evproc.gt.gnss_csv import write_gnss_csv
from evproc.gt.trajectory import GeodeticTrack, Trajectory
from evproc.gt.tum import write_tum


def _tracks(t):
    obs = np.column_stack([3 * np.sin(0.2 * t), 2 * np.cos(0.3 * t), 10 + 0.5 * t])
    tgt = obs + np.column_stack([5 * np.sin(0.5 * t), 20 + 8 * np.sin(0.25 * t), 2 * np.cos(0.4 * t)])
    yaw = Rotation.from_euler("z", 0.3 * np.sin(0.1 * t)[:, None]) * Rotation.from_euler("x", -90, degrees=True)
    return obs, tgt, yaw


def test_observer_with_attitude_gives_full_relative_positions(tmp_path, rng):
    t_gt = np.arange(0, 40, 0.01)
    obs, tgt, r_enu_body = _tracks(t_gt)
    write_tum(tmp_path / "obs.tum", Trajectory(t_gt, obs, r_enu_body.as_quat()))
    write_tum(tmp_path / "tgt.tum", Trajectory(t_gt, tgt, np.tile([0, 0, 0, 1.0], (t_gt.size, 1))))
    t_us = np.arange(1_000_000, 39_000_000, 50_000)
    o, g, r = _tracks(t_us * 1e-6)
    rel = r.inv().apply(g - o)
    noise = rng.normal(0, 0.05, rel.shape)
    write_poses_parquet(tmp_path / "poses.parquet", t_us=t_us, positions=rel + noise)
    res = evaluate(poses=tmp_path / "poses.parquet", ground_truth=tmp_path / "tgt.tum", gt_format="tum",
                   observer=tmp_path / "obs.tum", clock_offset=0.0)
    assert res.metrics["mode"] == "position"
    # The exact errors are the noise added; the tracks sampled at 100 Hz and interpolated linearly
    # (a few 1e-5 m) and the attitude interpolated (slerp) differ from them by < 1e-4 m.
    np.testing.assert_allclose(res.errors_m, np.linalg.norm(noise, axis=1), rtol=0, atol=1e-4)
    assert res.metrics["ate_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(noise ** 2, 1))), abs=1e-4)


def test_observer_without_attitude_is_range_only(tmp_path, rng):
    t_gnss = 1.76e9 + np.arange(0, 40, 0.1)
    obs, tgt, r_enu_body = _tracks(t_gnss - 1.76e9)
    for name, p in (("obs", obs), ("tgt", tgt)):
        lat, lon, h = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], 50.1, 14.4, 300.0)
        write_gnss_csv(tmp_path / f"{name}.csv", GeodeticTrack(t_gnss, lat, lon, h, np.full(t_gnss.size, 4)))
    t_us = np.arange(1_000_000, 39_000_000, 50_000)
    o, g, r = _tracks(t_us * 1e-6)
    rel = r.inv().apply(g - o)
    scale = 1 + rng.normal(0, 0.01, (rel.shape[0], 1))  # 1 % range noise, bearing exact
    write_poses_parquet(tmp_path / "poses.parquet", t_us=t_us, positions=rel * scale)
    res = evaluate(poses=tmp_path / "poses.parquet", ground_truth=tmp_path / "tgt.csv", gt_format="csv",
                   observer=tmp_path / "obs.csv", observer_format="csv")
    assert res.metrics["mode"] == "range-only" and res.metrics["axis_relative_pct"] is None
    assert abs(res.offset.offset_s - 1.76e9) < 0.05
    want = np.abs(np.linalg.norm(rel * scale, axis=1) - np.linalg.norm(rel, axis=1)).mean()
    assert res.metrics["range"]["mae_m"] == pytest.approx(want, rel=0.05)
    np.testing.assert_allclose(res.errors_m, np.abs(np.linalg.norm(res.est, axis=1) - res.ranges_m), atol=1e-9)
    with pytest.raises(EvaluationError, match="range-only"):
        evaluate(poses=tmp_path / "poses.parquet", ground_truth=tmp_path / "tgt.csv", gt_format="csv",
                 observer=tmp_path / "obs.csv", observer_format="csv", align="se3")
