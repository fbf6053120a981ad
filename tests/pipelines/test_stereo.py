"""Stereo: N-view midpoint vs OpenCV DLT, CSV detections -> triangulated poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.errors import PipelineError
from evproc.kernels.camera import Camera
from evproc.pipelines.settings import ConstellationSettings, StereoSettings
from evproc.pipelines.stereo import (StereoModel, chain_extrinsics, load_detections_csv, process_chunk,
                                     triangulate)
from evproc.pipelines.windows import split_table


def _rig(baseline_m=0.36):
    T1 = np.eye(4)
    T1[0, 3] = -baseline_m  # cam1 is baseline_m to the right of cam0: p_c1 = p_c0 - (b, 0, 0)
    return np.stack([np.eye(4), T1])


def _T(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _converging_chain(n_cameras=3, seed=7):
    """Kalibr T_cn_cnm1 list of cameras on an arc, each turned towards a point 4 m in front of
    cam0 and rolled by a random angle, so consecutive extrinsics are general rotations."""
    rng = np.random.default_rng(seed)
    target = np.array([0.0, 0.0, 4.0])
    T_ci_c0 = [np.eye(4)]
    for i in range(1, n_cameras):
        centre = np.array([0.5 * i, 0.15 * (-1) ** i, 0.1 * i])
        z = (target - centre) / np.linalg.norm(target - centre)
        look = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])[0] * Rotation.from_rotvec([0, 0, rng.uniform(-1, 1)])
        R_ci_c0 = look.inv().as_matrix()
        T_ci_c0.append(_T(R_ci_c0, -R_ci_c0 @ centre))
    chain = [None] + [T_ci_c0[i] @ np.linalg.inv(T_ci_c0[i - 1]) for i in range(1, n_cameras)]
    return chain, np.stack(T_ci_c0)


@pytest.mark.parametrize("rig", ["parallel", "converging"])
@pytest.mark.parametrize("method", ["midpoint", "dlt"])
def test_triangulation_equals_opencv_dlt_without_noise(rng, method, rig):
    cam = Camera.pinhole_from_fov(640, 480, 70.0, 55.0)
    K = cam.camera_matrix()
    T = _rig() if rig == "parallel" else _converging_chain(2)[1]
    X = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(2, 8)])
    b = []
    for Ti in T:
        Xc = Ti[:3, :3] @ X + Ti[:3, 3]
        b.append(Xc / np.linalg.norm(Xc))
    P = [K @ Ti[:3] for Ti in T]
    uv = [(p @ np.append(X, 1))[:2] / (p @ np.append(X, 1))[2] for p in P]
    ref = cv2.triangulatePoints(P[0], P[1], uv[0].reshape(2, 1), uv[1].reshape(2, 1))
    np.testing.assert_allclose(triangulate(np.array(b), T, method), (ref[:3] / ref[3]).ravel(), atol=1e-7)


def test_midpoint_with_noise_is_close_to_dlt(rng):
    T = _rig()
    X = np.array([0.3, -0.2, 5.0])
    b = np.array([(Ti[:3, :3] @ X + Ti[:3, 3]) for Ti in T])
    b += rng.normal(scale=1e-3, size=b.shape)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    uv = b[:, :2] / b[:, 2:]
    ref = cv2.triangulatePoints(T[0][:3], T[1][:3], uv[0].reshape(2, 1), uv[1].reshape(2, 1))
    assert np.linalg.norm(triangulate(b, T) - (ref[:3] / ref[3]).ravel()) < 0.05


def test_chain_extrinsics_composes():
    T10, T21 = np.eye(4), np.eye(4)
    T10[0, 3], T21[1, 3] = 1.0, 2.0
    np.testing.assert_allclose(chain_extrinsics([None, T10, T21])[2][:3, 3], [1.0, 2.0, 0.0])
    # Kalibr's T_cn_cnm1 maps camera n-1's points into camera n: with rotations the order of the
    # product matters from 3 cameras on. Reference: carry a point through the chain one link at a time.
    chain = [None] + [_T(Rotation.random(random_state=s).as_matrix(), np.random.default_rng(s).normal(size=3))
                      for s in (1, 2, 3, 4)]
    T = chain_extrinsics(chain)
    p = np.array([0.3, -1.2, 4.0])
    for n in range(1, 5):
        p = chain[n][:3, :3] @ p + chain[n][:3, 3]
        np.testing.assert_allclose(T[n][:3, :3] @ np.array([0.3, -1.2, 4.0]) + T[n][:3, 3], p, atol=1e-12)
    with pytest.raises(PipelineError, match="camera 1"):
        chain_extrinsics([None, None])


@pytest.mark.parametrize("rig", ["parallel", "kalibr-chain-3"])
@pytest.mark.parametrize("method", ["midpoint", "dlt"])
def test_csv_detections_give_triangulated_poses(rng, tmp_path, method, rig):
    # A parallel pair and a 3-camera converging rig whose extrinsics come from a Kalibr chain.
    cam = Camera.pinhole_from_fov(640, 480, 70.0, 55.0)
    if rig == "parallel":
        T = T_model = _rig()
    else:  # detections made with the true extrinsics, solved with those composed from the chain
        chain, T = _converging_chain(3)
        T_model = chain_extrinsics(chain)
    K = cam.camera_matrix()
    leds = np.array([[0.18, 0.18, 0], [0.18, -0.18, 0], [-0.18, -0.18, 0], [-0.18, 0.18, 0]])
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    lines = ["t_us,cam,x_px,y_px,led_id"]
    truth = []
    for k in range(5):
        t_body = np.array([0.1 * k, 0.2, 4.0])
        truth.append(t_body)
        for c, Ti in enumerate(T):
            Xc = (leds @ R.T + t_body) @ Ti[:3, :3].T + Ti[:3, 3]
            uv = (Xc @ K.T)[:, :2] / Xc[:, 2:]
            assert np.all(Xc[:, 2] > 0) and np.all((uv > 0) & (uv < [640, 480]))
            for lid, (u, v) in enumerate(uv):
                if not (k == 2 and c >= 1 and lid == 3):  # one LED seen by cam0 only in window 2: 3 LEDs left
                    lines.append(f"{k * 20_000 + 5_000},{c},{u:.9f},{v:.9f},{lid}")
    path = tmp_path / "det.csv"
    path.write_text("\n".join(lines) + "\n")
    det = load_detections_csv(path, len(T))
    model = StereoModel(cameras=(cam,) * len(T), T_ci_c0=T_model, detector="csv", detector_settings=None,
                        detector_models=(), led_ids=np.arange(4), led_positions_m=leds, detections=det)
    poses, _ = split_table(process_chunk([], t0_us=0, n_windows=5, settings=StereoSettings(source="csv", method=method),
                                         window_us=20_000, step_us=20_000, model=model))
    assert poses["valid"].all() and poses["n_leds"].tolist() == [4, 4, 3, 4, 4]
    est = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    np.testing.assert_allclose(est, np.array(truth), atol=1e-6)
    q = np.stack([poses[k] for k in ("qx", "qy", "qz", "qw")], axis=1)
    np.testing.assert_allclose(np.abs(q @ Rotation.from_matrix(R).as_quat()), 1.0, atol=1e-9)
    assert np.all(poses["residual_px"] < 1e-6)


def test_csv_errors_name_file_and_row(tmp_path):
    bad = tmp_path / "d.csv"
    bad.write_text("t,cam,x,y\n1,0,2,3\n")
    with pytest.raises(PipelineError, match="header t_us,cam,x_px,y_px"):
        load_detections_csv(bad, 2)
    bad.write_text("t_us,cam,x_px,y_px\n1,0,2,3\n2,5,2,3\n")
    with pytest.raises(PipelineError, match="row 3 names camera 5"):
        load_detections_csv(bad, 2)


def test_stereo_grid_follows_constellation_settings():
    from evproc.pipelines.stereo import window_us_step

    assert window_us_step(StereoSettings(source="csv"), ConstellationSettings(output_hz=100, window_us=10_000)) == (
        10_000, 10_000)
