"""Geodetic -> local ENU (pymap3d, WGS84) -> camera frame, and observer-relative ground truth.

Frames follow docs/architecture.md: ENU about a geodetic origin; camera frame is OpenCV's;
``T_a_b`` maps points of frame b into frame a. A static camera's pose comes from
``camera_pose.yaml`` (``format: evproc-camera-pose/1``): the ENU origin (ellipsoidal height),
the camera centre ``position_enu_m`` and ``q_enu_cam`` (x y z w, R_enu_cam).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
import yaml
from scipy.spatial.transform import Rotation

from evproc.errors import GroundTruthError
from evproc.gt.trajectory import GeodeticTrack, Trajectory
from evproc.yamlsafe import load_yaml

CAMERA_POSE_FORMAT = "evproc-camera-pose/1"


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of a local ENU frame."""

    lat_deg: float
    """Geodetic latitude, deg (WGS84)."""
    lon_deg: float
    """Geodetic longitude, deg (WGS84)."""
    h_m: float
    """Height above the WGS84 ellipsoid, m."""


@dataclass(frozen=True)
class CameraPose:
    """A static camera in a local ENU frame."""

    origin: GeodeticOrigin
    """Geodetic origin of the ENU frame."""
    position_enu_m: np.ndarray
    """Camera centre in ENU, m, shape (3,)."""
    q_enu_cam: np.ndarray
    """Unit quaternion x y z w of R_enu_cam (camera-frame vectors -> ENU), shape (4,)."""

    def rotation_enu_cam(self) -> Rotation:
        return Rotation.from_quat(self.q_enu_cam)


