"""NMEA 0183 GNSS logs (GGA + RMC) -> :class:`GeodeticTrack`, streamed and vectorized.

GGA carries the fix (time of day, position, quality, altitude above MSL, geoid separation);
RMC carries the date. Every GGA takes its date from the nearest RMC in file order, with a
day added or removed where the two times of day straddle midnight. Height above the
ellipsoid is ``h = altitude_msl + geoid_separation`` (GGA fields 9 and 11).

The file is read in blocks of whole lines; each block is checked and split with numpy and
pyarrow compute (no per-line Python): checksums are XORs of a prefix-XOR array, fields are a
vectorized split. Checksum errors, no-fix lines and unknown sentences are counted, not fatal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from evproc.errors import GroundTruthError
from evproc.gt.trajectory import GeodeticTrack, sort_unique

_NUMBER = r"^[+-]?(\d+\.?\d*|\.\d+)$"
_DAY_S = 86400.0


@dataclass(frozen=True)
class NmeaSettings:
    """Which fixes to keep and how much of the file to hold at once."""

    qualities: tuple[int, ...] = (4,)
    """GGA fix qualities kept (4 = RTK fixed, 5 = RTK float, 1 = GPS, 2 = DGPS)."""
    block_bytes: int = 16 * 1024 * 1024
    """Bytes of the log parsed per block (bounds memory), B."""
    date: str | None = None
    """UTC date 'YYYY-MM-DD' used when the log has no RMC sentence (else GroundTruthError)."""


@dataclass
class NmeaStats:
    """What the parser met; ``summary()`` is the line a report shows."""

    lines: int = 0
    """Lines starting with '$'."""
    checksum_errors: int = 0
    """Sentences whose '*hh' checksum is missing or wrong."""
    gga: int = 0
    """GGA sentences with a good checksum."""
    rmc: int = 0
    """RMC sentences with a good checksum and a date."""
    no_fix: int = 0
    """GGA with quality 0 or empty position fields."""
    other_quality: int = 0
    """GGA fixes dropped because their quality is not in ``qualities``."""
    malformed: int = 0
    """GGA/RMC sentences with too few or unparsable fields."""
    duplicates: int = 0
    """Fixes dropped because an earlier fix has the same time."""
    kept: int = 0
    """Fixes returned."""
    quality_counts: dict[int, int] = field(default_factory=dict)
    """Number of GGA fixes per quality value (before filtering)."""

    def summary(self) -> str:
        return (f"{self.kept} fixes kept of {self.gga} GGA; {self.checksum_errors} checksum errors, "
                f"{self.no_fix} no-fix, {self.other_quality} other quality, {self.malformed} malformed")


def _line_bounds(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ends = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], ends + 1])
    ends = np.concatenate([ends, [buf.size]])
    return starts[starts < ends], ends[starts < ends]


def _checked_sentences(buf: np.ndarray, stats: NmeaStats) -> pa.Array:
    """The comma-split fields (``$`` talker+type first, checksum last) of sentences with a good checksum."""
    starts, ends = _line_bounds(buf)
    # Strip CR and surrounding blanks from line ends.
    trimmed = ends.copy()
    for _ in range(2):
        last = np.maximum(trimmed - 1, starts)
        strip = (trimmed > starts) & np.isin(buf[last], (13, 32, 9))
        trimmed = np.where(strip, trimmed - 1, trimmed)
    is_sentence = (buf[starts] == ord("$")) & (trimmed > starts)
    stats.lines += int(is_sentence.sum())
    star = trimmed - 3
    ok = is_sentence & (star > starts) & (buf[np.maximum(star, 0)] == ord("*"))
    hexval = np.full(starts.size, -1, np.int64)
    hi = buf[np.maximum(star + 1, 0)].astype(np.int64)
    lo = buf[np.maximum(star + 2, 0)].astype(np.int64)

    def nib(c: np.ndarray) -> np.ndarray:
        c = c | 32  # fold upper-case hex digits to lower case
        return np.where((c >= 48) & (c <= 57), c - 48, np.where((c >= 97) & (c <= 102), c - 87, -1))

    h, lnib = nib(hi), nib(lo)
    good_hex = ok & (h >= 0) & (lnib >= 0)
    hexval[good_hex] = h[good_hex] * 16 + lnib[good_hex]
    # NMEA checksum = XOR of the bytes strictly between '$' and '*' (prefix-XOR differences).
    acc = np.bitwise_xor.accumulate(buf)
    cs = acc[np.maximum(star - 1, 0)] ^ acc[starts]
    valid = good_hex & (cs.astype(np.int64) == hexval)
    stats.checksum_errors += int((is_sentence & ~valid).sum())
    if not valid.any():
        return pa.array([], pa.list_(pa.string()))
    # One string per line over the block itself (line spans are contiguous, so no gather is
    # needed); '*' becomes ',' so the checksum is a field of its own and never pollutes the last one.
    text = np.where(buf < 128, buf, np.uint8(ord("?")))  # NMEA is ASCII; keep the array valid UTF-8
    text[star[valid]] = ord(",")
    offsets = np.concatenate([starts, [buf.size]]).astype(np.int64)
    lines = pa.LargeStringArray.from_buffers(starts.size, pa.py_buffer(offsets), pa.py_buffer(text))
    return pc.split_pattern(lines.filter(pa.array(valid)), ",")


def _num(fields: pa.Array, i: int) -> np.ndarray:
    col = pc.list_element(fields, i)
    good = pc.match_substring_regex(col, _NUMBER)
    col = pc.if_else(good, col, pa.scalar(None, col.type))
    return pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)


def _str(fields: pa.Array, i: int) -> np.ndarray:
    return pc.fill_null(pc.list_element(fields, i), "").to_numpy(zero_copy_only=False).astype(str)


def _tod_s(v: np.ndarray) -> np.ndarray:
    """hhmmss.sss -> seconds of the day (NaN where invalid)."""
    hh = np.floor(v / 10000.0)
    mm = np.floor(v / 100.0) - hh * 100.0
    ss = v - hh * 10000.0 - mm * 100.0
    bad = (hh > 23) | (mm > 59) | (ss >= 61) | (v < 0)
    return np.where(bad, np.nan, hh * 3600.0 + mm * 60.0 + ss)


def _ddmm_deg(v: np.ndarray, hemi: np.ndarray, neg: str) -> np.ndarray:
    deg = np.floor(v / 100.0)
    return np.where(hemi == neg, -1.0, 1.0) * (deg + (v - deg * 100.0) / 60.0)


def _parse_block(fields: pa.Array, stats: NmeaStats, settings: NmeaSettings, base_line: int):
    kind = pc.utf8_slice_codeunits(pc.list_element(fields, 0), 3, 6).to_numpy(zero_copy_only=False)
    nfields = pc.list_value_length(fields).to_numpy(zero_copy_only=False)
    order = np.arange(len(fields), dtype=np.int64) + base_line

    is_gga = kind == "GGA"
    g_ok = is_gga & (nfields >= 13)  # fields 0-11 plus the checksum
    stats.malformed += int((is_gga & ~g_ok).sum())
    stats.gga += int(g_ok.sum())
    g = fields.filter(pa.array(g_ok))
    tod = _tod_s(_num(g, 1))
    lat = _ddmm_deg(_num(g, 2), _str(g, 3), "S")
    lon = _ddmm_deg(_num(g, 4), _str(g, 5), "W")
    qual = _num(g, 6)
    h = _num(g, 9) + np.nan_to_num(_num(g, 11))
    fix = np.isfinite(lat) & np.isfinite(lon) & (np.nan_to_num(qual) > 0)
    stats.no_fix += int((~fix).sum())
    parsed = fix & np.isfinite(tod) & np.isfinite(h)
    stats.malformed += int((fix & ~parsed).sum())
    q_int = np.where(parsed, np.nan_to_num(qual), -1).astype(np.int16)
    for q, c in zip(*np.unique(q_int[parsed], return_counts=True)):
        stats.quality_counts[int(q)] = stats.quality_counts.get(int(q), 0) + int(c)
    keep = parsed & np.isin(q_int, settings.qualities)
    stats.other_quality += int((parsed & ~keep).sum())
    gga = (order[g_ok][keep], tod[keep], lat[keep], lon[keep], h[keep], q_int[keep])

    is_rmc = kind == "RMC"
    r_ok = is_rmc & (nfields >= 11)  # fields 0-9 plus the checksum
    r = fields.filter(pa.array(r_ok))
    rtod = _tod_s(_num(r, 1))
    ddmmyy = _num(r, 9)
    good = np.isfinite(rtod) & np.isfinite(ddmmyy)
    stats.malformed += int((is_rmc & ~r_ok).sum() + (~good).sum())
    stats.rmc += int(good.sum())
    d = ddmmyy[good].astype(np.int64)
    dd, mo, yy = d // 10000, (d // 100) % 100, d % 100
    # Two-digit years: 80-99 are 1980-1999 (GPS began 1980), 00-79 are 2000-2079.
    year = np.where(yy >= 80, 1900 + yy, 2000 + yy)
    days = ((year - 1970).astype("datetime64[Y]").astype("datetime64[M]") + (mo - 1).astype("timedelta64[M]")
            ).astype("datetime64[D]") + (dd - 1).astype("timedelta64[D]")
    rmc = (order[r_ok][good], rtod[good], days.astype(np.int64).astype(np.float64) * _DAY_S)
    return gga, rmc


def _date_fixes(g_line, g_tod, r_line, r_tod, r_mid, settings: NmeaSettings, path: Path) -> np.ndarray:
    """Absolute POSIX seconds of each GGA from the RMC nearest to it in the file."""
    if r_line.size == 0:
        if settings.date is None:
            raise GroundTruthError(f"{path}: no RMC sentence gives the date; pass a date (NmeaSettings.date)")
        try:
            mid = np.datetime64(settings.date, "D").astype(np.int64) * _DAY_S
        except ValueError:
            raise GroundTruthError(f"NmeaSettings.date {settings.date!r} is not YYYY-MM-DD") from None
        r_line, r_tod, r_mid = np.array([0]), np.array([g_tod[0] if g_tod.size else 0.0]), np.array([mid])
    j = np.searchsorted(r_line, g_line)
    prev = np.clip(j - 1, 0, r_line.size - 1)
    nxt = np.clip(j, 0, r_line.size - 1)
    use = np.where(np.abs(g_line - r_line[prev]) <= np.abs(r_line[nxt] - g_line), prev, nxt)
    dt = g_tod - r_tod[use]
    # The RMC and GGA of one epoch are seconds apart; a half-day jump means midnight lies between.
    day_shift = np.where(dt < -_DAY_S / 2, 1.0, np.where(dt > _DAY_S / 2, -1.0, 0.0))
    return r_mid[use] + g_tod + day_shift * _DAY_S


def read_nmea(path: str | Path, settings: NmeaSettings | None = None) -> tuple[GeodeticTrack, NmeaStats]:
    """Parse a GGA/RMC log; returns the kept fixes (sorted, unique times) and the counts."""
    settings = settings or NmeaSettings()
    path = Path(path)
    if settings.block_bytes < 1024:
        raise GroundTruthError(f"NmeaSettings.block_bytes={settings.block_bytes} is below 1024 B")
    stats = NmeaStats()
    ggas, rmcs = [], []
    base_line = 0
    carry = b""
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(settings.block_bytes)
            data = carry + chunk
            if not data:
                break
            cut = data.rfind(b"\n") + 1 if chunk else len(data)
            block, carry = data[:cut], data[cut:]
            if cut == 0:
                carry = data
                continue
            fields = _checked_sentences(np.frombuffer(block, np.uint8), stats)
            gga, rmc = _parse_block(fields, stats, settings, base_line)
            base_line += len(fields)
            ggas.append(gga)
            rmcs.append(rmc)
            if not chunk:
                break
    if not ggas or stats.lines == 0:
        raise GroundTruthError(f"{path}: no NMEA sentences found")
    g_line, g_tod, lat, lon, h, qual = (np.concatenate(c) for c in zip(*ggas))
    r_line, r_tod, r_mid = (np.concatenate(c) for c in zip(*rmcs))
    t_s = _date_fixes(g_line, g_tod, r_line, r_tod, r_mid, settings, path)
    keep = sort_unique(t_s)
    stats.duplicates = int(t_s.size - keep.size)
    stats.kept = int(keep.size)
    if keep.size == 0:
        raise GroundTruthError(f"{path}: no fixes of quality {settings.qualities} ({stats.summary()})")
    return GeodeticTrack(t_s[keep], lat[keep], lon[keep], h[keep], qual[keep]), stats
