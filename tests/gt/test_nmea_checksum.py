"""NMEA checksums: every wrong hex digit in either nibble, both nibbles, swapped nibbles and a
corrupted body are each rejected; only the public reader (read_nmea on a file) is used.

The checksum is the XOR of the bytes strictly between '$' and '*', written as two hex digits
(NMEA 0183, section 5.2.1); the reference here is pynmea2's, through tests/gt/nmea_synth.py.
"""

from __future__ import annotations

import numpy as np
import pynmea2

from evproc.gt.nmea import read_nmea
from nmea_synth import write_log

HEX = "0123456789ABCDEF"


def _corrupt(good: str, kind: int) -> str:
    """Wrong checksum number ``kind`` (0 <= kind < N_KINDS) for the right one ``good`` ('HL')."""
    hi, lo = HEX.index(good[0]), HEX.index(good[1])
    if kind < 15:  # every wrong high nibble, the low one right
        return HEX[(hi + 1 + kind) % 16] + good[1]
    if kind < 30:  # every wrong low nibble, the high one right
        return good[0] + HEX[(lo + kind - 14) % 16]
    if kind < 34:  # both nibbles wrong
        d = (1, 5, 8, 15)[kind - 30]
        return HEX[(hi + d) % 16] + HEX[(lo + d) % 16]
    if kind == 34:  # nibbles swapped (or both changed where they are equal)
        return good[::-1] if hi != lo else HEX[(hi + 3) % 16] * 2
    return (good[0] + "G", "G" + good[1], good[0] + ":", "/" + good[1], good[0] + " ")[kind - 35]


N_KINDS = 40


def _log(tmp_path, rng, n):
    t = 1.76e9 + np.arange(n) * 0.1
    lat = 59.3 + np.cumsum(rng.normal(0, 1e-6, n))
    lon = 18.1 + np.cumsum(rng.normal(0, 1e-6, n))
    h = 30.0 + rng.normal(0, 0.05, n)
    path = tmp_path / "log.nmea"
    write_log(path, t, lat, lon, h)
    return path, path.read_bytes().decode("ascii").split("\r\n")[:-1]


def _corrupt_gga(lines: list[str], rng) -> tuple[list[str], np.ndarray]:
    """N_KINDS GGA sentences (odd lines) picked at random each get one kind of wrong checksum;
    returns the new lines and the epochs whose fix must be dropped (sorted)."""
    picks = rng.choice(len(lines) // 2, size=N_KINDS, replace=False)
    for kind, k in enumerate(picks):
        line = lines[2 * k + 1]
        good = line[-2:]
        assert good == f"{pynmea2.NMEASentence.checksum(line[1:-3]):02X}"
        wrong = _corrupt(good, kind)
        assert wrong != good and len(wrong) == 2
        lines[2 * k + 1] = line[:-2] + wrong
    return lines, np.sort(picks)


def test_every_wrong_nibble_is_rejected(tmp_path, rng):
    n = 120
    path, lines = _log(tmp_path, rng, n)
    expect_t = np.array(sorted(read_nmea(path)[0].t_s))
    lines, bad = _corrupt_gga(lines, rng)
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))
    track, stats = read_nmea(path)
    assert stats.checksum_errors == bad.size
    assert stats.kept == len(track) == n - bad.size
    np.testing.assert_array_equal(track.t_s, np.delete(expect_t, bad))


def test_corrupted_body_with_the_old_checksum_is_rejected(tmp_path, rng):
    # One changed character anywhere between '$' and '*' (first, middle, last) breaks the XOR.
    n = 30
    path, lines = _log(tmp_path, rng, n)
    expect_t = np.array(sorted(read_nmea(path)[0].t_s))
    bad = []
    for k, pos in ((3, 1), (10, None), (17, -4)):
        line = lines[2 * k + 1]
        star = line.index("*")
        i = star // 2 if pos is None else pos % len(line)
        assert 0 < i < star
        swapped = "X" if line[i] != "X" else "Y"
        lines[2 * k + 1] = line[:i] + swapped + line[i + 1:]
        bad.append(k)
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))
    track, stats = read_nmea(path)
    assert stats.checksum_errors == len(bad) and stats.kept == n - len(bad)
    np.testing.assert_array_equal(track.t_s, np.delete(expect_t, bad))


def test_lower_and_upper_case_agree_with_pynmea2(tmp_path, rng):
    # A right checksum is kept whichever case its hex digits are in (pynmea2 accepts both).
    n = 20
    path, lines = _log(tmp_path, rng, n)
    for k in range(0, n, 2):
        line = lines[2 * k + 1]
        lines[2 * k + 1] = line[:-2] + line[-2:].lower()
        pynmea2.parse(lines[2 * k + 1], check=True)
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))
    track, stats = read_nmea(path)
    assert stats.checksum_errors == 0 and stats.kept == len(track) == n


def _with_checksum_nibble(line: str, low: int) -> tuple[str, int]:
    """``line`` with its HDOP field changed so that its true checksum's low nibble is ``low`` and its
    high nibble is at least 1; returns the sentence without '*hh' and the checksum."""
    fields = line[1:line.index("*")].split(",")
    for hdop in range(100, 1000):
        fields[8] = f"{hdop / 100:.2f}"
        body = ",".join(fields)
        cs = pynmea2.NMEASentence.checksum(body)
        if cs % 16 == low and cs >= 16:
            return "$" + body, cs
    raise AssertionError("no HDOP gives that checksum")


def test_non_hex_digits_next_to_the_hex_ranges_are_rejected(tmp_path, rng):
    # Characters just outside 0-9 / A-F / a-f, placed where they would give the right value if a
    # range bound were off by one ('G' read as 16, ':' as 10, '@' and '`' as 9): never accepted.
    n = 24
    path, lines = _log(tmp_path, rng, n)
    expect_t = np.array(sorted(read_nmea(path)[0].t_s))
    cases = [(0, lambda cs: f"{cs // 16 - 1:X}G"), (0, lambda cs: f"{cs // 16 - 1:X}g"),
             (10, lambda cs: f"{cs // 16:X}:"), (9, lambda cs: f"{cs // 16:X}@"), (9, lambda cs: f"{cs // 16:X}`")]
    bad = []
    for j, (low, text) in enumerate(cases):
        k = 3 * j + 1
        body, cs = _with_checksum_nibble(lines[2 * k + 1], low)
        lines[2 * k + 1] = f"{body}*{text(cs)}"
        bad.append(k)
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("ascii"))
    track, stats = read_nmea(path)
    assert stats.checksum_errors == len(bad) and stats.kept == n - len(bad)
    np.testing.assert_array_equal(track.t_s, np.delete(expect_t, bad))
