"""NMEA parser against pynmea2 on generated logs with bad checksums, no-fix lines and midnight."""

import datetime as dt

import numpy as np
import pynmea2
import pytest

from evproc.errors import GroundTruthError
from evproc.gt.nmea import NmeaSettings, read_nmea
from nmea_synth import write_log


def _reference(path, qualities=(4,)):
    """Literal reference: pynmea2 per line, date from the nearest RMC, midnight handled by datetimes."""
    rows, dates = [], []
    for k, line in enumerate(open(path, encoding="ascii", errors="replace")):
        try:
            msg = pynmea2.parse(line.strip(), check=True)
        except (pynmea2.ParseError, pynmea2.ChecksumError, ValueError, AttributeError):
            continue
        if msg.sentence_type == "RMC" and msg.datestamp:
            dates.append((k, msg.datestamp, msg.timestamp))
        elif msg.sentence_type == "GGA" and msg.gps_qual and msg.lat and int(msg.gps_qual) in qualities:
            rows.append((k, msg))
    out = []
    for k, msg in rows:
        k_r, date, tod = min(dates, key=lambda d: abs(d[0] - k))
        t = dt.datetime.combine(date, msg.timestamp).replace(tzinfo=dt.timezone.utc)
        t_r = dt.datetime.combine(date, tod).replace(tzinfo=dt.timezone.utc)
        if (t - t_r).total_seconds() < -43200:
            t += dt.timedelta(days=1)
        elif (t - t_r).total_seconds() > 43200:
            t -= dt.timedelta(days=1)
        out.append((t.timestamp(), msg.latitude, msg.longitude, float(msg.altitude) + float(msg.geo_sep)))
    return np.array(sorted(out))


def _track(rng, t0, n):
    t = t0 + np.arange(n) * 0.1
    lat = 59.3 + np.cumsum(rng.normal(0, 1e-6, n)) * (1 if rng.random() < 0.5 else -1)
    lon = -(18.1 + np.cumsum(rng.normal(0, 1e-6, n))) * (1 if rng.random() < 0.5 else -1)
    h = 30.0 + rng.normal(0, 0.05, n)
    return t, lat, lon, h


def test_matches_pynmea2_with_bad_lines_and_midnight(tmp_path, rng):
    # Starts 20 s before midnight UTC, so the date changes mid-log.
    t0 = dt.datetime(2025, 12, 31, 23, 59, 40, tzinfo=dt.timezone.utc).timestamp()
    t, lat, lon, h = _track(rng, t0, 400)
    quality = np.where(rng.random(400) < 0.1, 5, 4)
    extra = {
        5: "$GNGGA,235940.50,5918.0000000,N,01806.0000000,E,4,14,0.7,10.0,M,47.3,M,,*00",  # bad checksum
        9: "$GNGGA,235940.90,,,,,0,00,99.9,,M,,M,,*7C",  # no fix (checksum fixed below)
        12: "garbage line without dollar",
        15: "$GNGSV,3,1,12,01,40,083,46*4A",
        20: "$GNGGA,235942.00,5918.00",  # truncated, no checksum
    }
    for k in (9, 15):
        body = extra[k][1:extra[k].index("*")]
        extra[k] = f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h, quality=quality, extra=extra)
    track, stats = read_nmea(path)
    ref = _reference(path)
    assert len(track) == len(ref) == int((quality == 4).sum())
    np.testing.assert_allclose(track.t_s, ref[:, 0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(track.lat_deg, ref[:, 1], atol=1e-10, rtol=0)
    np.testing.assert_allclose(track.lon_deg, ref[:, 2], atol=1e-10, rtol=0)
    np.testing.assert_allclose(track.h_m, ref[:, 3], atol=1e-9, rtol=0)
    np.testing.assert_allclose(track.h_m, h[quality == 4], atol=1e-4)
    assert np.all(np.diff(track.t_s) > 0) and track.t_s[-1] > t0 + 20
    assert stats.lines == 800 + 4 and stats.checksum_errors == 2 and stats.no_fix == 1
    assert stats.other_quality == int((quality == 5).sum())
    assert stats.quality_counts[4] == len(track)


def test_small_blocks_give_the_same_result(tmp_path, rng):
    t, lat, lon, h = _track(rng, 1.76e9, 300)
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h)
    a, sa = read_nmea(path)
    b, sb = read_nmea(path, NmeaSettings(block_bytes=1500))
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.lat_deg, b.lat_deg)
    assert sa.kept == sb.kept == 300 and sb.checksum_errors == 0


def test_quality_selection_and_missing_date(tmp_path, rng):
    t, lat, lon, h = _track(rng, 1.76e9, 50)
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h, quality=np.full(50, 1))
    with pytest.raises(GroundTruthError, match="no fixes of quality"):
        read_nmea(path)
    track, _ = read_nmea(path, NmeaSettings(qualities=(1, 2)))
    assert len(track) == 50
    only_gga = tmp_path / "gga.nmea"
    only_gga.write_text("".join(l for l in open(path, newline="") if "GGA" in l))
    with pytest.raises(GroundTruthError, match="no RMC"):
        read_nmea(only_gga, NmeaSettings(qualities=(1,)))
    day = dt.datetime.fromtimestamp(t[0], tz=dt.timezone.utc).strftime("%Y-%m-%d")
    dated, _ = read_nmea(only_gga, NmeaSettings(qualities=(1,), date=day))
    np.testing.assert_allclose(dated.t_s, np.round(t, 2), atol=1e-6)


def test_not_nmea_is_an_error(tmp_path):
    path = tmp_path / "x.nmea"
    path.write_text("hello\nworld\n")
    with pytest.raises(GroundTruthError, match="no NMEA"):
        read_nmea(path)


def test_high_bytes_in_a_valid_sentence_do_not_break_parsing(tmp_path, rng):
    t, lat, lon, h = _track(rng, 1.76e9, 20)
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h)
    raw = path.read_bytes()
    # A binary blob between sentences and a high byte inside one sentence's station-id field.
    raw = raw.replace(b"\r\n", b"\r\n\xff\xfe\x00garbage\r\n", 1)
    lines = raw.split(b"\r\n")
    k = next(i for i, l in enumerate(lines) if b"GGA" in l)
    body = lines[k][1:lines[k].index(b"*")] + b"\xe9"
    cs = 0
    for c in body:
        cs ^= c
    lines[k] = b"$" + body + b"*%02X" % cs
    path.write_bytes(b"\r\n".join(lines))
    track, stats = read_nmea(path)
    assert len(track) == 20 and stats.checksum_errors == 0
