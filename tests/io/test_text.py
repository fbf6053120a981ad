"""Text ``t x y p`` reader: conformance, seconds vs microseconds, bad lines by number."""

from __future__ import annotations

import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events

from evproc.errors import DecodeError
from evproc.events import Events
from evproc.io.base import ReaderSettings
from evproc.io.text import TextReader


def write_text(path, events, *, seconds: bool, geometry=None):
    with path.open("w") as fh:
        if geometry:
            fh.write(f"{geometry[0]} {geometry[1]}\n")
        for t, x, y, p in zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), events.p.tolist()):
            ts = f"{t // 1_000_000}.{t % 1_000_000:06d}000" if seconds else str(t)
            fh.write(f"{ts} {x} {y} {p}\n")
    return path


def read(path, **kw) -> tuple[Events, TextReader]:
    with TextReader(path, ReaderSettings(**kw)) as r:
        return Events.concatenate([e for e, _ in r.chunks()]), r


class TestTextSecondsConformance(ReaderConformance):
    reader_cls = TextReader
    truncate_bytes = 3  # "p\n" and the space before it: the last line keeps 3 fields

    def write_file(self, tmp_path, events, triggers, width, height):
        return write_text(tmp_path / "events.txt", events, seconds=True, geometry=(width, height))


class TestTextMicrosecondsConformance(TestTextSecondsConformance):
    def write_file(self, tmp_path, events, triggers, width, height):
        return write_text(tmp_path / "events_us.txt", events, seconds=False, geometry=(width, height))


def test_no_geometry_line_and_blank_lines(tmp_path, rng):
    events = random_events(rng, 500, 240, 180, t0_us=123)
    path = write_text(tmp_path / "a.txt", events, seconds=True)
    path.write_text(path.read_text().replace("\n", "\n\n", 7))
    got, reader = read(path, chunk_bytes=97)
    assert reader.width is None
    np.testing.assert_array_equal(canonical(got), canonical(events))


def test_bad_line_reported_and_skipped(tmp_path, rng):
    events = random_events(rng, 200, 240, 180)
    path = write_text(tmp_path / "b.txt", events, seconds=False, geometry=(240, 180))
    lines = path.read_text().splitlines(keepends=True)
    lines[50] = "1 2 3\n"
    lines[120] = "12 oops 3 1\n"
    path.write_text("".join(lines))
    byte = sum(len(ln) for ln in lines[:50])
    with pytest.raises(DecodeError, match=rf"b\.txt: line 51 \(byte {byte}\): expected 4 fields"):
        read(path)
    got, reader = read(path, on_corrupt="skip", chunk_bytes=1000)
    assert reader.stats.skipped_words == 2
    keep = np.setdiff1d(np.arange(200), [49, 119])
    np.testing.assert_array_equal(canonical(got), canonical(events.take(keep)))


def test_not_text_is_not_sniffed(tmp_path):
    assert not TextReader.sniff(tmp_path, b"% evt 3.0\n% format EVT3\n")
    assert not TextReader.sniff(tmp_path, b"\x93NUMPY\x01\x00")
    assert TextReader.sniff(tmp_path, b"640 480\n0.000001 1 2 0\n0.5 3 4 1\n")
    assert TextReader.sniff(tmp_path, b"17 1 2 0\n")
