"""In-place writes (``StoreWriter.reserve`` / ``commit``, used by RAW decoders) against ``append``.

A store filled through reserved views, in random commit sizes that often run past a chunk into
the buffer's slack, must hold the same values, chunk files and index as one filled by appends."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import zarr

from evproc.errors import StoreError
from evproc.store import StoreSettings, StoreWriter, open_store
from evproc.store.writer import RESERVE_SLACK
from tests.store.test_direct_chunks import COLUMNS, _chunk_files
from tests.store.test_store import H, W, assert_events_equal, make_events


def _create(path, **settings):
    return StoreWriter.create(path, width=W, height=H, source_name="r.raw", source_format="evt3",
                              settings=StoreSettings(**settings))


def _fill_in_place(writer, events, rng):
    """Write ``events`` as a decoder does: into the reserved views, committing random counts
    (and sometimes a plain append in between)."""
    i = 0
    while i < len(events):
        if rng.random() < 0.2:
            k = int(rng.integers(1, 50))
            writer.append(events.slice(i, min(i + k, len(events))))
            i = min(i + k, len(events))
            continue
        t, x, y, p = writer.reserve()
        assert t.size == x.size == y.size == p.size > RESERVE_SLACK
        k = min(int(rng.integers(0, t.size + 1)), len(events) - i)
        t[:k], x[:k], y[:k], p[:k] = events.t[i : i + k], events.x[i : i + k], events.y[i : i + k], events.p[i : i + k]
        t[k:] = -1  # garbage past the commit must never reach the store
        writer.commit(k)
        i += k


@pytest.mark.parametrize("chunk_writes", ["direct", "zarr"])
@pytest.mark.parametrize("chunk_events", [37, 1000])
def test_in_place_store_equals_appended_store(tmp_path, rng, chunk_writes, chunk_events):
    events = make_events(rng, 3_003)
    kw = dict(chunk_events=chunk_events, chunk_writes=chunk_writes, ms_index_chunk=64)
    with _create(tmp_path / "a.zarr", **kw) as w:
        w.append(events)
    with _create(tmp_path / "r.zarr", **kw) as w:
        _fill_in_place(w, events, rng)
    za, zr = zarr.open_group(tmp_path / "a.zarr", mode="r"), zarr.open_group(tmp_path / "r.zarr", mode="r")
    for col in COLUMNS:
        np.testing.assert_array_equal(za[col][:], zr[col][:], err_msg=col)
        assert _chunk_files(tmp_path / "a.zarr", col) == _chunk_files(tmp_path / "r.zarr", col), col
    for col in ("events/t", "events/x"):
        for key in _chunk_files(tmp_path / "a.zarr", col):  # same codec, same bytes: same files
            assert (tmp_path / "a.zarr" / col / key).read_bytes() == (tmp_path / "r.zarr" / col / key).read_bytes()
    store = open_store(tmp_path / "r.zarr")
    assert_events_equal(store.read_range(0, len(events)), events)
    assert store.n_events == len(events)


def test_commit_is_checked_like_append(tmp_path, rng):
    events = make_events(rng, 50)
    with pytest.raises(StoreError, match="t decreases"), _create(tmp_path / "d.zarr") as w:
        t, x, y, p = w.reserve()
        t[:3], x[:3], y[:3], p[:3] = [5, 4, 6], 0, 0, 0
        w.commit(3)
    with pytest.raises(StoreError, match="outside"), _create(tmp_path / "o.zarr") as w:
        t, x, y, p = w.reserve()
        t[:2], x[:2], y[:2], p[:2] = [1, 2], [0, W], 0, 0
        w.commit(2)
    with pytest.raises(StoreError, match="cannot commit"), _create(tmp_path / "n.zarr") as w:
        w.commit(w.reserve()[0].size + 1)
    with _create(tmp_path / "ok.zarr") as w:
        w.append(events)
        t, x, y, p = w.reserve()
        t[0], x[0], y[0], p[0] = int(events.t[-1]) - 1, 0, 0, 0
        with pytest.raises(StoreError, match="precedes"):
            w.commit(1)


def test_verified_commit_checks_the_join_and_indexes_like_commit(tmp_path, rng):
    # verified=True skips only the scans the decoder has done; the store (values, chunk files,
    # ms index) is the one a checked commit writes, and a batch starting before the stored end
    # is still refused.
    events = make_events(rng, 3_003)
    kw = dict(chunk_events=1000, ms_index_chunk=64)
    for name, verified in (("c.zarr", False), ("v.zarr", True)):
        with _create(tmp_path / name, **kw) as w:
            i = 0
            while i < len(events):
                t, x, y, p = w.reserve()
                k = min(700, t.size, len(events) - i)
                t[:k], x[:k], y[:k], p[:k] = events.t[i : i + k], events.x[i : i + k], events.y[i : i + k], events.p[i : i + k]
                w.commit(k, verified=verified)
                i += k
    zc, zv = zarr.open_group(tmp_path / "c.zarr", mode="r"), zarr.open_group(tmp_path / "v.zarr", mode="r")
    for col in COLUMNS:
        np.testing.assert_array_equal(zc[col][:], zv[col][:], err_msg=col)
    assert dict(zc.attrs)["t_last_us"] == dict(zv.attrs)["t_last_us"] == int(events.t[-1])
    with _create(tmp_path / "j.zarr") as w:
        w.append(events)
        t, x, y, p = w.reserve()
        t[0], x[0], y[0], p[0] = int(events.t[-1]) - 1, 0, 0, 0
        with pytest.raises(StoreError, match="precedes"):
            w.commit(1, verified=True)


@pytest.mark.skipif(sys.platform != "linux", reason="per-thread niceness is Linux behaviour")
def test_writer_threads_run_below_the_decoding_thread(tmp_path):
    import os
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from evproc.store.writer import WRITER_NICE

    def niceness() -> int:
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def may_renice() -> bool:  # a sandbox may forbid it; the writer then runs at the caller's priority
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), min(19, niceness() + 1))
        except OSError:
            return False
        return True

    with ThreadPoolExecutor(1) as probe:
        if not probe.submit(may_renice).result():
            pytest.skip("this environment forbids raising a thread's niceness")
    mine = niceness()
    with _create(tmp_path / "n.zarr") as w:
        column = w._t
        theirs = column._thread.submit(niceness).result()
    assert theirs == min(19, mine + WRITER_NICE) and WRITER_NICE > 0
    assert niceness() == mine  # the caller's thread is untouched
