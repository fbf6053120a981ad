"""Writes NMEA logs for tests with pynmea2 (independent of evproc's parser)."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pynmea2


def ddmm(value: float, width: int) -> str:
    deg = int(abs(value))
    minutes = (abs(value) - deg) * 60.0
    return f"{deg:0{width}d}{minutes:010.7f}"


def gga(t: dt.datetime, lat: float, lon: float, alt_msl: float, sep: float, quality: int) -> str:
    return str(pynmea2.GGA("GN", "GGA", (
        t.strftime("%H%M%S.") + f"{t.microsecond // 10000:02d}", ddmm(lat, 2), "N" if lat >= 0 else "S",
        ddmm(lon, 3), "E" if lon >= 0 else "W", str(quality), "14", "0.7", f"{alt_msl:.4f}", "M",
        f"{sep:.4f}", "M", "", "")))


def rmc(t: dt.datetime, lat: float, lon: float) -> str:
    return str(pynmea2.RMC("GN", "RMC", (
        t.strftime("%H%M%S.") + f"{t.microsecond // 10000:02d}", "A", ddmm(lat, 2), "N" if lat >= 0 else "S",
        ddmm(lon, 3), "E" if lon >= 0 else "W", "0.5", "90.0", t.strftime("%d%m%y"), "", "", "R")))


def write_log(path, t_utc_s: np.ndarray, lat: np.ndarray, lon: np.ndarray, h_ell: np.ndarray,
              *, sep_m: float = 47.3, quality: np.ndarray | None = None, extra: dict[int, str] | None = None) -> None:
    """One RMC + GGA pair per epoch (times rounded to 10 ms); ``extra`` inserts raw lines before epoch k."""
    quality = np.full(t_utc_s.size, 4) if quality is None else quality
    lines = []
    for k, ts in enumerate(t_utc_s):
        if extra and k in extra:
            lines.append(extra[k])
        t = dt.datetime.fromtimestamp(round(float(ts), 2), tz=dt.timezone.utc)
        lines.append(rmc(t, lat[k], lon[k]))
        lines.append(gga(t, lat[k], lon[k], h_ell[k] - sep_m, sep_m, int(quality[k])))
    with open(path, "w", newline="") as fh:
        fh.write("\r\n".join(lines) + "\r\n")
