"""End to end: the simulator folder, its EVT 3.0 file, determinism, and ground-truth consistency."""

import csv
import dataclasses

import cv2
import numpy as np
import pymap3d
import pytest
import yaml
from scipy.spatial.transform import Rotation

from evproc.cli.main import main
from evproc.errors import OutputError
from evproc.events import Events, Triggers
from evproc.io.evt3 import Evt3Reader
from evproc.sim.marker import load_marker
from evproc.sim.run import camera_sims, iter_slices, pps_triggers, simulate
from evproc.sim.scenes import make_scene
from evproc.store import open_store

DURATION_S = 0.12


@pytest.fixture(scope="module")
def uvdar(tmp_path_factory):
    out = tmp_path_factory.mktemp("uvdar")
    scene = make_scene("uvdar", duration_s=DURATION_S, seed=11, slice_us=40_000)
    return scene, simulate(scene, out, raw=True)


def _tum(path):
    return np.loadtxt(path, comments="#")


def test_folder_layout(uvdar):
    scene, res = uvdar
    names = {p.name for p in res.out_dir.iterdir()}
    assert {"recording.zarr", "recording.raw", "camchain.yaml", "marker.yaml", "camera_pose.yaml", "gt_world.tum",
            "gt_camera.tum", "gnss.nmea", "gnss.csv", "truth.yaml", "visibility.csv"} <= names
    store = open_store(res.out_dir / "recording.zarr")
    assert (store.width, store.height) == (1280, 720) and store.n_events == res.n_events[0]
    assert 0.5e6 < res.events_per_s < 20e6
    gt = _tum(res.out_dir / "gt_world.tum")
    assert np.all(np.diff(gt[:, 0]) <= 1 / 200 + 1e-9)


def test_raw_decodes_to_the_store(uvdar):
    _, res = uvdar
    store = open_store(res.out_dir / "recording.zarr")
    with Evt3Reader(res.out_dir / "recording.raw") as reader:
        chunks = list(reader.chunks())
    ev = Events.concatenate([c[0] for c in chunks])
    ref = store.read_range(0, store.n_events)
    for name in ("t", "x", "y", "p"):
        assert np.array_equal(getattr(ev, name), getattr(ref, name)), name
    tr, raw_tr = store.triggers(), Triggers.concatenate([c[1] for c in chunks])
    for name in ("t", "id", "value"):
        assert np.array_equal(getattr(raw_tr, name), getattr(tr, name)), name


def test_pps_edges_at_utc_seconds():
    tr = pps_triggers(1755684000.95, 0, 1_300_000)
    assert tr.t.tolist() == [50_000, 150_000, 1_050_000, 1_150_000]
    assert tr.value.tolist() == [1, 0, 1, 0] and tr.id.tolist() == [0, 0, 0, 0]


def test_output_is_deterministic_and_independent_of_slicing(uvdar):
    scene, res = uvdar
    store = open_store(res.out_dir / "recording.zarr")
    ref = store.read_range(0, store.n_events)
    cam = camera_sims(scene)[0]
    other = Events.concatenate([ev for _, ev in iter_slices(scene, cam, slice_us=17_000)])
    for name in ("t", "x", "y", "p"):
        assert np.array_equal(getattr(other, name), getattr(ref, name)), name
    reseeded = dataclasses.replace(scene, seed=12)
    changed = Events.concatenate([ev for _, ev in iter_slices(reseeded, camera_sims(reseeded)[0])])
    assert len(changed) != len(ref) or not np.array_equal(changed.t, ref.t)


def test_gt_camera_is_world_seen_from_camera_pose(uvdar):
    _, res = uvdar
    pose = yaml.safe_load((res.out_dir / "camera_pose.yaml").read_text())
    assert pose["format"] == "evproc-camera-pose/1"
    R_ec = Rotation.from_quat(pose["q_enu_cam"]).as_matrix()
    p_ec = np.array(pose["position_enu_m"])
    w, c = _tum(res.out_dir / "gt_world.tum"), _tum(res.out_dir / "gt_camera.tum")
    assert np.array_equal(w[:, 0], c[:, 0])
    np.testing.assert_allclose(c[:, 1:4], (w[:, 1:4] - p_ec) @ R_ec, atol=2e-6)
    R_cb = Rotation.from_quat(c[:, 4:]).as_matrix()
    R_wb = Rotation.from_quat(w[:, 4:]).as_matrix()
    np.testing.assert_allclose(R_cb, R_ec.T @ R_wb, atol=1e-8)


def test_gnss_times_match_truth_offset(uvdar):
    _, res = uvdar
    truth = yaml.safe_load((res.out_dir / "truth.yaml").read_text())
    gnss = np.loadtxt(res.out_dir / "gnss.csv", delimiter=",", skiprows=1, ndmin=2)
    t_cam = gnss[:, 0] - truth["clock_offset_s"]
    assert np.all((t_cam >= -1e-6) & (t_cam < DURATION_S)) and np.all(gnss[:, 4] == 4)
    # The fixes, mapped to ENU about camera_pose.yaml's origin, sit on gt_world.tum (RTK noise of cm).
    origin = yaml.safe_load((res.out_dir / "camera_pose.yaml").read_text())["origin"]
    enu = np.stack(pymap3d.geodetic2enu(gnss[:, 1], gnss[:, 2], gnss[:, 3], origin["lat_deg"], origin["lon_deg"],
                                        origin["h_m"]), axis=1)
    gt = _tum(res.out_dir / "gt_world.tum")
    ref = np.stack([np.interp(t_cam, gt[:, 0], gt[:, i]) for i in (1, 2, 3)], axis=1)
    g = truth["scene"]["gnss"]
    err = enu - ref
    assert np.all(np.abs(err[:, :2]) < 5 * g["sigma_horizontal_m"] + 2e-3)
    assert np.all(np.abs(err[:, 2]) < 5 * g["sigma_vertical_m"] + 2e-3)


