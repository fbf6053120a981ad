"""Estimated poses as the pipelines write them: ``poses.parquet`` (contract) or ``poses.tum``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from evproc.errors import EvaluationError, GroundTruthError
from evproc.gt.tum import read_tum

REQUIRED = ("t_us", "x_m", "y_m", "z_m")


@dataclass(frozen=True)
class Poses:
    """Estimated UAV body poses in the camera frame, shapes ``(N,)``, ``(N, 3)``, ``(N, 4)``."""

    t_s: np.ndarray
    """Window-centre times, s, camera clock (strictly increasing)."""
    positions: np.ndarray
    """UAV body origin in the camera frame, m."""
    quaternions: np.ndarray | None
    """R_cam_body x y z w (NaN rows where unknown), or None if no pose has attitude."""
    roll_rad: np.ndarray | None
    """Estimated roll, rad (NaN where unknown), or None."""
    pitch_rad: np.ndarray | None
    """Estimated pitch, rad (NaN where unknown), or None."""
    window_t0_s: np.ndarray | None
    """Window starts, s, camera clock (parquet only)."""
    window_t1_s: np.ndarray | None
    """Window ends, s, camera clock (parquet only)."""
    flags: np.ndarray
    """uint32 flags (bit 0 gated outlier, bit 1 smoothed, bit 2 ambiguous)."""
    repeated_times: int = 0
    """TUM rows dropped because they repeated the time of the row before (the first is kept)."""
    n_leds: np.ndarray | None = None
    """LEDs seen in each pose's window (parquet only), or None."""
    sigma_distance_m: np.ndarray | None = None
    """1-sigma distance uncertainty (batch estimator; NaN where not estimated), m, or None."""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def _col(table: pa.Table, name: str) -> np.ndarray | None:
    if name not in table.column_names:
        return None
    return table.column(name).to_numpy().astype(np.float64)


def read_poses(path: str | Path) -> Poses:
    """Read ``poses.parquet`` (by its magic bytes) or a TUM file."""
    path = Path(path)
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PAR1":
        try:
            tr = read_tum(path)
        except GroundTruthError as exc:
            raise EvaluationError(f"{path}: neither poses.parquet nor a TUM file ({exc})") from None
        # The contract writes exact identity quaternions where attitude is unknown.
        q = tr.quaternions.copy()
        q[np.all(q == np.array([0.0, 0.0, 0.0, 1.0]), axis=1)] = np.nan
        return Poses(tr.t_s, tr.positions, q if np.isfinite(q).any() else None, None, None, None, None,
                     np.zeros(len(tr), np.uint32), repeated_times=tr.repeated_times)
    table = pq.read_table(path)
    missing = [c for c in REQUIRED if c not in table.column_names]
    if missing:
        raise EvaluationError(f"{path}: poses.parquet lacks columns {missing}")
    if table.num_rows == 0:
        raise EvaluationError(f"{path}: poses.parquet has no rows")
    t_us = table.column("t_us").to_numpy().astype(np.int64)
    order = np.argsort(t_us, kind="stable")
    if np.any(np.diff(t_us[order]) <= 0):
        raise EvaluationError(f"{path}: repeated t_us values in poses.parquet")
    pos = np.column_stack([_col(table, c) for c in ("x_m", "y_m", "z_m")])[order]
    q = None
    if all(c in table.column_names for c in ("qx", "qy", "qz", "qw")):
        q = np.column_stack([_col(table, c) for c in ("qx", "qy", "qz", "qw")])[order]
        if not np.any(np.all(np.isfinite(q), axis=1)):
            q = None
    roll, pitch = _col(table, "roll_rad"), _col(table, "pitch_rad")
    w0, w1 = _col(table, "window_t0_us"), _col(table, "window_t1_us")
    flags = table.column("flags").to_numpy().astype(np.uint32) if "flags" in table.column_names \
        else np.zeros(table.num_rows, np.uint32)
    return Poses(t_us[order] * 1e-6, pos, q,
                 None if roll is None else roll[order], None if pitch is None else pitch[order],
                 None if w0 is None else w0[order] * 1e-6, None if w1 is None else w1[order] * 1e-6,
                 flags[order],
                 n_leds=None if "n_leds" not in table.column_names else
                 table.column("n_leds").to_numpy().astype(np.int64)[order],
                 sigma_distance_m=None if (sd := _col(table, "sigma_distance_m")) is None else sd[order])


def write_poses_parquet(path: str | Path, *, t_us: np.ndarray, positions: np.ndarray,
                        quaternions: np.ndarray | None = None, roll_rad: np.ndarray | None = None,
                        pitch_rad: np.ndarray | None = None, window_us: int = 0) -> None:
    """Write a contract-conformant ``poses.parquet`` (tests, and converting other systems' output)."""
    n = len(t_us)
    q = np.full((n, 4), np.nan) if quaternions is None else np.asarray(quaternions, np.float64)
    roll = np.full(n, np.nan) if roll_rad is None else np.asarray(roll_rad, np.float64)
    pitch = np.full(n, np.nan) if pitch_rad is None else np.asarray(pitch_rad, np.float64)
    t_us = np.asarray(t_us, np.int64)
    table = pa.table({
        "t_us": t_us, "window_t0_us": t_us - window_us // 2, "window_t1_us": t_us + (window_us - window_us // 2),
        "x_m": positions[:, 0], "y_m": positions[:, 1], "z_m": positions[:, 2],
        "distance_m": np.linalg.norm(positions, axis=1),
        "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
        "roll_rad": roll, "pitch_rad": pitch,
        "n_leds": np.full(n, 4, np.int16), "leds_used": pa.array(["0,1,2,3"] * n, pa.string()),
        "residual_px": np.zeros(n), "flags": np.zeros(n, np.uint32),
    })
    pq.write_table(table, path)
