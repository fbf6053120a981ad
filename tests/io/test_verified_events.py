"""The ``verifies_events`` contract: a reader that claims it must never hand out an event whose t is
below the previous one, whose x/y lie outside the geometry, or whose p is not 0/1, even on
corrupt input decoded with ``on_corrupt='skip'``; ingest then commits its in-place output
without a second scan (``StoreWriter.commit(verified=True)``)."""

from __future__ import annotations

import numpy as np
import pytest
from conformance import random_events

from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE
from evproc.io.base import ReaderSettings
from evproc.io.dat import DatReader
from evproc.io.dat_writer import DatWriter
from evproc.io.evt2 import Evt2Reader
from evproc.io.evt2_writer import Evt2Writer
from evproc.io.evt3 import Evt3Reader
from evproc.io.evt3_writer import Evt3Writer

W, H = 640, 480
FORMATS = [(Evt3Writer, Evt3Reader), (Evt2Writer, Evt2Reader), (DatWriter, DatReader)]


class CheckingSink:
    """An in-place sink (``reserve`` / ``commit``) that checks every committed event."""

    def __init__(self, capacity: int) -> None:
        self.bufs = (np.empty(capacity, T_DTYPE), np.empty(capacity, XY_DTYPE), np.empty(capacity, XY_DTYPE),
                     np.empty(capacity, P_DTYPE))
        self.t_last = None
        self.n = 0

    def reserve(self):
        return self.bufs

    def commit(self, n: int, keep: int = 0) -> None:
        self.check(*(b[:n] for b in self.bufs))
        for b in self.bufs:  # the events kept uncommitted start the next reserve(), as in StoreWriter
            b[:keep] = b[n : n + keep].copy()

    def check(self, t, x, y, p) -> None:
        if not t.size:
            return
        assert np.all(t[1:] >= t[:-1]), "t decreases inside a batch"
        assert self.t_last is None or t[0] >= self.t_last, "t decreases between batches"
        assert int(x.max()) < W and int(y.max()) < H, "event outside the geometry"
        assert int(p.max()) <= 1, "polarity > 1"
        self.t_last = int(t[-1])
        self.n += t.size


def _corrupt_file(tmp_path, rng, writer_cls, reader_cls):
    """A valid recording, then random words written over ~5 % of its payload."""
    path = tmp_path / "rec.raw"
    with writer_cls(path, width=W, height=H) as w:
        w.write(random_events(rng, 20_000, W, H))
    with reader_cls(path) as reader:
        start, wb = reader.data_offset, reader.word_bytes
    raw = bytearray(path.read_bytes())
    n_words = (len(raw) - start) // wb
    for k in rng.choice(n_words, n_words // 20, replace=False):
        pos = start + int(k) * wb
        raw[pos : pos + wb] = rng.bytes(wb)
    path.write_bytes(bytes(raw))
    return path


@pytest.mark.parametrize("writer_cls,reader_cls", FORMATS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("chunk_bytes", [1 << 10, 1 << 16])
def test_verifying_readers_never_hand_out_an_invalid_event(tmp_path, rng, writer_cls, reader_cls, chunk_bytes):
    assert reader_cls.verifies_events
    path = _corrupt_file(tmp_path, rng, writer_cls, reader_cls)
    settings = ReaderSettings(chunk_bytes=chunk_bytes, on_corrupt="skip")
    with reader_cls(path, settings) as reader:
        assert (reader.width, reader.height) == (W, H)
        sink = CheckingSink(4096)
        for events, _ in reader.decode_into(sink):  # what was not written in place comes out here
            sink.check(events.t, events.x, events.y, events.p)
        skipped = reader.stats.skipped
    assert sink.n > 1_000 and skipped > 0  # the corruption was met and decoding went on
