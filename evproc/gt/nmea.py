"""NMEA 0183 GNSS logs (GGA + RMC/ZDA) -> :class:`GeodeticTrack`, streamed and vectorized.

GGA carries the fix (time of day, position, quality, altitude above MSL, geoid separation);
RMC and ZDA carry the date. Every GGA takes its date from the nearest RMC/ZDA in byte order,
with a day added or removed where the two times of day straddle midnight; a log with neither
takes it from ``NmeaSettings.date``. Height above the ellipsoid is
``h = altitude_msl + geoid_separation`` (GGA fields 9 and 11).

Sentences are found anywhere in the byte stream (:mod:`evproc.gt.nmea_scan`: binary frames
interleaved, CR/LF/CRLF, NUL padding), in blocks cut at a ``$``; each block is checked and split
with numpy and pyarrow compute (no per-sentence Python). Times are kept in integer microseconds
until the end, so a fix's POSIX time is the correctly rounded float of its exact value. Every
sentence gets one fate, counted in :class:`NmeaStats`; only an empty result is an error.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from evproc.errors import GroundTruthError
from evproc.gt.nmea_scan import find_sentences, sentence_text
from evproc.gt.trajectory import GeodeticTrack, sort_unique

_NUMBER = r"^[+-]?(\d+\.?\d*|\.\d+)$"
_DAY_US = 86_400_000_000
QUALITY_PREFERENCE = (4, 5, 2, 3, 1, 6)
"""GGA qualities from best to worst (RTK fixed, RTK float, DGPS, PPS, GPS, dead reckoning)."""


@dataclass(frozen=True)
class NmeaSettings:
    """Which fixes to keep and how much of the file to hold at once."""

    qualities: tuple[int, ...] | None = None
    """GGA fix qualities kept (4 RTK fixed, 5 RTK float, 2 DGPS, 1 GPS); None: the best one present
    in the log, in the order of ``QUALITY_PREFERENCE`` (RTK fixed whenever the log has any)."""
    block_bytes: int = 16 * 1024 * 1024
    """Bytes of the log parsed per block (bounds memory), B."""
    max_sentence_bytes: int = 256
    """Longest sentence accepted, '$' to checksum, B (NMEA says 82; RTK receivers write ~100)."""
    date: str | None = None
    """UTC date 'YYYY-MM-DD' of the first fix, used when the log has no RMC or ZDA sentence."""


@dataclass
class NmeaStats:
    """The fate of every sentence (each sentence has exactly one); ``summary()`` is the report's line."""

    sentences: int = 0
    """Sentence candidates: '$' followed by an address field and a comma."""
    checksum_errors: int = 0
    """Sentences whose '*hh' checksum is missing or wrong."""
    malformed: int = 0
    """GGA/RMC/ZDA with too few or unparsable fields (a fix's time, position out of range, a date)."""
    no_fix: int = 0
    """GGA with quality 0 or empty position fields."""
    no_height: int = 0
    """GGA fixes with an empty altitude (2D fixes)."""
    other_quality: int = 0
    """GGA fixes dropped because their quality is not kept."""
    duplicates: int = 0
    """GGA fixes dropped because an earlier kept fix has the same time (e.g. two talkers)."""
    kept: int = 0
    """Fixes returned."""
    dates: int = 0
    """RMC and ZDA sentences that gave a date."""
    other_sentences: int = 0
    """Valid sentences of other types (GSV, VTG, GLL, TXT, PUBX, ...), ignored."""
    skipped_bytes: int = 0
    """Bytes outside every sentence (binary UBX/RTCM frames, comment lines); line ends and NUL not counted."""
    qualities_kept: tuple[int, ...] = ()
    """The GGA qualities kept (given, or the best one present)."""
    date_source: str = ""
    """'rmc/zda' or 'given' (NmeaSettings.date)."""
    quality_counts: dict[int, int] = field(default_factory=dict)
    """Number of GGA fixes with a height per quality value (before filtering)."""

    def fates(self) -> dict[str, int]:
        """Count of each fate; they add up to ``sentences``."""
        return {k: getattr(self, k) for k in ("kept", "checksum_errors", "no_fix", "other_quality", "no_height",
                                               "malformed", "duplicates", "dates", "other_sentences")}

    def summary(self) -> str:
        return (f"{self.kept} fixes kept (quality {','.join(map(str, self.qualities_kept))}) of {self.sentences} "
                f"sentences; {self.checksum_errors} checksum errors, {self.no_fix} no fix, "
                f"{self.other_quality} other quality, {self.no_height} no height, {self.malformed} malformed, "
                f"{self.duplicates} repeated times, {self.dates} RMC/ZDA dates, {self.other_sentences} other "
                f"sentences; {self.skipped_bytes} bytes outside sentences skipped")


