"""End to end on simulator scenes: accuracy against ground truth, chunking/worker invariance, resume."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from evproc.cli.main import main
from evproc.config import run_config_from_dict
from evproc.run import run

from simdata import gt_positions, simulated


@pytest.fixture(scope="module")
def uvdar(tmp_path_factory):
    return simulated(tmp_path_factory.mktemp("sim"), "uvdar", 0.6)


@pytest.fixture(scope="module")
def ring_sim(tmp_path_factory):
    return simulated(tmp_path_factory.mktemp("sim"), "ring", 1.2)


def _config(sim: Path, out: Path, pipeline="constellation", **extra):
    data = {"recording": str(sim / "recording.zarr"), "camera": str(sim / "camchain.yaml"),
            "marker": str(sim / "marker.yaml"), "output": str(out), "pipeline": pipeline,
            "schedule": {"n_workers": 0, "progress": False}, **extra}
    return run_config_from_dict(data, sim)


def _tree_bytes(out: Path) -> dict[str, bytes]:
    files = [out / "poses.parquet", out / "poses.tum", *sorted((out / "detections.zarr").rglob("*"))]
    return {str(p.relative_to(out)): p.read_bytes() for p in files if p.is_file()}


def test_constellation_tracks_ground_truth_and_ignores_chunking(uvdar, tmp_path):
    # The per-window estimator (the batch one, the constellation default, is tested below).
    one = run(config=_config(uvdar, tmp_path / "one", partition={"n_chunks": 1}, estimator="window"),
              log=lambda m: None)
    four = run(config=_config(uvdar, tmp_path / "four", partition={"n_chunks": 4}, estimator="window"),
               log=lambda m: None)
    assert one.schedule.n_chunks == 1 and four.schedule.n_chunks == 4
    assert _tree_bytes(tmp_path / "one") == _tree_bytes(tmp_path / "four")
    poses = pq.read_table(tmp_path / "one" / "poses.parquet").to_pydict()
    t_us = np.array(poses["t_us"])
    est = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    err = np.linalg.norm(est - gt_positions(uvdar, t_us), axis=1)
    # The uvdar scene hides 1-2 LEDs for stretches (issue 17): per-window poses exist where 3+ are seen.
    assert one.n_windows == 30 and len(t_us) >= 0.8 * np.sum(_visible_leds(uvdar, _window_centres(one)) >= 3)
    assert np.median(err) < 0.05 and np.percentile(err, 90) < 0.15
    tum = np.loadtxt(tmp_path / "one" / "poses.tum")
    np.testing.assert_allclose(tum[:, 0], t_us * 1e-6)
    assert not (tmp_path / "one" / "chunks").exists()


def _visible_leds(sim: Path, t_us: np.ndarray) -> np.ndarray:
    """LEDs visible at the window centres t_us (nearest visibility.csv sample)."""
    t_s, n = [], []
    for line in (sim / "visibility.csv").read_text().splitlines()[1:]:
        t, ids = line.split(",", 1)
        t_s.append(float(t))
        n.append(len([i for i in ids.strip('"').split(",") if i]))
    k = np.clip(np.searchsorted(np.array(t_s), np.asarray(t_us) * 1e-6), 0, len(t_s) - 1)
    return np.array(n)[k]


def _window_centres(result) -> np.ndarray:
    run_json = yaml.safe_load((result.output / "run.json").read_text())
    w = run_json["windows"]
    return run_json["inputs"]["t_first_us"] // w["step_us"] * w["step_us"] + w["step_us"] * np.arange(
        w["n_windows"]) + w["window_us"] // 2


def test_batch_estimator_gives_a_pose_where_two_leds_are_seen(uvdar, tmp_path):
    config = _config(uvdar, tmp_path / "b")
    assert config.estimator == "batch"  # the constellation pipeline's default
    res = run(config=config, log=lambda m: None)
    poses = pq.read_table(tmp_path / "b" / "poses.parquet").to_pydict()
    t_us = np.array(poses["t_us"])
    centres = _window_centres(res)
    assert np.all(np.isin(t_us, centres))
    seen2 = centres[_visible_leds(uvdar, centres) >= 2]
    assert np.mean(np.isin(seen2, t_us)) >= 0.95
    est = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    err = np.linalg.norm(est - gt_positions(uvdar, t_us), axis=1)
    two = np.array(poses["n_leds"]) >= 2
    # Issue 17's accuracy goal is a distance MAE <= 0.25 m. This flight ends in 7 windows with 2 LEDs
    # after the last 3-LED one, where the estimate drifts to 0.22 m (bench/RESULTS.md, issue 17).
    d_err = np.linalg.norm(est, axis=1) - np.linalg.norm(gt_positions(uvdar, t_us), axis=1)
    assert np.median(err[two]) < 0.05 and np.mean(np.abs(d_err[two])) < 0.25
    sigma = np.array(poses["sigma_distance_m"])
    assert np.all(np.isfinite(sigma)) and np.all(sigma > 0)
    # Windows left to the motion prior (< 2 LEDs, flag bit 4) say so in their uncertainty.
    prior = (np.array(poses["flags"]) & 16) > 0
    np.testing.assert_array_equal(prior, ~two)
    if prior.any():
        assert np.median(sigma[prior]) > np.median(sigma[two])


@pytest.mark.parametrize("method", ["conic", "papers"])
def test_ring_tracks_ground_truth(ring_sim, tmp_path, method):
    from scipy.spatial.transform import Rotation

    from evproc.pipelines.ring_pose import roll_pitch

    res = run(config=_config(ring_sim, tmp_path, "ring", camera_pose=str(ring_sim / "camera_pose.yaml"),
                             ring={"method": method}, partition={"n_chunks": 2}), log=lambda m: None)
    poses = pq.read_table(tmp_path / "poses.parquet").to_pydict()
    t_us = np.array(poses["t_us"])
    est = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    truth = gt_positions(ring_sim, t_us)
    rel = np.linalg.norm(est - truth, axis=1) / np.linalg.norm(truth, axis=1)
    assert res.n_windows == 12 and len(t_us) >= 10 and set(poses["leds_used"]) == {"ring"}
    if method == "conic":
        assert np.median(rel) < 0.02  # measured 1.3 % (2.8 % without the moved image and the tips scale)
        gt = np.loadtxt(ring_sim / "gt_camera.tum")
        q = np.stack([np.interp(t_us * 1e-6, gt[:, 0], gt[:, k]) for k in range(4, 8)], axis=1)
        normals = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
        rp = np.array([roll_pitch(n) for n in normals])
        assert np.median(np.abs(np.array(poses["roll_rad"]) - rp[:, 0])) < 0.05  # measured 0.028 rad
        assert np.median(np.abs(np.array(poses["pitch_rad"]) - rp[:, 1])) < 0.1  # measured 0.032 rad
    else:
        # The centre on the camera ray through (X_O, Y_O) (eq. (8) dropped the vertical offset when
        # X_O ~ 0): measured 1.8 % of the range.
        assert np.median(rel) < 0.05


def test_cli_run_flags_and_one_line_errors(uvdar, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["run", "--recording", str(uvdar / "recording.zarr"), "--camera", str(uvdar / "camchain.yaml"),
            "--marker", str(uvdar / "marker.yaml"), "-o", str(out), "--workers", "0", "--no-progress"]
    assert main(args) == 0
    assert "poses in 30 windows" in capsys.readouterr().out
    assert main(args) == 2
    assert "already holds" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"recording": "r.zarr", "camera": "c.yaml", "marker": "m.yaml", "output": "o",
                                   "constellation": {"outputhz": 5}}))
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown key 'outputhz' in constellation" in err


@pytest.mark.slow
def test_two_local_workers_give_identical_files(uvdar, tmp_path):
    run(config=_config(uvdar, tmp_path / "a", partition={"n_chunks": 3}), log=lambda m: None)
    res = run(config=_config(uvdar, tmp_path / "b", partition={"n_chunks": 3},
                             schedule={"n_workers": 2, "progress": False}), log=lambda m: None)
    assert res.schedule.where == "local:2 workers"
    assert _tree_bytes(tmp_path / "a") == _tree_bytes(tmp_path / "b")


KILLABLE = """
import sys
from evproc.config import run_config_from_dict
from evproc.run import run
from pathlib import Path
sim, out = Path(sys.argv[1]), sys.argv[2]
cfg = run_config_from_dict({{"recording": str(sim / "recording.zarr"), "camera": str(sim / "camchain.yaml"),
    "marker": str(sim / "marker.yaml"), "output": out, "partition": {{"n_chunks": 6}},
    "schedule": {{"n_workers": 0, "progress": False}}}}, sim)
