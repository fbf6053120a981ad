"""EVT 2.0: the compiled decoder against a literal word-by-word decoder written here from the spec,
the writer, expelliarmus, and bad input."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events, random_triggers
from raw_references import Corrupt, evt2_decode

from evproc.errors import DecodeError, OutputError
from evproc.events import Events, Triggers
from evproc.io.base import ReaderSettings
from evproc.io.evt2 import Evt2Reader
from evproc.io.evt2_writer import Evt2Writer
from evproc.io.raw_header import parse_header

HEADER = b"% evt 2.0\n% format EVT2;height=720;width=1280\n% end\n"


def reference_decode(payload: bytes, width: int = 1280, height: int = 720, skip: bool = False):
    """The literal decoder (tests/io/raw_references.py): (events, triggers, skipped, dropped)."""
    return evt2_decode(payload, width, height, skip)[:4]


def random_words(rng: np.random.Generator, n: int) -> np.ndarray:
    words = [int(rng.integers(0, 2)) << 28 | 5]  # one CD event before any TIME_HIGH: dropped
    high = int(rng.integers(0, 1 << 28))
    low = 0
    while len(words) < n:
        r = rng.random()
        if r < 0.1:
            step = int(rng.choice([0, 1, 3, 1 << 20, 1 << 26]))
            high = (high + step) % (1 << 28)
            words.append(0x8 << 28 | high)
            low = 0 if step else low
        elif r < 0.8:
            low = int(rng.integers(low, 64))
            x, y = int(rng.integers(0, 1280)), int(rng.integers(0, 720))
            words.append(int(rng.integers(0, 2)) << 28 | low << 22 | x << 11 | y)
        elif r < 0.9:
            low = int(rng.integers(low, 64))
            words.append(0xA << 28 | low << 22 | int(rng.integers(0, 32)) << 8 | int(rng.integers(0, 2)))
        else:
            words.append(int(rng.choice([0xE, 0xF])) << 28 | int(rng.integers(0, 1 << 28)))
    return np.array(words[:n], "<u4")


def fast(path: Path, **settings):
    with Evt2Reader(path, ReaderSettings(**settings)) as reader:
        chunks = list(reader.chunks())
    ev = Events.concatenate([c[0] for c in chunks])
    tr = Triggers.concatenate([c[1] for c in chunks])
    return (
        list(zip(ev.t.tolist(), ev.x.tolist(), ev.y.tolist(), ev.p.tolist())),
        list(zip(tr.t.tolist(), tr.id.tolist(), tr.value.tolist())),
        reader.stats,
    )


def test_random_streams_match_reference(tmp_path, rng):
    for trial in range(5):
        payload = random_words(rng, 3000).tobytes()
        path = tmp_path / f"r{trial}.raw"
        path.write_bytes(HEADER + payload)
        want_ev, want_tr, _, dropped = reference_decode(payload)
        for chunk_bytes in (1, 5, 7, 4096):
            got_ev, got_tr, stats = fast(path, chunk_bytes=chunk_bytes)
            assert got_ev == want_ev and got_tr == want_tr, f"chunk_bytes={chunk_bytes}"
            assert stats.skipped_events == dropped


def test_corrupt_streams(tmp_path, rng):
    words = random_words(rng, 3000)
    bad = rng.choice(np.arange(10, 3000), 6, replace=False)
    words[bad[:4]] = (rng.choice([2, 3, 4, 5, 6, 7, 9, 0xB, 0xC, 0xD], 4).astype(np.uint32) << 28) | 7
    words[bad[4:]] = 0x8 << 28 | 3  # TIME_HIGH near 0: a backwards step (or a bogus wrap)
    payload = words.tobytes()
    path = tmp_path / "k.raw"
    path.write_bytes(HEADER + payload)
    want_ev, want_tr, skipped, dropped = reference_decode(payload, skip=True)
    got_ev, got_tr, stats = fast(path, chunk_bytes=999, on_corrupt="skip")
    assert (got_ev, got_tr) == (want_ev, want_tr)
    assert stats.skipped_words == skipped > 0 and stats.skipped_events == dropped
    with pytest.raises(Corrupt) as want:
        reference_decode(payload)
    with pytest.raises(DecodeError, match=f"k.raw.*byte offset {len(HEADER) + want.value.byte_offset}$"):
        fast(path)


def test_writer_round_trip_through_reference(tmp_path, rng):
    events = random_events(rng, 4000, 1280, 720, t0_us=3_000_000)
    triggers = random_triggers(rng, events, 20)
    path = tmp_path / "w.raw"
    with Evt2Writer(path, width=1280, height=720) as w:
        w.write(events.slice(0, 1000), triggers)
        w.write(events.slice(1000, 4000))
    data = path.read_bytes()
    got_ev, got_tr, skipped, dropped = reference_decode(data[parse_header(data).data_offset :])
    assert skipped == dropped == 0
    assert got_ev == list(zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), events.p.tolist()))
    assert got_tr == list(zip(triggers.t.tolist(), triggers.id.tolist(), triggers.value.tolist()))


def test_writer_rejects_out_of_order(tmp_path):
    with Evt2Writer(tmp_path / "o.raw", width=64, height=64) as w:
        w.write(Events.from_arrays([10], [1], [1], [1]))
        with pytest.raises(OutputError, match="non-decreasing"):
            w.write(Events.from_arrays([9], [1], [1], [1]))


def test_expelliarmus_agrees(tmp_path, rng):
    expelliarmus = pytest.importorskip("expelliarmus")
    events = random_events(rng, 5000, 640, 480, t0_us=123, wrap_gaps=False)
    path = tmp_path / "x.raw"
    with Evt2Writer(path, width=640, height=480) as w:
        w.write(events)
    arr = expelliarmus.Wizard(encoding="evt2").read(path)
    theirs = Events.from_arrays(arr["t"], arr["x"], arr["y"], arr["p"])
    np.testing.assert_array_equal(canonical(theirs), canonical(events))


def test_header_geometry_lie_and_truncation(tmp_path):
    words = np.array([0x8 << 28 | 1, 1 << 28 | 3 << 22 | 700 << 11 | 5], "<u4").tobytes()
    path = tmp_path / "g.raw"
    path.write_bytes(b"% evt 2.0\n% geometry 640x480\n" + words)
    with pytest.raises(DecodeError, match="x=700.*640x480"):
        fast(path)
    cut = tmp_path / "cut.raw"
    cut.write_bytes(HEADER + words[:6])
    with pytest.raises(DecodeError, match=f"truncated.*2 trailing byte.*offset {len(HEADER) + 4}"):
        fast(cut)


@pytest.mark.parametrize("bad", [0x3 << 28 | 7, 0xC << 28 | 0x123, 0x8 << 28 | (40_000 - 20_000)])
def test_errors_name_the_cause_the_literal_decoder_finds(tmp_path, bad):
    # An undefined word type, or a TIME_HIGH stepping 20 000 x 64 us = 1.28 s back (past the 1 s a
    # clock may step back): the message names the type (bits 31..28) or the step in us.
    words = np.array([0x8 << 28 | 40_000, 1 << 28 | 5 << 22 | 10 << 11 | 20, bad], "<u4")
    path = tmp_path / "e.raw"
    path.write_bytes(HEADER + words.tobytes())
    with pytest.raises(Corrupt) as want:
        reference_decode(words.tobytes())
    assert want.value.byte_offset == 8
    cause = (f"undefined EVT 2.0 word type 0x{bad >> 28:X} \\(word 0x{bad:08X}\\)" if bad >> 28 != 8 else
             f"time jumps {(40_000 - (bad & 0xFFFFFFF)) * 64} us back")
    with pytest.raises(DecodeError, match=f"{cause}.*byte offset {len(HEADER) + 8}$"):
        fast(path)


class TestEvt2Conformance(ReaderConformance):
    reader_cls = Evt2Reader
    max_events_per_byte = 1

    def write_file(self, tmp_path, events, triggers, width, height):
        path = tmp_path / "rec.raw"
        with Evt2Writer(path, width=width, height=height) as w:
            w.write(events, triggers)
        return path
