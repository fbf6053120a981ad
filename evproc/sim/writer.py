"""Files written beside a simulated recording (layout and fields in docs/formats.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from evproc.gt import tum as gt_tum
from evproc.gt.geodesy import CameraPose, GeodeticOrigin, write_camera_pose as gt_write_camera_pose
from evproc.gt.trajectory import Trajectory
from evproc.kernels.camera import Camera

TRUTH_FORMAT = "evproc-truth/1"
TUM_HEADER = "t_s tx ty tz qx qy qz qw"


def continuous_quats(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternions [x, y, z, w] (N, 4) of rotations (N, 3, 3), signs chosen without jumps."""
    q = Rotation.from_matrix(R).as_quat()
    if q.shape[0] > 1:
        flips = np.sum(q[1:] * q[:-1], axis=1) < 0
        sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
        q = q * sign[:, None]
    return q


def write_tum(path: Path, t_s: np.ndarray, R: np.ndarray, p: np.ndarray) -> None:
    """Ground truth ``t tx ty tz qx qy qz qw`` for poses (R (N, 3, 3), p (N, 3)) at t_s (N,), 1 us / 1 um."""
    gt_tum.write_tum(path, Trajectory(t_s, p, continuous_quats(R)), time_decimals=6, position_decimals=6,
                     header=TUM_HEADER)


def _kalibr_entry(camera: Camera, topic: str) -> dict:
    par = [float(v) for v in np.asarray(camera.params)]
    if camera.model == "pinhole-equi":
        model, coeffs = "equidistant", par[4:8]
    else:
        model, coeffs = "radtan", par[4:8]
    return {
        "camera_model": "pinhole",
        "intrinsics": par[:4],
        "distortion_model": model,
        "distortion_coeffs": coeffs,
        "resolution": [camera.width, camera.height],
        "rostopic": topic,
    }


def write_camchain(path: Path, cameras: list[Camera], poses: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Kalibr camchain: cam0 [, cam1 with T_cn_cnm1 = T_cam1_cam0 (maps cam0 points into cam1)]."""
    chain = {}
    for i, cam in enumerate(cameras):
        entry = _kalibr_entry(cam, f"/cam{i}/events")
        if i > 0:
            R_prev, p_prev = poses[i - 1]
            R_i, p_i = poses[i]
            T = np.eye(4)
            T[:3, :3] = R_i.T @ R_prev
            T[:3, 3] = R_i.T @ (p_prev - p_i)
            entry = {**entry, "T_cn_cnm1": [[float(v) for v in row] for row in T]}
        chain[f"cam{i}"] = entry
    path.write_text(yaml.safe_dump(chain, sort_keys=False, default_flow_style=None))


def write_camera_pose(path: Path, poses: list[tuple[np.ndarray, np.ndarray]], origin: tuple[float, float, float]) -> None:
    """camera_pose.yaml: ENU origin, cam0's pose at top level, every camera under ``cameras``."""
    o = GeodeticOrigin(*origin)
    cams = [CameraPose(o, np.asarray(p, float), continuous_quats(R[None])[0]) for R, p in poses]
    gt_write_camera_pose(path, cams[0], cameras={f"cam{i}": c for i, c in enumerate(cams)})


def write_visibility(path: Path, t_s: np.ndarray, visible: list[str]) -> None:
    """visibility.csv: ``t_s,visible_leds`` with the ids quoted, e.g. ``0.005000,"0,1,3"``."""
    rows = ["t_s,visible_leds"] + [f'{t:.6f},"{v}"' for t, v in zip(t_s, visible)]
    path.write_text("\n".join(rows) + "\n")


def write_truth(path: Path, doc: dict) -> None:
    """truth.yaml (``format: evproc-truth/1`` first)."""
    path.write_text(yaml.safe_dump({"format": TRUTH_FORMAT, **doc}, sort_keys=False, default_flow_style=None))
