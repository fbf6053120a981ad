"""Independent NMEA reference: pynmea2 on every '$' of a byte stream (NMEAStreamReader splits lines the same way).

pynmea2 itself only parses a sentence at the start of a string, so the stream is split at line
ends as ``pynmea2.NMEAStreamReader`` does, and each line again at every ``$`` (a u-blox port puts
a sentence right after binary bytes). Dates come from the RMC/ZDA nearest in byte order, midnight
by datetime arithmetic.
"""

from __future__ import annotations

import datetime as dt
import re

import numpy as np
import pynmea2


def pynmea2_sentences(data: bytes) -> list[tuple[int, object]]:
    """(byte offset, parsed message) of every sentence pynmea2 accepts with its checksum checked."""
    out, pos = [], 0
    for line in data.split(b"\n"):
        for m in re.finditer(rb"\$[^$]*", line):
            text = m.group().rstrip(b"\r\x00").decode("latin-1")
            try:
                out.append((pos + m.start(), pynmea2.parse(text, check=True)))
            except (pynmea2.ParseError, pynmea2.ChecksumError, ValueError, AttributeError, TypeError):
                pass
        pos += len(line) + 1
    return out


def reference_fixes(data: bytes, qualities: tuple[int, ...]) -> np.ndarray:
    """Rows (t_s, lat, lon, h) of the GGA fixes of ``qualities``, time-sorted, first of repeated times kept."""
    msgs = pynmea2_sentences(data)
    dates = [(k, m.datestamp, m.timestamp) for k, m in msgs if m.sentence_type == "RMC" and m.datestamp]
    dates += [(k, dt.date(int(m.year), int(m.month), int(m.day)), m.timestamp)
              for k, m in msgs if m.sentence_type == "ZDA" and m.year]
    rows = []
    for k, m in msgs:
        if m.sentence_type != "GGA" or not m.gps_qual or not m.lat or m.altitude is None:
            continue
        if int(m.gps_qual) not in qualities:
            continue
        _, date, tod = min(dates, key=lambda d: abs(d[0] - k))
        t = dt.datetime.combine(date, m.timestamp).replace(tzinfo=dt.timezone.utc)
        t_d = dt.datetime.combine(date, tod).replace(tzinfo=dt.timezone.utc)
        if (t - t_d).total_seconds() < -43200:
            t += dt.timedelta(days=1)
        elif (t - t_d).total_seconds() > 43200:
            t -= dt.timedelta(days=1)
        rows.append((t.timestamp(), m.latitude, m.longitude, float(m.altitude) + float(m.geo_sep or 0.0)))
    rows.sort(key=lambda r: r[0])
    unique = [r for i, r in enumerate(rows) if i == 0 or r[0] != rows[i - 1][0]]
    return np.array(unique).reshape(-1, 4)
