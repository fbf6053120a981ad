"""Against the simulator's real output folder (contract): NMEA + camera_pose + PPS + visibility."""

import numpy as np
import pytest
import yaml

from evproc.eval.poses import write_poses_parquet
from evproc.evaluate import evaluate
from evproc.gt.timealign import interpolate
from evproc.gt.tum import read_tum

WORLD_ATOL_M = 1e-5  # the TUM files' printed precision (~1e-6 m here); a 1 mm bias fails


@pytest.mark.slow
def test_simulated_flight_offsets_and_accuracy(tmp_path):
    from evproc.sim.run import simulate
    from evproc.sim.scenes import make_scene

    out = tmp_path / "sim"
    simulate(make_scene("uvdar", duration_s=4.0, seed=3, range_m=15.0), out)
    truth = yaml.safe_load((out / "truth.yaml").read_text())["clock_offset_s"]
    gt = read_tum(out / "gt_camera.tum")
    t_us = np.arange(25_000, 4_000_000 - 25_000, 50_000)
    true = interpolate(gt, t_us * 1e-6, max_gap_s=0.1).positions
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 0.1, true.shape)
    write_poses_parquet(tmp_path / "poses.parquet", t_us=t_us, positions=true + noise, window_us=50_000)
    kw = dict(poses=tmp_path / "poses.parquet", ground_truth=out / "gnss.nmea", gt_format="nmea",
              camera_pose=out / "camera_pose.yaml", visibility=out / "visibility.csv", store=out / "recording.zarr")
    pps = evaluate(**kw, clock_offset="pps")
    assert abs(pps.offset.offset_s - truth) < 1e-5
    est = evaluate(**kw, clock_offset="estimate")
    assert abs(est.offset.offset_s - truth) < 0.05
    # Pose noise 0.1 m per axis plus the simulator's few-cm GNSS noise.
    assert 0.15 < pps.metrics["ate_m"]["rmse"] < 0.3
    assert 0.9 < pps.metrics["detection"]["rate"] <= 1.0
    world = evaluate(poses=tmp_path / "poses.parquet", ground_truth=out / "gt_world.tum", gt_format="tum",
                     camera_pose=out / "camera_pose.yaml", clock_offset=0.0)
    # gt_world.tum through camera_pose.yaml is the same truth as gt_camera.tum: the errors are the noise.
    np.testing.assert_allclose(world.errors_m, np.linalg.norm(noise, axis=1), rtol=0, atol=WORLD_ATOL_M)
    assert world.metrics["ate_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum(noise ** 2, 1))), abs=WORLD_ATOL_M)
