"""NMEA parser against pynmea2 on generated logs (bad checksums, no-fix lines, midnight) and on real receiver logs."""

import datetime as dt
import re

import numpy as np
import pynmea2
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evproc.errors import GroundTruthError
from evproc.gt.nmea import NmeaSettings, read_nmea
from evproc.gt.nmea_scan import find_sentences
from gt_realdata import real_gt
from nmea_reference import pynmea2_sentences, reference_fixes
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
    # 800 epoch sentences, the bad-checksum GGA, the no-fix GGA, the GSV and the truncated GGA.
    assert stats.sentences == 800 + 4 and stats.checksum_errors == 2 and stats.no_fix == 1
    assert sum(stats.fates().values()) == stats.sentences and stats.other_sentences == 1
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
    with pytest.raises(GroundTruthError, match="no GGA fixes of quality"):
        read_nmea(path, NmeaSettings(qualities=(4,)))
    track, _ = read_nmea(path, NmeaSettings(qualities=(1, 2)))
    assert len(track) == 50
    best, stats = read_nmea(path)  # default: the best quality present, here GPS (1)
    assert len(best) == 50 and stats.qualities_kept == (1,)
    only_gga = tmp_path / "gga.nmea"
    only_gga.write_text("".join(l for l in open(path, newline="") if "GGA" in l))
    with pytest.raises(GroundTruthError, match="no RMC or ZDA sentence gives the date; pass the date"):
        read_nmea(only_gga, NmeaSettings(qualities=(1,)))
    day = dt.datetime.fromtimestamp(t[0], tz=dt.timezone.utc).strftime("%Y-%m-%d")
    dated, _ = read_nmea(only_gga, NmeaSettings(qualities=(1,), date=day))
    np.testing.assert_allclose(dated.t_s, np.round(t, 2), atol=1e-6)
    for bad in ("2024-02-30", "24-01-01", "yesterday"):
        with pytest.raises(GroundTruthError, match="not a calendar date YYYY-MM-DD"):
            read_nmea(only_gga, NmeaSettings(qualities=(1,), date=bad))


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


# --- real receiver logs (ntpsec/gpsd test logs, see shared/realdata/README.md) ---------------------

def _check_against_pynmea2(path, track, stats, qualities):
    ref = reference_fixes(path.read_bytes(), qualities)
    assert len(track) == len(ref) == stats.kept
    np.testing.assert_allclose(track.t_s, ref[:, 0], atol=1e-9, rtol=0)
    np.testing.assert_allclose(track.lat_deg, ref[:, 1], atol=1e-9, rtol=0)
    np.testing.assert_allclose(track.lon_deg, ref[:, 2], atol=1e-9, rtol=0)
    np.testing.assert_allclose(track.h_m, ref[:, 3], atol=1e-9, rtol=0)
    assert sum(stats.fates().values()) == stats.sentences


def test_f9p_log_with_binary_ubx_matches_pynmea2():
    path = real_gt("gpsd_ublox-zed-f9p_hpg1.11.log")
    track, stats = read_nmea(path)
    # Most GNRMC/GNGGA start mid-line right after a UBX frame; all 655 fixes (GPS, quality 1) are found.
    assert stats.kept == 655 and stats.qualities_kept == (1,)
    _check_against_pynmea2(path, track, stats, (1,))
    msgs = pynmea2_sentences(path.read_bytes())
    assert stats.sentences == len(msgs) and stats.checksum_errors == 0
    assert stats.dates == sum(m.sentence_type == "RMC" for _, m in msgs) == 655
    assert stats.skipped_bytes > 800_000  # the UBX frames and the comment header
    small, small_stats = read_nmea(path, NmeaSettings(block_bytes=1100))
    np.testing.assert_array_equal(small.t_s, track.t_s)
    assert small_stats.fates() == stats.fates() and small_stats.skipped_bytes == stats.skipped_bytes


def test_rtk_log_matches_pynmea2_for_each_quality():
    path = real_gt("gpsd_nmea-rtk.log")
    track, stats = read_nmea(path)
    # This copy holds GGA qualities 2 (104) and 4 (18) and no checksum error (pynmea2 agrees).
    assert stats.quality_counts == {2: 104, 4: 18} and stats.qualities_kept == (4,)
    assert stats.checksum_errors == 0 and stats.other_quality == 104
    _check_against_pynmea2(path, track, stats, (4,))
    both, both_stats = read_nmea(path, NmeaSettings(qualities=(2, 4)))
    _check_against_pynmea2(path, both, both_stats, (2, 4))


