"""Trajectories and geodetic tracks: the two shapes every ground-truth reader returns.

A :class:`Trajectory` is metric (ENU, camera frame, mocap frame); a :class:`GeodeticTrack` is
what a GNSS receiver reports (latitude, longitude, ellipsoidal height) and becomes a
``Trajectory`` through :mod:`evproc.gt.geodesy`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import GroundTruthError


def _check_times(t_s: np.ndarray, what: str) -> None:
    if t_s.ndim != 1:
        raise GroundTruthError(f"{what}: t_s has shape {t_s.shape}, expected (N,)")
    if not np.all(np.isfinite(t_s)):
        raise GroundTruthError(f"{what}: t_s holds non-finite times")
    if t_s.size > 1 and np.any(np.diff(t_s) <= 0):
        i = int(np.flatnonzero(np.diff(t_s) <= 0)[0])
        raise GroundTruthError(f"{what}: times not strictly increasing at index {i + 1} (t={float(t_s[i + 1])!r} s)")


@dataclass(frozen=True)
class Trajectory:
    """Timed positions, shapes ``t_s (N,)``, ``positions (N, 3)``, ``quaternions (N, 4)`` or None."""

    t_s: np.ndarray
    """float64 times, s (clock named by ``clock``), strictly increasing."""
    positions: np.ndarray
    """float64 positions, m, in ``frame``."""
    quaternions: np.ndarray | None = None
    """float64 unit Hamilton quaternions x y z w (rotation frame <- body), or None if unknown."""
    frame: str = ""
    """Name of the frame the positions are in, e.g. 'enu', 'camera', 'mocap'."""
    clock: str = ""
    """Name of the clock of ``t_s``, e.g. 'camera', 'utc'."""
    repeated_times: int = 0
    """Rows the reader dropped because they repeated the time of the row before (the first is kept)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", np.ascontiguousarray(self.t_s, dtype=np.float64))
        object.__setattr__(self, "positions", np.ascontiguousarray(self.positions, dtype=np.float64))
        n = self.t_s.shape[0] if self.t_s.ndim == 1 else -1
        _check_times(self.t_s, "Trajectory")
        if self.positions.shape != (n, 3):
            raise GroundTruthError(f"Trajectory: positions has shape {self.positions.shape}, expected ({n}, 3)")
        if self.quaternions is not None:
            q = np.ascontiguousarray(self.quaternions, dtype=np.float64)
            if q.shape != (n, 4):
                raise GroundTruthError(f"Trajectory: quaternions has shape {q.shape}, expected ({n}, 4)")
            norm = np.linalg.norm(q, axis=1)
            if np.any(~(norm > 1e-9)):
                raise GroundTruthError("Trajectory: quaternions contain a zero or non-finite row")
            object.__setattr__(self, "quaternions", q / norm[:, None])

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def quaternions_or_identity(self) -> np.ndarray:
        """Quaternions ``(N, 4)`` x y z w, identity rows when the trajectory has no attitude (for writers)."""
        if self.quaternions is None:
            return np.tile([0.0, 0.0, 0.0, 1.0], (len(self), 1))
        return self.quaternions

    def take(self, index: np.ndarray) -> "Trajectory":
        """Rows picked by an index or boolean mask (order kept)."""
        q = None if self.quaternions is None else self.quaternions[index]
        return Trajectory(self.t_s[index], self.positions[index], q, self.frame, self.clock)

    def shifted(self, dt_s: float, clock: str) -> "Trajectory":
        """The same samples with ``dt_s`` added to every time, now on ``clock``."""
        return Trajectory(self.t_s + dt_s, self.positions, self.quaternions, self.frame, clock, self.repeated_times)


@dataclass(frozen=True)
class GeodeticTrack:
    """GNSS fixes, shapes ``(N,)`` each: WGS84 latitude/longitude and ellipsoidal height."""

    t_s: np.ndarray
    """float64 POSIX times, s, UTC (or the log's own clock), strictly increasing."""
    lat_deg: np.ndarray
    """float64 geodetic latitude, deg."""
    lon_deg: np.ndarray
    """float64 geodetic longitude, deg."""
    h_m: np.ndarray
    """float64 height above the WGS84 ellipsoid, m."""
    quality: np.ndarray
    """int16 fix quality (GGA field 6: 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float; -1 unknown)."""
    repeated_times: int = 0
    """Fixes the reader dropped because they repeated the time of the fix before (the first is kept)."""

    def __post_init__(self) -> None:
        for name in ("t_s", "lat_deg", "lon_deg", "h_m"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        object.__setattr__(self, "quality", np.ascontiguousarray(self.quality, dtype=np.int16))
        _check_times(self.t_s, "GeodeticTrack")
        n = self.t_s.shape[0]
        for name in ("lat_deg", "lon_deg", "h_m", "quality"):
            if getattr(self, name).shape != (n,):
                raise GroundTruthError(f"GeodeticTrack: {name} has shape {getattr(self, name).shape}, expected ({n},)")
        if np.any(np.abs(self.lat_deg) > 90) or np.any(np.abs(self.lon_deg) > 180):
            raise GroundTruthError("GeodeticTrack: latitude/longitude out of range")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def take(self, index: np.ndarray) -> "GeodeticTrack":
        """Rows picked by an index or boolean mask (order kept)."""
        return GeodeticTrack(self.t_s[index], self.lat_deg[index], self.lon_deg[index], self.h_m[index],
                             self.quality[index])


def sort_unique(t_s: np.ndarray) -> np.ndarray:
    """Index that sorts ``t_s (N,)`` and keeps the first of repeated times (stable)."""
    order = np.argsort(t_s, kind="stable")
    keep = np.ones(order.size, bool)
    keep[1:] = np.diff(t_s[order]) > 0
    return order[keep]
