"""Direct chunk writes (``StoreSettings(chunk_writes='direct')``) against zarr's own array writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr

from evproc.errors import StoreIncompleteError
from evproc.events import Triggers
from evproc.store import StoreSettings, StoreWriter, open_store
from evproc.store import writer as writer_module
from tests.store.test_store import H, W, assert_events_equal, make_events

COLUMNS = ("events/t", "events/x", "events/y", "events/p", "index/ms_to_idx",
           "triggers/t", "triggers/id", "triggers/value")


def _write(path, events, triggers, cuts, **settings):
    with StoreWriter.create(path, width=W, height=H, source_name="r.raw", source_format="evt3",
                            settings=StoreSettings(**settings)) as w:
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(events)]):
            w.append(events.slice(a, b))
        w.append_triggers(triggers)


def _chunk_files(path, column):
    root = path / column
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and p.name != "zarr.json")


@pytest.mark.parametrize("n", [2, 999, 1000, 7_531])
def test_direct_store_equals_zarr_store(tmp_path, rng, n):
    events = make_events(rng, n)
    tr_t = np.sort(rng.integers(events.t[0], events.t[-1] + 1, 37))
    triggers = Triggers.from_arrays(tr_t, rng.integers(0, 4, 37), rng.integers(0, 2, 37))
    cuts = np.sort(rng.integers(0, n, 5))
    kw = dict(chunk_events=1000, ms_index_chunk=int(rng.integers(50, 500)), trigger_chunk=16)
    _write(tmp_path / "z.zarr", events, triggers, cuts, **kw)
    _write(tmp_path / "d.zarr", events, triggers, cuts, chunk_writes="direct", **kw)
    za, da = zarr.open_group(tmp_path / "z.zarr", mode="r"), zarr.open_group(tmp_path / "d.zarr", mode="r")
    for col in COLUMNS:
        # Same metadata, same chunk keys, and every chunk decodes to the same bytes (padding included).
        assert json.loads((tmp_path / "z.zarr" / col / "zarr.json").read_text()) == \
            json.loads((tmp_path / "d.zarr" / col / "zarr.json").read_text()), col
        assert _chunk_files(tmp_path / "z.zarr", col) == _chunk_files(tmp_path / "d.zarr", col), col
        np.testing.assert_array_equal(za[col][:], da[col][:], err_msg=col)
        assert za[col].dtype == da[col].dtype
    codec = writer_module._DirectChunks(zarr.open_array(tmp_path / "d.zarr" / "events" / "t", mode="r"))._codec
    for key in _chunk_files(tmp_path / "d.zarr", "events/t"):
        z_raw = codec.decode((tmp_path / "z.zarr" / "events/t" / key).read_bytes())
        d_raw = codec.decode((tmp_path / "d.zarr" / "events/t" / key).read_bytes())
        assert bytes(z_raw) == bytes(d_raw), key
    assert_events_equal(open_store(tmp_path / "d.zarr").read_range(0, n), events)


def test_direct_writes_whole_chunks_once(tmp_path, rng, monkeypatch):
    written = []
    original = writer_module._DirectChunks.write

    def spy(self, index, values):
        written.append((str(self._root.name), index, values.size))
        original(self, index, values)

    monkeypatch.setattr(writer_module._DirectChunks, "write", spy)
    events = make_events(rng, 10_500)
    _write(tmp_path / "d.zarr", events, Triggers.empty(), np.sort(rng.integers(0, 10_500, 9)),
           chunk_events=1000, chunk_writes="direct")
    for col in ("t", "x", "y", "p"):
        assert [(i, s) for name, i, s in written if name == col] == [(i, 1000) for i in range(11)]


def test_direct_interrupted_store_is_incomplete(tmp_path, rng):
    path = tmp_path / "i.zarr"
    with pytest.raises(RuntimeError):
        with StoreWriter.create(path, width=W, height=H, source_name="a", source_format="evt3",
                                settings=StoreSettings(chunk_events=100, chunk_writes="direct")) as w:
            w.append(make_events(rng, 1000))
            raise RuntimeError("interrupted")
    with pytest.raises(StoreIncompleteError):
        open_store(path)
