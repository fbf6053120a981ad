"""AEDAT4 reader (``aedat`` decoder): conformance on files written by dv_processing's writer, and
cross-checked against dv_processing's own reader."""

from __future__ import annotations

import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events

from evproc.errors import DecodeError
from evproc.events import Events
from evproc.io.aedat4 import Aedat4Reader
from evproc.io.base import ReaderSettings

dv = pytest.importorskip("dv_processing")


def write_aedat4(path, events, width, height, packet_events=4000):
    """Write with iniVation's writer, ``packet_events`` per packet (several packets per file)."""
    writer = dv.io.MonoCameraWriter(str(path), dv.io.MonoCameraWriter.EventOnlyConfig("evproc-test", (width, height)))
    for i0 in range(0, len(events), packet_events):
        store = dv.EventStore()
        part = events.slice(i0, i0 + packet_events)
        # dv_processing has no bulk constructor; one call per event is test-side only.
        for t, x, y, p in zip(part.t.tolist(), part.x.tolist(), part.y.tolist(), part.p.tolist()):
            store.push_back(t, x, y, bool(p))
        writer.writeEvents(store)
    del writer  # closing writes the file data table
    return path


class TestAedat4Conformance(ReaderConformance):
    reader_cls = Aedat4Reader

    def write_file(self, tmp_path, events, triggers, width, height):
        return write_aedat4(tmp_path / "rec.aedat4", events, width, height)


def test_matches_dv_processing_reader(tmp_path, rng):
    events = random_events(rng, 6000, 346, 260)
    path = write_aedat4(tmp_path / "x.aedat4", events, 346, 260, packet_events=1500)
    recording = dv.io.MonoCameraRecording(str(path))
    parts = []
    while (batch := recording.getNextEventBatch()) is not None:
        parts.append(batch.numpy())
    ref = np.concatenate(parts)
    ref_ev = Events.from_arrays(ref["timestamp"], ref["x"], ref["y"], ref["polarity"])
    with Aedat4Reader(path) as r:
        got = Events.concatenate([e for e, _ in r.chunks()])
        assert (r.width, r.height) == tuple(recording.getEventResolution())
    np.testing.assert_array_equal(canonical(got), canonical(ref_ev))


def test_truncated_packet_reports_offset(tmp_path, rng):
    events = random_events(rng, 12000, 640, 480)
    path = write_aedat4(tmp_path / "y.aedat4", events, 640, 480)
    data = path.read_bytes()
    cut = tmp_path / "half.aedat4"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DecodeError, match=r"half\.aedat4: packet at byte \d+ runs past"):
        Aedat4Reader(cut)
    with Aedat4Reader(cut, ReaderSettings(on_corrupt="skip")) as r:
        got = Events.concatenate([e for e, _ in r.chunks()])
        assert r.stats.skipped_words == 1
    assert 0 < len(got) < len(events)
    np.testing.assert_array_equal(canonical(got), canonical(events.slice(0, len(got))))