def _block_fields(buf: np.ndarray, stats: NmeaStats, max_sentence_bytes: int) -> tuple[pa.Array, np.ndarray]:
    """Comma-split fields (``$`` talker+type first, checksum last) of the valid sentences, and their offsets."""
    s = find_sentences(buf, max_sentence_bytes=max_sentence_bytes)
    stats.sentences += int(s.start.size)
    stats.checksum_errors += int(np.count_nonzero(~s.valid))
    stats.skipped_bytes += s.skipped_bytes
    text, offsets = sentence_text(buf, s)
    lines = pa.LargeStringArray.from_buffers(offsets.size - 1, pa.py_buffer(offsets), pa.py_buffer(text))
    return pc.split_pattern(lines, ","), s.start[s.valid]


def _num(fields: pa.Array, i: int) -> np.ndarray:
    col = pc.list_element(fields, i)
    good = pc.match_substring_regex(col, _NUMBER)
    col = pc.if_else(good, col, pa.scalar(None, col.type))
    return pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)


def _str(fields: pa.Array, i: int) -> np.ndarray:
    return pc.fill_null(pc.list_element(fields, i), "").to_numpy(zero_copy_only=False).astype(str)


def _tod_us(v: np.ndarray) -> np.ndarray:
    """hhmmss.ssssss -> integer microseconds of the day (-1 where invalid or NaN)."""
    ok = np.isfinite(v) & (v >= 0) & (v < 240000)
    us = np.rint(np.where(ok, v, 0.0) * 1e6).astype(np.int64)  # exact for up to 6 decimals
    hh, mm, ss_us = us // 10**10, (us // 10**8) % 100, us % 10**8
    ok &= (hh <= 23) & (mm <= 59) & (ss_us < 61 * 10**6)  # 61: a leap second
    return np.where(ok, (hh * 3600 + mm * 60) * 10**6 + ss_us, -1)


def _ddmm_deg(v: np.ndarray, hemi: np.ndarray, neg: str) -> np.ndarray:
    """(d)ddmm.mmmm and hemisphere -> signed degrees (NaN where the minutes are out of range)."""
    deg = np.floor(v / 100.0)
    minutes = v - deg * 100.0
    return np.where(minutes < 60.0, np.where(hemi == neg, -1.0, 1.0) * (deg + minutes / 60.0), np.nan)


def _days_us(year: np.ndarray, month: np.ndarray, day: np.ndarray) -> np.ndarray:
    """Midnight of each calendar date as POSIX microseconds (-1 where the date does not exist)."""
    ok = (month >= 1) & (month <= 12) & (day >= 1) & (day <= 31) & (year >= 1970) & (year < 2200)
    y, m, d = (np.where(ok, a, b).astype(np.int64) for a, b in ((year, 1970), (month, 1), (day, 1)))
    first = (y - 1970).astype("datetime64[Y]").astype("datetime64[M]") + (m - 1).astype("timedelta64[M]")
    days = first.astype("datetime64[D]") + (d - 1).astype("timedelta64[D]")
    ok &= (days.astype("datetime64[M]") == first)  # 31 February rolls into March: not a date
    return np.where(ok, days.astype(np.int64) * _DAY_US, -1)