def _floats(doc: dict, key: str, n: int, path: Path) -> np.ndarray:
    try:
        arr = np.asarray(doc[key], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        raise GroundTruthError(f"{path}: key {key!r} missing or not numeric") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise GroundTruthError(f"{path}: key {key!r} must be {n} finite numbers, got {doc[key]!r}")
    return arr


def load_camera_pose(path: str | Path, *, camera: str | None = None) -> CameraPose:
    """Read ``camera_pose.yaml`` (evproc-camera-pose/1); ``camera`` picks an entry of ``cameras`` (stereo)."""
    path = Path(path)
    doc = load_yaml(path, GroundTruthError)
    if doc.get("format") != CAMERA_POSE_FORMAT:
        raise GroundTruthError(f"{path}: 'format' must be {CAMERA_POSE_FORMAT!r}")
    origin = doc.get("origin")
    if not isinstance(origin, dict):
        raise GroundTruthError(f"{path}: key 'origin' (lat_deg, lon_deg, h_m) missing")
    lat, lon, h = (float(_floats(origin, k, 1, path)[0]) for k in ("lat_deg", "lon_deg", "h_m"))
    if camera is not None:
        cams = doc.get("cameras") or {}
        if camera not in cams:
            raise GroundTruthError(f"{path}: no camera {camera!r} under 'cameras' (have {sorted(cams)})")
        doc = cams[camera]
    q = _floats(doc, "q_enu_cam", 4, path)
    if abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise GroundTruthError(f"{path}: q_enu_cam has norm {np.linalg.norm(q):.6g}, expected 1")
    return CameraPose(GeodeticOrigin(lat, lon, h), _floats(doc, "position_enu_m", 3, path), q)


def _pose_entry(pose: CameraPose) -> dict:
    o = pose.origin
    lat, lon, h = pymap3d.enu2geodetic(*pose.position_enu_m, o.lat_deg, o.lon_deg, o.h_m)
    return {
        "position_enu_m": [float(v) for v in pose.position_enu_m],
        "q_enu_cam": [float(v) for v in pose.q_enu_cam],
        "geodetic": {"lat_deg": float(lat), "lon_deg": float(lon), "h_m": float(h)},  # for people; not read
    }


def write_camera_pose(path: str | Path, pose: CameraPose, *, cameras: dict[str, CameraPose] | None = None) -> None:
    """Write ``camera_pose.yaml`` in the contract's layout: ``pose`` at the top level and, for a
    rig, every camera under ``cameras`` (:func:`load_camera_pose`'s ``camera`` picks one); each
    pose also states the camera centre's geodetic position. All poses share ``pose.origin``."""
    o = pose.origin
    if any(c.origin != o for c in (cameras or {}).values()):
        raise GroundTruthError(f"{path}: every camera of camera_pose.yaml must share one ENU origin")
    doc = {
        "format": CAMERA_POSE_FORMAT,
        "origin": {"lat_deg": float(o.lat_deg), "lon_deg": float(o.lon_deg), "h_m": float(o.h_m)},
        **_pose_entry(pose),
    }
    if cameras:
        doc["cameras"] = {name: _pose_entry(c) for name, c in cameras.items()}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def geodetic_to_enu(track: GeodeticTrack, origin: GeodeticOrigin, *, clock: str = "utc") -> Trajectory:
    """Fixes -> positions in the ENU frame about ``origin`` (exact WGS84, via ECEF)."""
    e, n, u = pymap3d.geodetic2enu(track.lat_deg, track.lon_deg, track.h_m,
                                   origin.lat_deg, origin.lon_deg, origin.h_m)
    return Trajectory(track.t_s, np.column_stack([e, n, u]), None, frame="enu", clock=clock)


def enu_to_camera(trajectory: Trajectory, pose: CameraPose) -> Trajectory:
    """ENU positions (and R_enu_body) -> camera frame: ``p_cam = R_enu_cam^T (p_enu - c)``."""
    if trajectory.frame not in ("enu", ""):
        raise GroundTruthError(f"enu_to_camera: trajectory is in frame {trajectory.frame!r}, expected 'enu'")
    r_cam_enu = pose.rotation_enu_cam().inv()
    p = r_cam_enu.apply(trajectory.positions - pose.position_enu_m)
    q = None
    if trajectory.quaternions is not None:
        q = (r_cam_enu * Rotation.from_quat(trajectory.quaternions)).as_quat()
    return Trajectory(trajectory.t_s, p, q, frame="camera", clock=trajectory.clock)


def track_distances(observer: Trajectory, target: Trajectory) -> np.ndarray:
    """Distances, m, (N,), between two synchronous ENU tracks sampled at the same times (thesis 4.3)."""
    if observer.positions.shape != target.positions.shape:
        raise GroundTruthError(f"track_distances: shapes {observer.positions.shape} and "
                               f"{target.positions.shape} differ (interpolate to common times first)")
    return np.linalg.norm(target.positions - observer.positions, axis=1)


def relative_positions(observer: Trajectory, target: Trajectory, *,
                       T_body_cam: np.ndarray | None = None) -> Trajectory:
    """Target positions (and attitude) in the camera frame of a moving observer.

    ``observer`` holds T_enu_body of the observing UAV (quaternions required), ``target`` the
    other UAV in ENU at the same times; ``T_body_cam`` (4, 4) is the camera mount on the
    observer (identity if None). ``p_cam = R_cam_body (R_enu_body^T (p_t - p_o) - t_body_cam)``.
    """
    if observer.quaternions is None:
        raise GroundTruthError("relative_positions: observer attitude is unknown; use track_distances")
    if observer.positions.shape != target.positions.shape:
        raise GroundTruthError("relative_positions: observer and target must be sampled at the same times")
    mount = np.eye(4) if T_body_cam is None else np.asarray(T_body_cam, dtype=np.float64)
    if mount.shape != (4, 4):
        raise GroundTruthError(f"relative_positions: T_body_cam has shape {mount.shape}, expected (4, 4)")
    r_body_enu = Rotation.from_quat(observer.quaternions).inv()
    r_cam_body = Rotation.from_matrix(mount[:3, :3]).inv()
    p_body = r_body_enu.apply(target.positions - observer.positions)
    p_cam = r_cam_body.apply(p_body - mount[:3, 3])
    q = None
    if target.quaternions is not None:
        q = (r_cam_body * r_body_enu * Rotation.from_quat(target.quaternions)).as_quat()
    return Trajectory(target.t_s, p_cam, q, frame="camera", clock=target.clock)
