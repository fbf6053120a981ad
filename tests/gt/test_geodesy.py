"""Geodesy against pymap3d round trips and a brute-force camera-frame transform."""

import numpy as np
import pymap3d
import pytest
import yaml
from scipy.spatial.transform import Rotation

from evproc.errors import GroundTruthError
from evproc.gt.geodesy import (CameraPose, GeodeticOrigin, enu_to_camera, geodetic_to_enu, load_camera_pose,
                               relative_positions, track_distances, write_camera_pose)
from evproc.gt.trajectory import GeodeticTrack, Trajectory


def _origin(rng):
    return GeodeticOrigin(float(rng.uniform(-70, 70)), float(rng.uniform(-179, 179)), float(rng.uniform(-20, 300)))


def test_enu_round_trips_through_pymap3d(rng):
    o = _origin(rng)
    enu = rng.uniform(-500, 500, (200, 3))
    lat, lon, h = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], o.lat_deg, o.lon_deg, o.h_m)
    tr = geodetic_to_enu(GeodeticTrack(np.arange(200.0), lat, lon, h, np.full(200, 4)), o)
    np.testing.assert_allclose(tr.positions, enu, atol=1e-6)
    assert tr.frame == "enu" and tr.clock == "utc"


def test_camera_frame_matches_brute_force_and_yaml_round_trip(rng, tmp_path):
    q = Rotation.random(random_state=rng.integers(1 << 31)).as_quat()
    pose = CameraPose(_origin(rng), rng.normal(0, 10, 3), q)
    write_camera_pose(tmp_path / "camera_pose.yaml", pose)
    back = load_camera_pose(tmp_path / "camera_pose.yaml")
    np.testing.assert_allclose(back.q_enu_cam, q, atol=1e-15)
    p_enu = rng.normal(0, 50, (30, 3))
    q_body = Rotation.random(30, random_state=rng.integers(1 << 31)).as_quat()
    cam = enu_to_camera(Trajectory(np.arange(30.0), p_enu, q_body, "enu"), back)
    r_enu_cam = Rotation.from_quat(q).as_matrix()
    for k in range(30):
        np.testing.assert_allclose(cam.positions[k], r_enu_cam.T @ (p_enu[k] - pose.position_enu_m), atol=1e-9)
        want = r_enu_cam.T @ Rotation.from_quat(q_body[k]).as_matrix()
        np.testing.assert_allclose(Rotation.from_quat(cam.quaternions[k]).as_matrix(), want, atol=1e-12)


def test_bad_camera_pose_files(tmp_path):
    path = tmp_path / "camera_pose.yaml"
    path.write_text("format: evproc-camera-pose/1\norigin: {lat_deg: 1, lon_deg: 2, h_m: 3}\n"
                    "position_enu_m: [0, 0]\nq_enu_cam: [0, 0, 0, 1]\n")
    with pytest.raises(GroundTruthError, match="position_enu_m"):
        load_camera_pose(path)
    path.write_text("format: other\n")
    with pytest.raises(GroundTruthError, match="format"):
        load_camera_pose(path)


def test_moving_observer_relative_positions(rng):
    n = 40
    t = np.arange(n) * 0.1
    obs_p, tgt_p = rng.normal(0, 20, (n, 3)), rng.normal(0, 20, (n, 3))
    obs_q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    mount = np.eye(4)
    mount[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    mount[:3, 3] = rng.normal(0, 0.2, 3)
    obs, tgt = Trajectory(t, obs_p, obs_q, "enu"), Trajectory(t, tgt_p, None, "enu")
    rel = relative_positions(obs, tgt, T_body_cam=mount)
    # Brute force: the camera centre in ENU and its axes, then project the offset onto them.
    for k in range(n):
        r_enu_body = Rotation.from_quat(obs_q[k]).as_matrix()
        cam_c = obs_p[k] + r_enu_body @ mount[:3, 3]
        r_enu_cam = r_enu_body @ mount[:3, :3]
        np.testing.assert_allclose(rel.positions[k], r_enu_cam.T @ (tgt_p[k] - cam_c), atol=1e-9)
    # Distances between the tracks equal the relative range when the mount has no lever arm.
    rel0 = relative_positions(obs, tgt)
    np.testing.assert_allclose(np.linalg.norm(rel0.positions, axis=1), track_distances(obs, tgt), atol=1e-9)
    with pytest.raises(GroundTruthError, match="attitude"):
        relative_positions(tgt, obs)


def test_camera_pose_rig_round_trip_and_one_origin(rng, tmp_path):
    o = _origin(rng)
    cams = {f"cam{i}": CameraPose(o, rng.normal(0, 10, 3), Rotation.random(random_state=int(rng.integers(1 << 31))).as_quat())
            for i in range(3)}
    path = tmp_path / "camera_pose.yaml"
    write_camera_pose(path, cams["cam0"], cameras=cams)
    for name, want in cams.items():
        got = load_camera_pose(path, camera=name)
        assert got.origin == o
        np.testing.assert_allclose(got.position_enu_m, want.position_enu_m, atol=0)
        np.testing.assert_allclose(got.q_enu_cam, want.q_enu_cam, atol=0)
    np.testing.assert_allclose(load_camera_pose(path).position_enu_m, cams["cam0"].position_enu_m, atol=0)
    # The geodetic position written beside each pose is the camera centre (informational).
    doc = yaml.safe_load(path.read_text())
    lat, lon, h = pymap3d.enu2geodetic(*cams["cam2"].position_enu_m, o.lat_deg, o.lon_deg, o.h_m)
    np.testing.assert_allclose([doc["cameras"]["cam2"]["geodetic"][k] for k in ("lat_deg", "lon_deg", "h_m")],
                               [lat, lon, h], rtol=0, atol=1e-9)
    other = CameraPose(GeodeticOrigin(o.lat_deg + 1, o.lon_deg, o.h_m), np.zeros(3), np.array([0, 0, 0, 1.0]))
    with pytest.raises(GroundTruthError, match="one ENU origin"):
        write_camera_pose(path, cams["cam0"], cameras={"cam0": cams["cam0"], "cam1": other})
