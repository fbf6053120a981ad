"""NumPy structured .npy reader: conformance plus dtype variants checked against the written arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events

from evproc.errors import DecodeError
from evproc.io.npy import NpyReader

DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")])


def save(path: Path, events, dtype=DTYPE) -> Path:
    rec = np.empty(len(events), dtype)
    for name in ("t", "x", "y", "p"):
        rec[name] = getattr(events, name)
    np.save(path, rec)
    return path


class TestNpyConformance(ReaderConformance):
    reader_cls = NpyReader

    def write_file(self, tmp_path, events, triggers, width, height):
        return save(tmp_path / "rec.npy", events)


def read(path, **kw):
    from evproc.io.base import ReaderSettings
    from evproc.events import Events

    with NpyReader(path, ReaderSettings(**kw)) as r:
        return Events.concatenate([e for e, _ in r.chunks()])


def test_float_seconds_and_signed_polarity(tmp_path, rng):
    events = random_events(rng, 3000, 1280, 720, t0_us=5_000_000)
    dtype = np.dtype([("p", "i2"), ("x", "<i4"), ("y", "<i4"), ("t", "<f8"), ("extra", "f4")])
    rec = np.zeros(len(events), dtype)
    rec["t"] = events.t * 1e-6
    rec["x"], rec["y"] = events.x, events.y
    rec["p"] = np.where(events.p == 1, 1, -1)
    np.save(tmp_path / "f.npy", rec)
    np.testing.assert_array_equal(canonical(read(tmp_path / "f.npy")), canonical(events))


def test_missing_field_and_bad_order(tmp_path, rng):
    np.save(tmp_path / "m.npy", np.zeros(4, [("t", "i8"), ("x", "u2"), ("y", "u2")]))
    with pytest.raises(DecodeError, match="lacks the fields"):
        NpyReader(tmp_path / "m.npy")
    events = random_events(rng, 100, 64, 64)
    rec = np.zeros(100, DTYPE)
    rec["t"] = events.t[::-1]
    np.save(tmp_path / "b.npy", rec)
    first_bad = int(np.flatnonzero(np.diff(rec["t"]) < 0)[0]) + 1
    with pytest.raises(DecodeError, match=rf"b\.npy: t decreases at event {first_bad} \(byte \d+\)"):
        read(tmp_path / "b.npy")
    np.save(tmp_path / "plain.npy", np.arange(10))
    assert not NpyReader.sniff(tmp_path / "plain.npy", (tmp_path / "plain.npy").read_bytes())
