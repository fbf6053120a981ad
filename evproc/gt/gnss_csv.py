"""GNSS fixes as CSV: time, latitude, longitude, height (the simulator's ``gnss.csv``).

Header names are matched case-insensitively from a few common spellings; the first line must
be a header (a leading '#' is allowed). Times are POSIX seconds (UTC); height is above the WGS84 ellipsoid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.nmea import QUALITY_PREFERENCE
from evproc.gt.textrows import first_of_repeats, numeric, read_rows
from evproc.gt.trajectory import GeodeticTrack

_COLUMNS = {
    "t": ("t_utc_s", "t_s", "time", "timestamp", "t"),
    "lat": ("lat_deg", "latitude", "lat"),
    "lon": ("lon_deg", "longitude", "lon"),
    "h": ("h_ellipsoid_m", "h_m", "height", "height_m", "alt_ellipsoid_m"),
    "q": ("quality", "fix_quality", "q"),
}


def read_gnss_csv(path: str | Path, *, qualities: tuple[int, ...] | None = None) -> GeodeticTrack:
    """Read a GNSS CSV; keep rows of ``qualities`` (None: the best quality present) where a quality column exists.

    Rows repeating the time of the row before keep the first (counted in
    ``GeodeticTrack.repeated_times``); a decreasing time is an error naming its line.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace") as fh:
        first = next((line for line in fh if line.strip()), "")
    header = [h.strip().lower() for h in first.lstrip("#").split(",")]
    pick = {}
    for key, names in _COLUMNS.items():
        hit = next((header.index(n) for n in names if n in header), None)
        if hit is None and key != "q":
            raise GroundTruthError(f"{path}: no {key!r} column (one of {', '.join(names)}) in header {header}")
        pick[key] = hit
    cols = [pick[k] for k in ("t", "lat", "lon", "h")] + ([pick["q"]] if pick["q"] is not None else [])
    rows = read_rows(path, header_rows=0 if first.lstrip().startswith("#") else 1)
    if not rows.fields:
        raise GroundTruthError(f"{path}: no rows")
    data = numeric(rows, path, "GNSS CSV", tuple(cols), min_columns=max(cols) + 1)
    line_no = rows.line_no
    quality = data[:, 4].astype(np.int16) if data.shape[1] == 5 else np.full(data.shape[0], -1, np.int16)
    if data.shape[1] == 5:
        if qualities is None:
            present = [q for q in QUALITY_PREFERENCE if np.any(quality == q)]
            qualities = tuple(present[:1]) or tuple(np.unique(quality).tolist())
        keep = np.isin(quality, qualities)
        data, quality, line_no = data[keep], quality[keep], line_no[keep]
    if data.shape[0] == 0:
        raise GroundTruthError(f"{path}: no rows of quality {qualities}")
    keep, repeated = first_of_repeats(data[:, 0], line_no, path)
    data, quality = data[keep], quality[keep]
    try:
        return GeodeticTrack(data[:, 0], data[:, 1], data[:, 2], data[:, 3], quality, repeated_times=repeated)
    except GroundTruthError as exc:
        raise GroundTruthError(f"{path}: {exc}") from None


def write_gnss_csv(path: str | Path, track: GeodeticTrack) -> None:
    """Write ``t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality``."""
    rows = np.column_stack([track.t_s, track.lat_deg, track.lon_deg, track.h_m, track.quality])
    np.savetxt(path, rows, delimiter=",", fmt=["%.6f", "%.10f", "%.10f", "%.4f", "%d"],
               header="t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality", comments="")