def _led_pixels(res, t_s):
    """Independent projection of the marker LEDs through gt_camera.tum and camchain.yaml with OpenCV."""
    chain = yaml.safe_load((res.out_dir / "camchain.yaml").read_text())["cam0"]
    fx, fy, cx, cy = chain["intrinsics"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    marker = load_marker(res.out_dir / "marker.yaml")
    gt = _tum(res.out_dir / "gt_camera.tum")
    i = int(np.argmin(np.abs(gt[:, 0] - t_s)))
    rvec = cv2.Rodrigues(Rotation.from_quat(gt[i, 4:]).as_matrix())[0]
    pts = np.array([led.position_m for led in marker.leds])
    uv, _ = cv2.projectPoints(pts, rvec, gt[i, 1:4], K, np.array(chain["distortion_coeffs"]))
    return marker, uv.reshape(-1, 2)


def test_visible_leds_blink_at_their_frequency_where_opencv_projects_them(uvdar):
    _, res = uvdar
    store = open_store(res.out_dir / "recording.zarr")
    with open(res.out_dir / "visibility.csv", newline="") as f:
        rows = list(csv.reader(f))[1:]
    t_mid = 0.06
    row = min(rows, key=lambda r: abs(float(r[0]) - t_mid))
    visible = {int(v) for v in row[1].split(",") if v}
    assert len(visible) >= 2
    marker, uv = _led_pixels(res, t_mid)
    ev = store.read_window(int((t_mid - 0.004) * 1e6), int((t_mid + 0.004) * 1e6))
    for led, (u, v) in zip(marker.leds, uv):
        near = (np.abs(ev.x - u) <= 3) & (np.abs(ev.y - v) <= 3)
        if led.id not in visible:
            continue
        assert near.sum() > 50, led.id
        period_us = 1e6 / led.freq_hz
        phase = (ev.t[near] % period_us) / period_us
        on = ev.p[near] == 1
        # ON events follow rising edges (first half period), OFF events falling ones.
        assert np.mean(phase[on] < 0.5) > 0.9 and np.mean(phase[~on] >= 0.5) > 0.9, led.id


def test_refuses_to_overwrite(uvdar):
    scene, res = uvdar
    with pytest.raises(OutputError, match="already exists"):
        simulate(scene, res.out_dir)


def test_cli_smoke_stereo(tmp_path, capsys):
    out = tmp_path / "st"
    assert main(["simulate", "stereo", "-o", str(out), "--duration", "0.03", "--seed", "3", "--no-progress"]) == 0
    assert "events" in capsys.readouterr().out
    assert (out / "cam0.zarr").is_dir() and (out / "cam1.zarr").is_dir()
    chain = yaml.safe_load((out / "camchain.yaml").read_text())
    T = np.array(chain["cam1"]["T_cn_cnm1"])
    np.testing.assert_allclose(T[:3, 3], [-0.36, 0, 0], atol=1e-12)
    assert main(["simulate", "stereo", "-o", str(out), "--duration", "0.03"]) == 2


def test_fisheye_events_where_opencv_fisheye_projects_the_leds(tmp_path):
    scene = make_scene("uvdar", duration_s=0.02, seed=5, camera=dataclasses.replace(make_scene("uvdar").camera,
                                                                                    lens="fisheye"))
    res = simulate(scene, tmp_path)
    chain = yaml.safe_load((tmp_path / "camchain.yaml").read_text())["cam0"]
    assert chain["distortion_model"] == "equidistant"
    fx, fy, cx, cy = chain["intrinsics"]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    marker = load_marker(tmp_path / "marker.yaml")
    gt = _tum(tmp_path / "gt_camera.tum")
    i = len(gt) // 2
    R = Rotation.from_quat(gt[i, 4:]).as_matrix()
    pts = np.array([led.position_m for led in marker.leds]) @ R.T + gt[i, 1:4]
    uv, _ = cv2.fisheye.projectPoints(pts[:, None, :], np.zeros(3), np.zeros(3), K, np.array(chain["distortion_coeffs"]))
    uv = uv.reshape(-1, 2)
    with open(tmp_path / "visibility.csv", newline="") as f:
        row = list(csv.reader(f))[1 + i]
    visible = {int(v) for v in row[1].split(",") if v}
    assert visible
    store = open_store(res.stores[0])
    ev = store.read_window(int(gt[i, 0] * 1e6) - 3000, int(gt[i, 0] * 1e6) + 3000)
    for led, (u, v) in zip(marker.leds, uv):
        near = (np.abs(ev.x - u) <= 2) & (np.abs(ev.y - v) <= 2)
        assert (near.sum() > 20) == (led.id in visible), led.id


def test_cli_reports_bad_settings_in_one_line(tmp_path, capsys):
    assert main(["simulate", "uvdar", "-o", str(tmp_path / "x"), "--range-m", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "range_m" in err and "\n" not in err


def test_cli_ring_leds(tmp_path, capsys):
    out = tmp_path / "sparse"
    assert main(["simulate", "ring", "-o", str(out), "--duration", "0.02", "--ring-leds", "24", "--no-progress"]) == 0
    assert load_marker(out / "marker.yaml").ring.n_leds == 24
    assert main(["simulate", "uvdar", "-o", str(tmp_path / "x"), "--duration", "0.02", "--ring-leds", "24"]) == 2
    assert "ring" in capsys.readouterr().err
