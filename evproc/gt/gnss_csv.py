"""GNSS fixes as CSV: time, latitude, longitude, height (the simulator's ``gnss.csv``).

Header names are matched case-insensitively from a few common spellings; the first row must
be a header. Times are POSIX seconds (UTC); height is above the WGS84 ellipsoid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.trajectory import GeodeticTrack, sort_unique

_COLUMNS = {
    "t": ("t_utc_s", "t_s", "time", "timestamp", "t"),
    "lat": ("lat_deg", "latitude", "lat"),
    "lon": ("lon_deg", "longitude", "lon"),
    "h": ("h_ellipsoid_m", "h_m", "height", "height_m", "alt_ellipsoid_m"),
    "q": ("quality", "fix_quality", "q"),
}


def read_gnss_csv(path: str | Path, *, qualities: tuple[int, ...] | None = None) -> GeodeticTrack:
    """Read a GNSS CSV; with ``qualities`` keep only rows of those fix qualities (if a column exists)."""
    path = Path(path)
    with open(path, encoding="utf-8") as fh:
        header = [h.strip().lower() for h in fh.readline().lstrip("#").split(",")]
    pick = {}
    for key, names in _COLUMNS.items():
        hit = next((header.index(n) for n in names if n in header), None)
        if hit is None and key != "q":
            raise GroundTruthError(f"{path}: no {key!r} column (one of {', '.join(names)}) in header {header}")
        pick[key] = hit
    cols = [pick[k] for k in ("t", "lat", "lon", "h")] + ([pick["q"]] if pick["q"] is not None else [])
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise GroundTruthError(f"{path}: {str(exc).splitlines()[0]}") from None
    if data.shape[0] == 0:
        raise GroundTruthError(f"{path}: no rows")
    quality = data[:, 4].astype(np.int16) if data.shape[1] == 5 else np.full(data.shape[0], -1, np.int16)
    keep = np.ones(data.shape[0], bool) if qualities is None or data.shape[1] < 5 else np.isin(quality, qualities)
    data, quality = data[keep], quality[keep]
    if data.shape[0] == 0:
        raise GroundTruthError(f"{path}: no rows of quality {qualities}")
    idx = sort_unique(data[:, 0])
    try:
        return GeodeticTrack(data[idx, 0], data[idx, 1], data[idx, 2], data[idx, 3], quality[idx])
    except GroundTruthError as exc:
        raise GroundTruthError(f"{path}: {exc}") from None


def write_gnss_csv(path: str | Path, track: GeodeticTrack) -> None:
    """Write ``t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality``."""
    rows = np.column_stack([track.t_s, track.lat_deg, track.lon_deg, track.h_m, track.quality])
    np.savetxt(path, rows, delimiter=",", fmt=["%.6f", "%.10f", "%.10f", "%.4f", "%d"],
               header="t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality", comments="")
