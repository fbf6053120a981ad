"""``evproc evaluate`` on real ground-truth files: the TUM benchmark against itself, evo's georeferenced
example's shape, evo_ape parity on pairs built from evo's V102 estimate, and NMEA logs without a date."""

from __future__ import annotations

import datetime as dt
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation, Slerp

from evproc.cli.main import main
from evproc.evaluate import evaluate
from evproc.gt.tum import format_tum
from flightsim import make_flight

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "gt"))
from gt_realdata import real_gt  # noqa: E402


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_tum_benchmark_against_itself_is_zero_with_no_format_flag(capsys):
    path = real_gt("tum_freiburg1_xyz-groundtruth.txt")
    out = _json(capsys, ["evaluate", str(path), "--gt", str(path), "--clock-offset", "0", "--json"])
    assert out["gt_format"] == "tum" and out["ate_m"]["n"] == 3000 and out["ate_m"]["max"] == 0.0


def test_georeferenced_utm_epoch_shape_against_itself(tmp_path, capsys, rng):
    # evo's test/data/georeferenced.tum: UTM metres near 5.4e6, UNIX-epoch stamps every 1.3-1.4 s (sparser than
    # max_gap_s), so every pose fell "in a gap" although each one sits exactly on a ground-truth sample.
    n = 150
    t = 1.706282470098386526e9 + np.cumsum(np.where(np.arange(n) % 2, 1.3, 1.4))
    p = np.column_stack([4.580746e5 + np.cumsum(rng.normal(0, 1, n)), 5.42938e6 + np.cumsum(rng.normal(0, 1, n)),
                         162 + rng.normal(0, 0.1, n)])
    q = Rotation.random(n, random_state=1).as_quat()
    path = tmp_path / "georeferenced.tum"
    path.write_text("# Thanks to @frapit for the example data.\n# https://github.com/MichaelGrupp/evo/issues/687\n"
                    + "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in np.column_stack([t, p, q])))
    out = _json(capsys, ["evaluate", str(path), "--gt", str(path), "--gt-format", "tum", "--clock-offset", "0",
                         "--json"])
    assert out["ate_m"]["n"] == n and out["ate_m"]["max"] == 0.0 and out["counts"]["in_gt_gap"] == 0
    # Off the samples the gaps still hold, and the message says why.
    assert main(["evaluate", str(path), "--gt", str(path), "--clock-offset", "0.1"]) == 2
    assert "sampled every 1.3 s, more than max_gap_s 0.5 s" in capsys.readouterr().err


def _evo_ate(ref_path: Path, est_path: Path) -> float:
    from evo import main_ape
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    ref, est = sync.associate_trajectories(ref, est)
    return float(main_ape.ape(ref, est, metrics.PoseRelation.translation_part, align=True).stats["rmse"])


@pytest.fixture(scope="module")
def v102(tmp_path_factory):
    """evo's V102 estimate with its repeated stamps dropped (first kept), as evproc reads it."""
    from evproc.gt.tum import read_tum

    tr = read_tum(real_gt("evo_V102_estimate.tum"))
    path = tmp_path_factory.mktemp("v102") / "v102_first.tum"
    path.write_text(format_tum(tr.t_s, tr.positions, tr.quaternions, time_decimals=9))
    return tr, path


def test_evo_ape_parity_on_shared_stamps(v102, tmp_path, rng):
    tr, est_path = v102
    # Ground truth: the estimate moved by an SE(3) and 2 cm of noise, on the same stamps (evo pairs exactly).
    r, t0 = Rotation.from_rotvec(rng.normal(0, 1, 3)), rng.normal(0, 5, 3)
    gt = r.apply(tr.positions + rng.normal(0, 0.02, tr.positions.shape)) + t0
    (tmp_path / "gt.tum").write_text(format_tum(tr.t_s, gt, (r * Rotation.from_quat(tr.quaternions)).as_quat()))
    ours = evaluate(poses=est_path, ground_truth=tmp_path / "gt.tum", gt_format="tum", clock_offset=0.0,
                    align="se3").metrics["ate_m"]["rmse"]
    evo = _evo_ate(tmp_path / "gt.tum", est_path)
    assert ours == pytest.approx(evo, rel=1e-6)


@pytest.mark.parametrize("bias_m", [0.002, 0.0005])
def test_evo_ape_parity_on_a_200hz_ground_truth(v102, tmp_path, rng, bias_m):
    tr, est_path = v102
    # A 200 Hz ground truth whose stamps sit 1.3 ms off the estimate's: evo takes the nearest stamp, evproc
    # interpolates; the estimate is off by a smooth random walk (the "error") and an SE(3).
    t_gt = np.arange(tr.t_s[0] - 0.0013, tr.t_s[-1], 0.005)
    bias = gaussian_filter1d(np.cumsum(rng.normal(0, bias_m, (t_gt.size, 3)), axis=0), 200, axis=0)
    r, t0 = Rotation.from_rotvec(rng.normal(0, 1, 3)), rng.normal(0, 5, 3)
    pos = r.apply(CubicSpline(tr.t_s, tr.positions)(t_gt) + bias) + t0
    quat = (r * Slerp(tr.t_s, Rotation.from_quat(tr.quaternions))(np.clip(t_gt, tr.t_s[0], tr.t_s[-1]))).as_quat()
    (tmp_path / "gt.tum").write_text(format_tum(t_gt, pos, quat))
    ours = evaluate(poses=est_path, ground_truth=tmp_path / "gt.tum", gt_format="tum", clock_offset=0.0,
                    align="se3").metrics["ate_m"]["rmse"]
    evo = _evo_ate(tmp_path / "gt.tum", est_path)
    assert abs(ours - evo) / evo < 0.005


def test_repeated_pose_times_are_noted(tmp_path, capsys):
    path = real_gt("evo_V102_estimate.tum")
    out = _json(capsys, ["evaluate", str(path), "--gt", str(path), "--clock-offset", "0", "--json"])
    assert out["counts"]["repeated_pose_times"] == 4 and out["gt_notes"]["repeated_times"] == 4
    assert "poses: 4 rows repeat the time of the row before; the first of each is kept" in out["notes"]
    assert out["ate_m"]["n"] == 803 and out["ate_m"]["max"] == 0.0


def test_nmea_log_without_rmc_after_binary_needs_date(tmp_path, capsys, rng):
    f = make_flight(tmp_path / "f", rng, duration_s=20, noise_m=0.05)
    lines = (f.folder / "gnss.nmea").read_text().splitlines()
    day = dt.datetime.fromtimestamp(f.offset_s, tz=dt.timezone.utc).strftime("%Y-%m-%d")
    # Every GGA right after a binary frame, no line end between; no RMC at all.
    blob = b"".join(rng.integers(0, 256, 40, dtype=np.uint8).tobytes().replace(b"$", b"") + line.encode() + b"\r\n"
                    for line in lines if "GGA" in line)
    (f.folder / "ubx.log").write_bytes(blob)
    argv = ["evaluate", str(f.folder / "poses.parquet"), "--gt", str(f.folder / "ubx.log"), "--camera-pose",
            str(f.folder / "camera_pose.yaml"), "--clock-offset", repr(f.offset_s), "--json"]
    assert main(argv) == 2
    assert "--date YYYY-MM-DD" in capsys.readouterr().err
    out = _json(capsys, argv + ["--date", day])
    ref = _json(capsys, argv[:3] + [str(f.folder / "gnss.nmea")] + argv[4:])
    assert out["ate_m"]["rmse"] == pytest.approx(ref["ate_m"]["rmse"], rel=1e-9)
    fates = out["gt_notes"]["fates"]
    assert fates["kept"] == sum("GGA" in line for line in lines) and fates["dates"] == 0
    assert out["gt_notes"]["date_source"] == "given" and out["gt_notes"]["skipped_bytes"] > 0
    note = next(n for n in out["notes"] if n.startswith("NMEA: "))
    assert re.search(r"\d+ checksum errors, \d+ no fix, \d+ other quality, \d+ no height, \d+ malformed", note)
    assert "np.float64" not in json.dumps(out)


def test_report_figures_draw_the_whole_ground_truth_and_break_at_missing_poses(tmp_path, rng):
    from evproc.eval import report

    f = make_flight(tmp_path / "f", rng, duration_s=20, noise_m=0.05)
    r = evaluate(poses=f.folder / "poses.parquet", ground_truth=f.folder / "gnss.nmea", gt_format="nmea",
                 camera_pose=f.folder / "camera_pose.yaml", clock_offset=f.offset_s)
    # The flight has no poses between 12 and 14 s; the ground-truth path keeps every fix in between.
    in_gap = (r.gt_path_t_s > 12.05) & (r.gt_path_t_s < 13.95)
    assert in_gap.sum() == 19 and not np.any((r.t_s > 12.05) & (r.t_s < 13.95))
    assert r.gt_path_t_s[0] >= r.t_s[0] and r.gt_path_t_s[-1] <= r.t_s[-1]
    t, est = report._broken(r.t_s, r.est)
    gaps = np.flatnonzero(np.isnan(t))
    assert gaps.size == 1 and t[gaps[0] - 1] < 12.0 < 14.0 < t[gaps[0] + 1] and np.isnan(est[gaps[0]]).all()
    assert report._fig_3d(r) and report._fig_time(r)


def test_manifest_flights_detect_their_format_and_take_a_date(tmp_path, rng):
    from evproc.eval.dataset import evaluate_dataset

    f = make_flight(tmp_path / "f", rng, duration_s=15, noise_m=0.05)
    day = dt.datetime.fromtimestamp(f.offset_s, tz=dt.timezone.utc).strftime("%Y-%m-%d")
    gga_only = "".join(line + "\r\n" for line in (f.folder / "gnss.nmea").read_text().splitlines() if "GGA" in line)
    (f.folder / "gga.nmea").write_text(gga_only)
    (tmp_path / "dataset.yaml").write_text(
        "format: evproc-dataset/1\nflights:\n"
        f"  - {{name: a, poses: f/poses.parquet, ground_truth: f/gnss.nmea, camera_pose: f/camera_pose.yaml, "
        f"clock_offset: {f.offset_s!r}}}\n"
        f"  - {{name: b, poses: f/poses.parquet, ground_truth: f/gga.nmea, camera_pose: f/camera_pose.yaml, "
        f"clock_offset: {f.offset_s!r}, date: '{day}'}}\n")
    d = evaluate_dataset(manifest=tmp_path / "dataset.yaml")
    a, b = d.flights
    assert a.metrics["gt_format"] == b.metrics["gt_format"] == "nmea"
    np.testing.assert_array_equal(a.errors_m, b.errors_m)
    assert b.metrics["gt_notes"]["date_source"] == "given"