@pytest.mark.parametrize("nibble", [1, 2])
def test_a_wrong_checksum_nibble_drops_that_sentence_only(tmp_path, nibble):
    raw = real_gt("gpsd_ublox-zed-f9p_hpg1.11.log").read_bytes()
    k = raw.index(b"$GNGGA", len(raw) // 2)
    star = raw.index(b"*", k)
    digit = raw[star + nibble:star + nibble + 1]
    wrong = b"0" if digit != b"0" else b"1"
    path = tmp_path / "f9p.log"
    path.write_bytes(raw[:star + nibble] + wrong + raw[star + nibble + 1:])
    track, stats = read_nmea(path)
    assert stats.checksum_errors == 1 and stats.kept == 654
    _check_against_pynmea2(path, track, stats, (1,))


def test_f9p_log_without_rmc_needs_a_date_and_zda_gives_one(tmp_path):
    raw = real_gt("gpsd_ublox-zed-f9p_hpg1.11.log").read_bytes()
    full, _ = read_nmea(real_gt("gpsd_ublox-zed-f9p_hpg1.11.log"))
    # Every RMC becomes binary-looking junk of the same length: the log loses its date.
    no_rmc = re.sub(rb"\$GNRMC[^\r\n$]*", lambda m: b"\xb5" * len(m.group()), raw)
    path = tmp_path / "no_rmc.log"
    path.write_bytes(no_rmc)
    with pytest.raises(GroundTruthError, match="--date YYYY-MM-DD"):
        read_nmea(path)
    dated, stats = read_nmea(path, NmeaSettings(date="2019-04-12"))
    np.testing.assert_array_equal(dated.t_s, full.t_s)
    assert stats.date_source == "given" and stats.dates == 0 and stats.kept == 655
    # ZDA (time, day, month, year, zone) instead of RMC gives the same times.
    def zda(m):
        body = b"GNZDA," + m.group()[7:16] + b",12,04,2019,00,00"
        return b"$" + body + b"*%02X" % pynmea2.NMEASentence.checksum(body.decode())
    with_zda = re.sub(rb"\$GNRMC[^\r\n$]*", zda, raw)
    path.write_bytes(with_zda)
    z, z_stats = read_nmea(path)
    np.testing.assert_array_equal(z.t_s, full.t_s)
    assert z_stats.dates == 655 and z_stats.date_source == "rmc/zda"
    _check_against_pynmea2(path, z, z_stats, (1,))


def test_2d_fix_counts_as_no_height_not_malformed(tmp_path):
    raw = real_gt("gpsd_nmea-rtk.log").read_bytes()
    lines = raw.split(b"\r\n")
    k = next(i for i, l in enumerate(lines) if l.startswith(b"$GNGGA") and l.split(b",")[6] == b"4")
    f = lines[k][1:lines[k].index(b"*")].split(b",")
    f[9] = b""  # altitude empty: a 2D fix
    body = b",".join(f)
    lines[k] = b"$" + body + b"*%02X" % pynmea2.NMEASentence.checksum(body.decode())
    path = tmp_path / "2d.log"
    path.write_bytes(b"\r\n".join(lines))
    track, stats = read_nmea(path)
    assert stats.no_height == 1 and stats.malformed == 0 and stats.kept == 17
    _check_against_pynmea2(path, track, stats, (4,))


def test_mixed_line_ends_nul_padding_and_talkers(tmp_path, rng):
    t, lat, lon, h = _track(rng, 1.76e9, 60)
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h)
    sentences = path.read_bytes().split(b"\r\n")[:-1]
    talkers = [b"GP", b"GN", b"GA", b"GB", b"GL"]
    out = b""
    for i, s in enumerate(sentences):
        body = talkers[i % 5] + s[3:s.index(b"*")]
        sep = [b"\r\n", b"\n", b"\r", b"\x00" * 7 + b"\n", b""][i % 5]
        out += b"$" + body + b"*%02x" % pynmea2.NMEASentence.checksum(body.decode()) + sep  # lower-case hex too
    path.write_bytes(out)
    track, stats = read_nmea(path)
    assert stats.kept == 60 and stats.checksum_errors == 0 and stats.skipped_bytes == 0
    _check_against_pynmea2(path, track, stats, (4,))


# --- property: the byte-stream scanner on random binary noise ----------------------------------------

def _sentence(draw) -> bytes:
    kind = draw(st.sampled_from(["GGA", "RMC", "GSV", "VTG", "TXT"]))
    talker = draw(st.sampled_from(["GP", "GN", "GA", "GB", "GL"]))
    fields = draw(st.lists(st.text(alphabet="0123456789.-ABCNSEWM ", max_size=12), min_size=1, max_size=14))
    body = f"{talker}{kind}," + ",".join(fields)
    return b"$" + body.encode() + b"*%02X" % pynmea2.NMEASentence.checksum(body)


@st.composite
def _stream(draw):
    parts, offsets, pos = [], [], 0
    for _ in range(draw(st.integers(0, 8))):
        noise = draw(st.binary(max_size=60))
        sentence = _sentence(draw)
        sep = draw(st.sampled_from([b"", b"\r\n", b"\n", b"\r", b"\x00\x00"]))
        parts += [noise, sentence, sep]
        offsets.append(pos + len(noise))
        pos += len(noise) + len(sentence) + len(sep)
    parts.append(draw(st.binary(max_size=60)))
    return b"".join(parts), offsets, [p for p in parts[1::3]]


@settings(max_examples=300, deadline=None, database=None)
@given(_stream())
def test_scanner_finds_every_sentence_in_noise_and_invents_none(case):
    data, offsets, sentences = case
    buf = np.frombuffer(data, np.uint8)
    found = find_sentences(buf, max_sentence_bytes=256)
    starts = found.start[found.valid].tolist()
    assert starts == offsets
    assert [data[s:e] for s, e in zip(starts, found.end[found.valid].tolist())] == sentences
    # Skipped bytes are exactly those outside every candidate, less NUL and line ends (literal count).
    inside = set()
    for s, e in zip(found.start.tolist(), found.end.tolist()):
        inside.update(range(s, e))
    assert found.skipped_bytes == sum(1 for i, c in enumerate(data) if i not in inside and c not in (0, 10, 13))
