"""A simulated GNSS/RTK receiver on the UAV: NMEA 0183 GGA + RMC and the same fixes as CSV.

Fixes are taken on whole multiples of the receiver period in UTC (as receivers do), converted
to camera time with the hidden clock offset (``t_utc_s = t_cam_s + clock_offset_s``), and the
antenna (body origin) position gets Gaussian RTK noise of a few cm. Heights are ellipsoidal in
the CSV; GGA carries the MSL altitude plus the geoid separation N (``h = H_msl + N``), with N a
documented constant for the origin (a receiver's geoid model is smooth over a flight area).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pymap3d

from evproc.errors import SimulationError

KNOTS_PER_MPS = 3600.0 / 1852.0


@dataclass(frozen=True)
class GnssSettings:
    """Receiver rate, noise, clock and geodetic origin."""

    rate_hz: float = 10.0
    """Fix rate, Hz (5-20)."""
    sigma_horizontal_m: float = 0.015
    """RTK-fixed noise per horizontal axis, m."""
    sigma_vertical_m: float = 0.025
    """RTK-fixed noise vertically, m."""
    origin_lat_deg: float = 49.3855
    """Latitude of the ENU origin, deg (default: near Temesvar, CZ, the thesis's field site)."""
    origin_lon_deg: float = 14.2590
    """Longitude of the ENU origin, deg."""
    origin_h_m: float = 450.0
    """Ellipsoidal height of the ENU origin, m."""
    geoid_separation_m: float = 45.2
    """Geoid separation N (ellipsoid minus MSL) written in GGA, m."""
    utc_start_s: float = 1755684000.0
    """Nominal UTC of camera time 0 before the random offset, s since 1970 (2025-08-20 10:00 UTC)."""
    max_offset_s: float = 5.0
    """The hidden clock offset is utc_start_s plus a uniform draw in [0, max_offset_s), s."""
    n_satellites: int = 18
    """Satellites in use, written in GGA."""
    hdop: float = 0.6
    """Horizontal dilution of precision, written in GGA."""

    def __post_init__(self) -> None:
        if not (1.0 <= self.rate_hz <= 50.0):
            raise SimulationError(f"gnss rate_hz must be in [1, 50], got {self.rate_hz}")
        if self.sigma_horizontal_m < 0 or self.sigma_vertical_m < 0:
            raise SimulationError("gnss noise sigmas must be >= 0")


def nmea_checksum(body: str) -> str:
    """XOR of the characters between '$' and '*', two upper-case hex digits."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def _sentence(body: str) -> str:
    return f"${body}*{nmea_checksum(body)}"


def _lat(lat_deg: float) -> tuple[str, str]:
    a = abs(lat_deg)
    d = int(a)
    return f"{d:02d}{(a - d) * 60.0:011.8f}", "N" if lat_deg >= 0 else "S"


def _lon(lon_deg: float) -> tuple[str, str]:
    a = abs(lon_deg)
    d = int(a)
    return f"{d:03d}{(a - d) * 60.0:011.8f}", "E" if lon_deg >= 0 else "W"


def _hms(t_utc_s: float) -> tuple[str, str]:
    # Round to the centisecond first so that 59.999 s never prints as "60.00".
    cs = int(round(t_utc_s * 100.0))
    dt = datetime.fromtimestamp(cs // 100, tz=timezone.utc)
    return f"{dt:%H%M%S}.{cs % 100:02d}", f"{dt:%d%m%y}"


def nmea_lines(t_utc_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, h_m: np.ndarray,
               vel_enu_mps: np.ndarray, settings: GnssSettings) -> list[str]:
    """GGA (quality 4, RTK fixed) and RMC (mode R) sentences for each fix, (N,) inputs, vel (N, 3)."""
    lines = []
    for i in range(t_utc_s.shape[0]):
        hms, date = _hms(float(t_utc_s[i]))
        la, ns = _lat(float(lat_deg[i]))
        lo, ew = _lon(float(lon_deg[i]))
        msl = float(h_m[i]) - settings.geoid_separation_m
        lines.append(_sentence(
            f"GPGGA,{hms},{la},{ns},{lo},{ew},4,{settings.n_satellites:02d},{settings.hdop:.1f},"
            f"{msl:.3f},M,{settings.geoid_separation_m:.3f},M,1.0,0000"))
        ve, vn = float(vel_enu_mps[i, 0]), float(vel_enu_mps[i, 1])
        speed_kn = np.hypot(ve, vn) * KNOTS_PER_MPS
        course = float(np.degrees(np.arctan2(ve, vn)) % 360.0)
        lines.append(_sentence(f"GPRMC,{hms},A,{la},{ns},{lo},{ew},{speed_kn:.3f},{course:.2f},{date},,,R"))
    return lines


@dataclass(frozen=True, eq=False)
class GnssLog:
    """Simulated fixes, shapes (N,)."""

    t_utc_s: np.ndarray
    """UTC of each fix, s since 1970."""
    t_cam_s: np.ndarray
    """Camera-clock time of each fix, s."""
    lat_deg: np.ndarray
    """Latitude, deg."""
    lon_deg: np.ndarray
    """Longitude, deg."""
    h_m: np.ndarray
    """Ellipsoidal height, m."""
    vel_enu_mps: np.ndarray
    """True ENU velocity at the fix (N, 3), m/s."""


def simulate_gnss(position_enu, velocity_enu, duration_s: float, clock_offset_s: float, seed: int,
                  settings: GnssSettings) -> GnssLog:
    """Fixes over camera time [0, duration_s); ``position_enu(t_s) -> (N, 3)``, likewise velocity."""
    period = 1.0 / settings.rate_hz
    k0 = int(np.ceil(clock_offset_s / period - 1e-9))
    k1 = int(np.ceil((clock_offset_s + duration_s) / period - 1e-9))
    t_utc = np.arange(k0, k1) * period
    t_cam = t_utc - clock_offset_s
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x6E55])))
    enu = position_enu(t_cam)
    noise = rng.standard_normal(enu.shape) * np.array(
        [settings.sigma_horizontal_m, settings.sigma_horizontal_m, settings.sigma_vertical_m])
    e, n, u = (enu + noise).T
    lat, lon, h = pymap3d.enu2geodetic(e, n, u, settings.origin_lat_deg, settings.origin_lon_deg, settings.origin_h_m)
    return GnssLog(t_utc, t_cam, np.asarray(lat), np.asarray(lon), np.asarray(h), velocity_enu(t_cam))


def write_gnss(log: GnssLog, nmea_path: Path, csv_path: Path, settings: GnssSettings) -> None:
    """Write ``gnss.nmea`` (GGA + RMC per fix) and ``gnss.csv`` (t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality)."""
    lines = nmea_lines(log.t_utc_s, log.lat_deg, log.lon_deg, log.h_m, log.vel_enu_mps, settings)
    nmea_path.write_text("\r\n".join(lines) + "\r\n")
    rows = ["t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality"]
    rows += [f"{t:.3f},{la:.10f},{lo:.10f},{h:.4f},4" for t, la, lo, h in zip(log.t_utc_s, log.lat_deg, log.lon_deg, log.h_m)]
    csv_path.write_text("\n".join(rows) + "\n")
