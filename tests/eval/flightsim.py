"""A synthetic flight for evaluation tests: camera in ENU, UAV ground truth, NMEA log, noisy poses."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
import pynmea2
from scipy.spatial.transform import Rotation

from evproc.eval.poses import write_poses_parquet
from evproc.gt.geodesy import CameraPose, GeodeticOrigin, write_camera_pose


@dataclass
class Flight:
    folder: Path
    offset_s: float
    gt_cam: np.ndarray  # (N, 3) true positions in the camera frame at pose times
    t_us: np.ndarray
    est_cam: np.ndarray  # (N, 3) the positions written to poses.parquet
    origin: GeodeticOrigin
    r_enu_cam: Rotation
    cam_c: np.ndarray  # camera centre in ENU, m


def exact_errors_m(f: Flight, offset_s: float) -> np.ndarray:
    """(N,) the position errors evaluate() must report without alignment, from the files as written:
    gnss.nmea read by pynmea2, WGS84 -> ENU by pymap3d, linear interpolation at the pose times."""
    t, geo, day = [], [], None
    for line in (f.folder / "gnss.nmea").read_text().splitlines():
        msg = pynmea2.parse(line, check=True)
        if msg.sentence_type == "RMC":
            day = msg.datestamp  # each GGA follows its epoch's RMC
        else:
            t.append(dt.datetime.combine(day, msg.timestamp).replace(tzinfo=dt.timezone.utc).timestamp())
            geo.append((msg.latitude, msg.longitude, float(msg.altitude) + float(msg.geo_sep)))
    t, geo = np.array(t), np.array(geo)
    enu = np.column_stack(pymap3d.geodetic2enu(geo[:, 0], geo[:, 1], geo[:, 2], f.origin.lat_deg, f.origin.lon_deg,
                                               f.origin.h_m))
    t_pose = f.t_us * 1e-6 + offset_s
    gt = f.r_enu_cam.inv().apply(np.column_stack([np.interp(t_pose, t, enu[:, k]) for k in range(3)]) - f.cam_c)
    return np.linalg.norm(f.est_cam - gt, axis=1)


def _ddmm(v, width):
    deg = int(abs(v))
    return f"{deg:0{width}d}{(abs(v) - deg) * 60.0:010.7f}"


def _nmea_lines(t_utc, lat, lon, h, sep=40.0):
    out = []
    for ts, la, lo, hh in zip(t_utc, lat, lon, h):
        t = dt.datetime.fromtimestamp(round(float(ts), 2), tz=dt.timezone.utc)
        tod = t.strftime("%H%M%S.") + f"{t.microsecond // 10000:02d}"
        ns, ew = ("N" if la >= 0 else "S"), ("E" if lo >= 0 else "W")
        out.append(str(pynmea2.RMC("GP", "RMC", (tod, "A", _ddmm(la, 2), ns, _ddmm(lo, 3), ew, "1.0", "0.0",
                                                 t.strftime("%d%m%y"), "", ""))))
        out.append(str(pynmea2.GGA("GP", "GGA", (tod, _ddmm(la, 2), ns, _ddmm(lo, 3), ew, "4", "12", "0.6",
                                                 f"{hh - sep:.4f}", "M", f"{sep:.4f}", "M", "", ""))))
    return out


def make_flight(folder: Path, rng: np.random.Generator, *, duration_s: float = 40.0, noise_m: float = 0.3,
                pose_hz: float = 20.0, scale: float = 1.0) -> Flight:
    """Writes poses.parquet, gnss.nmea, camera_pose.yaml, gt_camera.tum and visibility.csv into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    origin = GeodeticOrigin(float(rng.uniform(40, 60)), float(rng.uniform(-10, 20)), 50.0)
    # Camera 1.5 m up, looking north and slightly up: camera z -> north.
    r_enu_cam = Rotation.from_matrix(np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])) * Rotation.from_euler(
        "x", 5, degrees=True)
    cam_c = np.array([0.0, 0.0, 1.5])
    pose = CameraPose(origin, cam_c, r_enu_cam.as_quat())
    write_camera_pose(folder / "camera_pose.yaml", pose)
    offset = 1.76e9 + float(rng.uniform(100, 200))

    def uav_enu(t):
        return np.column_stack([6 * np.sin(0.4 * t) * scale, (25 + 10 * np.sin(0.15 * t) + 3 * np.sin(0.9 * t)) * scale,
                                (6 + 2 * np.sin(0.3 * t)) * scale])

    # GNSS epochs fall on 10 ms boundaries of UTC; the UAV is sampled at that UTC instant.
    t_utc = np.round(np.arange(-5.0, duration_s + 5.0, 0.1) + offset, 2)
    p = uav_enu(t_utc - offset) + rng.normal(0, 0.02, (t_utc.size, 3))
    lat, lon, h = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], origin.lat_deg, origin.lon_deg, origin.h_m)
    (folder / "gnss.nmea").write_text("\r\n".join(_nmea_lines(t_utc, lat, lon, h)) + "\r\n")
    t_true = t_utc - offset
    p_enu_true = uav_enu(t_true)
    p_cam_dense = r_enu_cam.inv().apply(p_enu_true - cam_c)
    identity = np.tile([0, 0, 0, 1.0], (t_true.size, 1))
    np.savetxt(folder / "gt_camera.tum", np.column_stack([t_true, p_cam_dense, identity]))
    t_us = np.arange(0, int(duration_s * 1e6), int(1e6 / pose_hz), dtype=np.int64) + 50_000
    t_us = t_us[(t_us < 12e6) | (t_us > 14e6)]  # a detection gap
    gt_cam = r_enu_cam.inv().apply(uav_enu(t_us * 1e-6) - cam_c)
    est = gt_cam + rng.normal(0, noise_m, gt_cam.shape)
    write_poses_parquet(folder / "poses.parquet", t_us=t_us, positions=est, window_us=int(1e6 / pose_hz))
    t_vis = np.arange(0, duration_s, 1 / pose_hz) + 0.05
    (folder / "visibility.csv").write_text("t_s,visible_leds\n" + "".join(f"{t:.6f},\"0,1,2,3\"\n" for t in t_vis))
    return Flight(folder, offset, gt_cam, t_us, est, origin, r_enu_cam, cam_c)