def _parse_block(fields: pa.Array, offset: np.ndarray, stats: NmeaStats):
    """GGA fixes (offset, tod_us, lat, lon, h, quality) and dates (offset, tod_us, midnight_us) of one block."""
    field0 = pc.list_element(fields, 0)
    kind = pc.utf8_slice_codeunits(field0, 3, 6).to_numpy(zero_copy_only=False)
    kind = np.where(pc.utf8_length(field0).to_numpy(zero_copy_only=False) == 6, kind, "")
    nfields = pc.list_value_length(fields).to_numpy(zero_copy_only=False)

    is_gga = kind == "GGA"
    g_ok = is_gga & (nfields >= 13)  # fields 0-11 plus the checksum
    g = fields.filter(pa.array(g_ok))
    tod = _tod_us(_num(g, 1))
    lat = _ddmm_deg(_num(g, 2), _str(g, 3), "S")
    lon = _ddmm_deg(_num(g, 4), _str(g, 5), "W")
    qual = _num(g, 6)
    h = _num(g, 9) + np.nan_to_num(_num(g, 11))
    has_pos = np.char.str_len(_str(g, 2)) + np.char.str_len(_str(g, 4)) > 0
    fix = has_pos & (np.nan_to_num(qual) > 0)
    parsed = fix & (tod >= 0) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180) & (qual == np.round(qual))
    with_h = parsed & np.isfinite(h)
    stats.no_fix += int(np.count_nonzero(~fix))
    stats.malformed += int(np.count_nonzero(is_gga & ~g_ok) + np.count_nonzero(fix & ~parsed))
    stats.no_height += int(np.count_nonzero(parsed & ~with_h))
    gga = (offset[g_ok][with_h], tod[with_h], lat[with_h], lon[with_h], h[with_h],
           qual[with_h].astype(np.int16))

    is_rmc, is_zda = kind == "RMC", kind == "ZDA"
    r_ok = is_rmc & (nfields >= 11)  # fields 0-9 plus the checksum
    r = fields.filter(pa.array(r_ok))
    ddmmyy = np.nan_to_num(_num(r, 9), nan=-1.0).astype(np.int64)
    yy = ddmmyy % 100
    # Two-digit years: 80-99 are 1980-1999 (GPS began 1980), 00-79 are 2000-2079.
    r_mid = _days_us(np.where(yy >= 80, 1900 + yy, 2000 + yy), (ddmmyy // 100) % 100, ddmmyy // 10000)
    r_mid[ddmmyy < 0] = -1
    z_ok = is_zda & (nfields >= 6)  # time, day, month, year plus the checksum
    z = fields.filter(pa.array(z_ok))
    z_mid = _days_us(*(np.nan_to_num(_num(z, i), nan=-1.0) for i in (4, 3, 2)))
    d_off = np.concatenate([offset[r_ok], offset[z_ok]])
    d_tod = np.concatenate([_tod_us(_num(r, 1)), _tod_us(_num(z, 1))])
    d_mid = np.concatenate([r_mid, z_mid])
    good = (d_tod >= 0) & (d_mid >= 0)
    stats.dates += int(np.count_nonzero(good))
    stats.malformed += int(np.count_nonzero(~good) + np.count_nonzero((is_rmc & ~r_ok) | (is_zda & ~z_ok)))
    stats.other_sentences += int(np.count_nonzero(~(is_gga | is_rmc | is_zda)))
    order = np.argsort(d_off[good], kind="stable")
    return gga, (d_off[good][order], d_tod[good][order], d_mid[good][order])


_DATE = re.compile(r"^\d{4}-\d{2}-\d{2}$")


def _given_date_us(date: str) -> int:
    bad = GroundTruthError(f"NMEA date {date!r} is not a calendar date YYYY-MM-DD")
    if not _DATE.match(date):
        raise bad
    y, m, d = (np.array([int(v)]) for v in date.split("-"))
    mid = int(_days_us(y, m, d)[0])
    if mid < 0:
        raise bad
    return mid


def _date_fixes(g_off, g_tod, dates, settings: NmeaSettings, stats: NmeaStats, path: Path) -> np.ndarray:
    """Absolute POSIX microseconds of each GGA from the RMC/ZDA nearest to it in the file."""
    d_off, d_tod, d_mid = dates
    if d_off.size:
        stats.date_source = "rmc/zda"
    elif settings.date is None:
        raise GroundTruthError(f"{path}: no RMC or ZDA sentence gives the date; pass the date "
                               "(--date YYYY-MM-DD, NmeaSettings.date)")
    else:
        # The given date is the first fix's; later fixes roll over at midnight like any other.
        stats.date_source = "given"
        d_off, d_tod, d_mid = g_off[:1], g_tod[:1], np.array([_given_date_us(settings.date)])
    j = np.searchsorted(d_off, g_off)
    prev = np.clip(j - 1, 0, d_off.size - 1)
    nxt = np.clip(j, 0, d_off.size - 1)
    use = np.where(np.abs(g_off - d_off[prev]) <= np.abs(d_off[nxt] - g_off), prev, nxt)
    dt = g_tod - d_tod[use]
    # The date sentence and the GGA of one epoch are seconds apart; a half-day jump means midnight lies between.
    day_shift = np.where(dt < -_DAY_US // 2, 1, np.where(dt > _DAY_US // 2, -1, 0))
    return d_mid[use] + g_tod + day_shift * _DAY_US


def _qualities(settings: NmeaSettings, stats: NmeaStats) -> tuple[int, ...]:
    if settings.qualities is not None:
        return tuple(settings.qualities)
    present = [q for q in QUALITY_PREFERENCE if stats.quality_counts.get(q, 0)]
    return (present[0],) if present else ()


def read_nmea(path: str | Path, settings: NmeaSettings | None = None) -> tuple[GeodeticTrack, NmeaStats]:
    """Parse a GGA/RMC/ZDA log; returns the kept fixes (sorted, unique times) and the fate counts."""
    settings = settings or NmeaSettings()
    path = Path(path)
    if settings.max_sentence_bytes < 16:
        raise GroundTruthError(f"NmeaSettings.max_sentence_bytes={settings.max_sentence_bytes} is below 16 B")
    window = settings.max_sentence_bytes + 3  # '$' ... '*' and the two hex digits
    if settings.block_bytes < max(1024, 2 * window):
        raise GroundTruthError(f"NmeaSettings.block_bytes={settings.block_bytes} is below "
                               f"{max(1024, 2 * window)} B")
    if settings.date is not None:
        _given_date_us(settings.date)
    stats = NmeaStats()
    ggas, dates = [], []
    base = 0
    carry = b""
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(settings.block_bytes)
            data = carry + chunk
            if not data:
                break
            # Cut at the last '$' near the end, so that no sentence is split between blocks.
            cut = len(data)
            if chunk:
                last = data.rfind(b"$", max(0, len(data) - window))
                cut = last if last >= 0 else cut
                if cut == 0:
                    carry = data
                    continue
            block, carry = data[:cut], data[cut:]
            fields, offset = _block_fields(np.frombuffer(block, np.uint8), stats, settings.max_sentence_bytes)
            gga, date = _parse_block(fields, offset + base, stats)
            base += cut
            ggas.append(gga)
            dates.append(date)
            if not chunk:
                break
    if stats.sentences == 0:
        raise GroundTruthError(f"{path}: no NMEA sentences found ({stats.skipped_bytes} bytes read)")
    g_off, g_tod, lat, lon, h, qual = (np.concatenate(c) for c in zip(*ggas))
    for q, c in zip(*np.unique(qual, return_counts=True)):
        stats.quality_counts[int(q)] = int(c)
    stats.qualities_kept = _qualities(settings, stats)
    keep_q = np.isin(qual, stats.qualities_kept)
    stats.other_quality = int(np.count_nonzero(~keep_q))
    g_off, g_tod, lat, lon, h, qual = (a[keep_q] for a in (g_off, g_tod, lat, lon, h, qual))
    if g_off.size == 0:
        raise GroundTruthError(f"{path}: no GGA fixes of quality {settings.qualities or 'any'} ({stats.summary()})")
    t_us = _date_fixes(g_off, g_tod, tuple(np.concatenate(c) for c in zip(*dates)), settings, stats, path)
    keep = sort_unique(t_us)
    stats.duplicates = int(t_us.size - keep.size)
    stats.kept = int(keep.size)
    return GeodeticTrack(t_us[keep] / 1e6, lat[keep], lon[keep], h[keep], qual[keep]), stats
