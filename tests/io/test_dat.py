"""DAT (Event2d): the compiled decoder against a literal record-by-record decoder, the writer,
expelliarmus, and bad input."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events
from raw_references import dat_decode

from evproc.errors import DecodeError, OutputError
from evproc.events import Events
from evproc.io.base import ReaderSettings
from evproc.io.dat import DatReader
from evproc.io.dat_writer import DatWriter

HEADER = b"% Data file containing Event2D events.\n% Version 2\n% Date 2019-04-01 10:00:00\n% Height 480\n% Width 640\n"


def reference_decode(payload: bytes, width: int = 640, height: int = 480):
    """The literal decoder's events (tests/io/raw_references.py)."""
    return dat_decode(payload, width, height)[0]


def records(t32, x, y, p) -> bytes:
    data = np.asarray(x, np.uint32) | np.asarray(y, np.uint32) << 14 | np.asarray(p, np.uint32) << 28
    rec = np.empty(len(data), [("t", "<u4"), ("d", "<u4")])
    rec["t"], rec["d"] = t32, data
    return rec.tobytes()


def fast(path: Path, **settings):
    with DatReader(path, ReaderSettings(**settings)) as reader:
        ev = Events.concatenate([c[0] for c in reader.chunks()])
    return list(zip(ev.t.tolist(), ev.x.tolist(), ev.y.tolist(), ev.p.tolist())), reader.stats


def test_random_records_match_reference_with_wrap(tmp_path, rng):
    n = 3000
    t = np.sort(rng.integers(0, 3 * 2**31, n)) % 2**32  # crosses the 32-bit wrap
    payload = records(t, rng.integers(0, 640, n), rng.integers(0, 480, n), rng.integers(0, 2, n))
    path = tmp_path / "r.dat"
    path.write_bytes(HEADER + b"\x0c\x08" + payload)
    want = reference_decode(payload)
    assert want[-1][0] >= 2**32
    for chunk_bytes in (1, 3, 8, 13, 4096):
        got, stats = fast(path, chunk_bytes=chunk_bytes)
        assert got == want, f"chunk_bytes={chunk_bytes}"


def test_writer_output_decodes_with_reference(tmp_path, rng):
    events = random_events(rng, 3000, 640, 480, t0_us=5, wrap_gaps=False)
    path = tmp_path / "w.dat"
    with DatWriter(path, width=640, height=480, header={"Date": "2024-01-01 00:00:00"}) as w:
        w.write(events.slice(0, 1000))
        w.write(events.slice(1000, 3000))
    data = path.read_bytes()
    assert data.startswith(b"% Data file containing Event2D events.\n% Date 2024-01-01 00:00:00\n% Version 2\n")
    payload = data[data.index(b"% Height 480\n") + len(b"% Height 480\n") + 2 :]
    want = list(zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), events.p.tolist()))
    assert reference_decode(payload) == want


def test_writer_refuses_long_gap_and_triggers(tmp_path):
    from evproc.events import Triggers

    with DatWriter(tmp_path / "g.dat", width=64, height=64) as w:
        with pytest.raises(OutputError, match="gap"):
            w.write(Events.from_arrays([0, 2**31], [1, 2], [1, 2], [0, 1]))
        with pytest.raises(OutputError, match="triggers"):
            w.write(Events.from_arrays([5], [1], [1], [0]), Triggers.from_arrays([5], [0], [1]))


def test_expelliarmus_agrees(tmp_path, rng):
    expelliarmus = pytest.importorskip("expelliarmus")
    events = random_events(rng, 4000, 640, 480, t0_us=77, wrap_gaps=False)
    path = tmp_path / "x.dat"
    with DatWriter(path, width=640, height=480) as w:
        w.write(events)
    arr = expelliarmus.Wizard(encoding="dat").read(path)
    theirs = Events.from_arrays(arr["t"], arr["x"], arr["y"], arr["p"])
    np.testing.assert_array_equal(canonical(theirs), canonical(events))


def test_bad_records(tmp_path):
    base = HEADER + b"\x0c\x08"
    cases = {
        "backwards": (records([2_000_010, 5], [1, 1], [1, 1], [0, 0]), "time jumps back"),
        "behind": (records([5000, 10], [1, 1], [1, 1], [0, 0]), "time goes 4990 us back"),
        "polarity": (records([10, 11], [1, 1], [1, 1], [0, 3]), "record polarity 3"),
        "outside": (records([10, 11], [1, 700], [1, 1], [0, 1]), "event x=700, y=1 outside the 640x480"),
    }
    for name, (payload, message) in cases.items():
        path = tmp_path / f"{name}.dat"
        path.write_bytes(base + payload)
        with pytest.raises(DecodeError, match=f"{name}.dat: {message}.*byte offset {len(base) + 8}"):
            fast(path)
        got, stats = fast(path, on_corrupt="skip")
        assert got == [(struct.unpack_from("<I", payload)[0], 1, 1, 0)]
        assert stats.skipped_words + stats.skipped_events == 1


def test_records_a_few_us_back_are_sorted_into_place(tmp_path, rng):
    """ATIS-era files step back by a few us; every record is kept, stably sorted, and counted."""
    n = 4000
    t = np.cumsum(rng.integers(0, 30, n)) + 100
    back = rng.random(n) < 0.1
    t = np.where(back, np.maximum(t - rng.integers(1, 900, n), 0), t)  # within the 1000 us look-back
    x, y, p = rng.integers(0, 640, n), rng.integers(0, 480, n), rng.integers(0, 2, n)
    payload = records(t, x, y, p)
    path = tmp_path / "b.dat"
    path.write_bytes(HEADER + b"\x0c\x08" + payload)
    want, _, _, reordered, max_back = dat_decode(payload, 640, 480)
    assert reordered > 100 and want == sorted(zip(t.tolist(), x.tolist(), y.tolist(), p.tolist()), key=lambda e: e[0])
    for chunk_bytes in (8, 1000, 1 << 20):
        got, stats = fast(path, chunk_bytes=chunk_bytes)
        assert got == want, f"chunk_bytes={chunk_bytes}"
        assert (stats.reordered_events, stats.max_back_step_us) == (reordered, max_back)


def test_header_without_type_size_bytes(tmp_path):
    path = tmp_path / "h.dat"
    path.write_bytes(HEADER)
    with pytest.raises(DecodeError, match="event type/size"):
        DatReader(path)
    wrong = tmp_path / "s.dat"
    wrong.write_bytes(HEADER + b"\x0c\x10" + b"\x00" * 32)
    with pytest.raises(DecodeError, match="event size 16"):
        DatReader(wrong)


class TestDatConformance(ReaderConformance):
    reader_cls = DatReader
    max_events_per_byte = 1

    def write_file(self, tmp_path, events, triggers, width, height):
        path = tmp_path / "rec.dat"
        with DatWriter(path, width=width, height=height) as w:
            w.write(events)
        return path