run(config=cfg)
"""


@pytest.mark.slow
def test_killed_run_restarts_to_the_same_files(uvdar, tmp_path):
    out = tmp_path / "killed"
    script = KILLABLE.format()
    proc = subprocess.Popen([sys.executable, "-c", script, str(uvdar), str(out)])
    deadline = time.monotonic() + 300
    while len(list((out / "chunks").glob("chunk-*.npz"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.kill()
    proc.wait()
    assert 2 <= len(list((out / "chunks").glob("chunk-*.npz"))) < 6
    subprocess.run([sys.executable, "-c", script, str(uvdar), str(out)], check=True)
    subprocess.run([sys.executable, "-c", script, str(uvdar), str(tmp_path / "fresh")], check=True)
    assert _tree_bytes(out) == _tree_bytes(tmp_path / "fresh")


def test_stereo_constellation_tracks_ground_truth(tmp_path_factory, tmp_path):
    sim = simulated(tmp_path_factory.mktemp("sim"), "stereo", 0.3)
    data = {"pipeline": "stereo", "recordings": {"cam0": str(sim / "cam0.zarr"), "cam1": str(sim / "cam1.zarr")},
            "camera": str(sim / "camchain.yaml"), "marker": str(sim / "marker.yaml"), "output": str(tmp_path),
            "schedule": {"n_workers": 0, "progress": False}}
    res = run(config=run_config_from_dict(data, sim), log=lambda m: None)
    poses = pq.read_table(tmp_path / "poses.parquet").to_pydict()
    t_us = np.array(poses["t_us"])
    est = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    gt = np.loadtxt(sim / "gt_camera.tum")  # cam0 frame
    truth = np.stack([np.interp(t_us * 1e-6, gt[:, 0], gt[:, k]) for k in (1, 2, 3)], axis=1)
    assert res.n_windows == 15 and len(t_us) >= 10
    assert np.median(np.linalg.norm(est - truth, axis=1)) < 0.05
