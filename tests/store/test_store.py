"""Event store tests against numpy brute force on fresh random recordings."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

from evproc.errors import StoreError, StoreIncompleteError
from evproc.events import Events, Triggers
from evproc.store import EventStore, StoreSettings, StoreWriter, open_store

W, H = 320, 240


def make_events(rng: np.random.Generator, n: int) -> Events:
    """Bursty events (many per timestamp), with multi-ms gaps and one multi-second gap."""
    dt = np.where(rng.random(n) < 0.6, 0, rng.geometric(1 / 30, n))
    dt[rng.integers(1, n, 5)] += rng.integers(2_000, 50_000, 5)
    dt[rng.integers(1, n)] += 3_000_000
    dt[0] = 0
    t = int(rng.integers(0, 10**12)) + np.cumsum(dt)
    return Events.from_arrays(t, rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n))


def write_store(path, events: Events, rng, *, settings=None, triggers=None, **kw) -> EventStore:
    w = StoreWriter.create(path, width=W, height=H, source_name="rec.raw", source_format="evt3",
                           header={"serial": "00ca", "format": "EVT3"}, settings=settings, **kw)
    cuts = np.sort(rng.integers(0, len(events), 7))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(events)]):
        w.append(events.slice(a, b))
    if triggers is not None:
        w.append_triggers(triggers)
    w.finalize({"skipped": 3})
    return open_store(path)


@pytest.fixture
def recording(tmp_path, rng):
    events = make_events(rng, 30_000)
    settings = StoreSettings(chunk_events=int(rng.integers(500, 5000)), ms_index_chunk=1000)
    return write_store(tmp_path / "s.zarr", events, rng, settings=settings), events


def assert_events_equal(a: Events, b: Events) -> None:
    for name in ("t", "x", "y", "p"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert getattr(a, name).dtype == getattr(b, name).dtype


def test_round_trip_and_attrs(recording):
    store, events = recording
    assert_events_equal(store.read_range(0, store.n_events), events)
    assert (store.width, store.height, store.n_events) == (W, H, len(events))
    assert (store.t_first_us, store.t_last_us) == (int(events.t[0]), int(events.t[-1]))
    assert store.attrs["source_header"] == {"serial": "00ca", "format": "EVT3"}
    assert store.attrs["skipped"] == 3 and store.attrs["complete"] is True
    assert list(store.attrs)[-1] == "complete"
    assert_events_equal(store.read_range(-5, 10), events.slice(0, 10))
    assert len(store.read_range(10, 5)) == 0


def test_ms_to_idx_matches_brute_force(recording):
    store, events = recording
    t_first = int(events.t[0])
    k = np.arange((int(events.t[-1]) - t_first) // 1000 + 1)
    np.testing.assert_array_equal(store.ms_to_idx, np.searchsorted(events.t, t_first + 1000 * k, side="left"))


def test_index_of_time_matches_searchsorted(recording, rng):
    store, events = recording
    probes = np.r_[events.t[rng.integers(0, len(events), 200)] + rng.integers(-2, 3, 200),
                   rng.integers(events.t[0] - 5000, events.t[-1] + 5000, 200), events.t[0], events.t[-1],
                   events.t[-1] + 1, events.t[0] - 1]
    got = [store.index_of_time(int(t)) for t in probes]
    np.testing.assert_array_equal(got, np.searchsorted(events.t, probes, side="left"))


def test_read_window_matches_brute_force(recording, rng):
    store, events = recording
    t0s = np.r_[rng.integers(events.t[0] - 3000, events.t[-1] + 3000, 60), events.t[rng.integers(0, len(events), 20)]]
    lengths = np.r_[rng.integers(0, 20_000, 70), 0, -5, 1, 1, 10**7, 1000, 1, 3, 2, 1]
    for t0, dur in zip(t0s, lengths):
        t1 = int(t0 + dur)
        mask = (events.t >= t0) & (events.t < t1)
        assert_events_equal(store.read_window(int(t0), t1), events.take(mask))


def test_read_window_reuses_cached_end_chunks_exactly(recording, rng):
    """Windows over 1-6 chunks after lookups that leave none, one or both end chunks of t cached:
    the assembled t (and the other columns) equal brute force, and a returned t is never a view
    of the cache (writing into it leaves the next read intact)."""
    store, events = recording
    c = store.chunk_events
    for _ in range(150):
        i0 = int(rng.integers(0, len(events) - 1))
        i1 = int(min(len(events), i0 + rng.integers(1, 6 * c)))
        for probe in rng.choice([i0, i1 - 1, int(rng.integers(0, len(events)))], size=int(rng.integers(0, 3))):
            store.index_of_time(int(events.t[probe]))
        t0, t1 = int(events.t[i0]), int(events.t[i1 - 1]) + 1
        got = store.read_window(t0, t1)
        assert_events_equal(got, events.take((events.t >= t0) & (events.t < t1)))
        got.t[:] = -1
    assert_events_equal(store.read_range(0, len(events)), events)


@pytest.mark.parametrize("window_us,halo_us", [(1000, 0), (2500, 700), (333, 5000), (10**8, 10)])
def test_iter_windows_matches_brute_force(recording, rng, window_us, halo_us):
    store, events = recording
    # halo_us=0 is also the default: no halo unless asked for (each event in one window).
    windows = list(store.iter_windows(window_us, **({"halo_us": halo_us} if halo_us else {})))
    expected_starts = np.arange(events.t[0], events.t[-1] + 1, window_us)
    np.testing.assert_array_equal([w.t0_us for w in windows], expected_starts)
    assert windows[-1].t1_us == events.t[-1] + 1
    for w in windows[:: max(1, len(windows) // 150)] + windows[-3:]:
        mask = (events.t >= w.t0_us - halo_us) & (events.t < w.t1_us + halo_us)
        assert_events_equal(w.events, events.take(mask))
    if halo_us == 0:
        assert sum(len(w.events) for w in windows) == len(events)


def test_iter_windows_custom_range(recording, rng):
    store, events = recording
    t_start = int(events.t[len(events) // 3]) - 17
    t_end = t_start + 50_000
    windows = list(store.iter_windows(4000, halo_us=900, t_start_us=t_start, t_end_us=t_end))
    assert windows[0].t0_us == t_start and windows[-1].t1_us == t_end
    for w in windows:
        mask = (events.t >= w.t0_us - 900) & (events.t < w.t1_us + 900)
        assert_events_equal(w.events, events.take(mask))
    with pytest.raises(StoreError, match="window_us"):
        next(store.iter_windows(0))


def test_iter_windows_starting_on_a_chunk_boundary(tmp_path, rng):
    # One event per ms: every chunk's first event also starts an ms bin, so a window range that
    # starts there restarts the stream buffer exactly at a chunk boundary (first event included).
    n, c = 3000, 256
    t = int(rng.integers(0, 10**9)) + 1000 * np.arange(n)
    events = Events.from_arrays(t, rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n))
    store = write_store(tmp_path / "c.zarr", events, rng,
                        settings=StoreSettings(chunk_events=c, ms_index_chunk=1000))
    for k in (1, 4, 9):
        t_start = int(t[k * c])
        windows = list(store.iter_windows(3000, halo_us=0, t_start_us=t_start, t_end_us=t_start + 40_000))
        assert windows[0].events.t[0] == t_start
        for w in windows:
            assert_events_equal(w.events, events.take((events.t >= w.t0_us) & (events.t < w.t1_us)))


def test_plain_zarr_reads_store(recording):
    store, events = recording
    g = zarr.open_group(store.path, mode="r")
    np.testing.assert_array_equal(g["events/t"][:], events.t)
    np.testing.assert_array_equal(g["events/x"][:], events.x)
    assert g["events/x"].dtype == np.uint16 and g["events/p"].dtype == np.uint8
    assert g["events/t"].dtype == np.int64 and g["index/ms_to_idx"].dtype == np.int64
    assert g.attrs["n_events"] == len(events) and g.attrs["complete"] is True
    assert g["triggers/t"].shape == (0,)


def test_triggers_round_trip(tmp_path, rng):
    events = make_events(rng, 2000)
    tt = np.sort(rng.integers(events.t[0], events.t[-1], 300))
    triggers = Triggers.from_arrays(tt, rng.integers(0, 16, 300), rng.integers(0, 2, 300))
    store = write_store(tmp_path / "s.zarr", events, rng, triggers=triggers,
                        settings=StoreSettings(trigger_chunk=64))
    got = store.triggers()
    for name in ("t", "id", "value"):
        np.testing.assert_array_equal(getattr(got, name), getattr(triggers, name))


def test_sharded_store_round_trip(tmp_path, rng):
    events = make_events(rng, 20_000)
    settings = StoreSettings(chunk_events=1000, shard_chunks=4)
    store = write_store(tmp_path / "s.zarr", events, rng, settings=settings)
    assert_events_equal(store.read_range(0, len(events)), events)
    g = zarr.open_group(store.path, mode="r")
    assert g["events/t"].shards == (4000,) and g["events/t"].chunks == (1000,)
    t0, t1 = int(events.t[5000]), int(events.t[12000])
    assert_events_equal(store.read_window(t0, t1), events.take((events.t >= t0) & (events.t < t1)))


def test_empty_store(tmp_path):
    with StoreWriter.create(tmp_path / "e.zarr", width=W, height=H, source_name="a", source_format="npy"):
        pass
    store = open_store(tmp_path / "e.zarr")
    assert store.n_events == 0 and store.t_first_us is None
    assert len(store.read_window(0, 10**9)) == 0 and store.index_of_time(5) == 0
    assert list(store.iter_windows(1000)) == []


def test_incomplete_store_refused(tmp_path, rng):
    path = tmp_path / "i.zarr"
    w = StoreWriter.create(path, width=W, height=H, source_name="a", source_format="evt3")
    w.append(make_events(rng, 100))
    with pytest.raises(StoreIncompleteError, match="incomplete"):
        open_store(path)
    path2 = tmp_path / "j.zarr"
    with pytest.raises(RuntimeError):
        with StoreWriter.create(path2, width=W, height=H, source_name="a", source_format="evt3") as w2:
            w2.append(make_events(rng, 100))
            raise RuntimeError("interrupted")
    with pytest.raises(StoreIncompleteError):
        open_store(path2)
    assert zarr.open_group(path2, mode="r").attrs["complete"] is False


def test_overwrite_refused_unless_asked(tmp_path, rng):
    path = tmp_path / "o.zarr"
    write_store(path, make_events(rng, 500), rng)
    with pytest.raises(StoreError, match="already exists"):
        StoreWriter.create(path, width=W, height=H, source_name="a", source_format="evt3")
    events = make_events(rng, 300)
    assert_events_equal(write_store(path, events, rng, overwrite=True).read_range(0, 300), events)
    other = tmp_path / "precious"
    other.mkdir()
    (other / "data.txt").write_text("keep")
    with pytest.raises(StoreError, match="not a zarr store"):
        StoreWriter.create(other, width=W, height=H, source_name="a", source_format="x", overwrite=True)
    assert (other / "data.txt").read_text() == "keep"


def test_bad_appends_refused(tmp_path, rng):
    w = StoreWriter.create(tmp_path / "b.zarr", width=W, height=H, source_name="a", source_format="x")
    events = make_events(rng, 1000)
    w.append(events.slice(500, 1000))
    with pytest.raises(StoreError, match="precedes"):
        w.append(events.slice(0, 500))
    backwards = Events.from_arrays(events.t[::-1] + 10**9, events.x, events.y, events.p)
    with pytest.raises(StoreError, match="decreases"):
        w.append(backwards)
    outside = Events.from_arrays(events.t + 10**9, np.full(1000, W), events.y, events.p)
    with pytest.raises(StoreError, match="outside"):
        w.append(outside)
    with pytest.raises(StoreError, match="reserved|may not set"):
        w.finalize({"complete": True})


def test_missing_and_foreign_paths(tmp_path):
    with pytest.raises(StoreError, match="no such store"):
        open_store(tmp_path / "nothing.zarr")
    zarr.open_group(tmp_path / "foreign.zarr", mode="w").attrs["x"] = 1
    with pytest.raises(StoreError, match="not an evproc"):
        open_store(tmp_path / "foreign.zarr")
    with pytest.raises(StoreError, match="must be >= 1"):
        StoreSettings(chunk_events=0)


def test_writes_are_whole_chunks(tmp_path, rng, monkeypatch):
    """Appends of any size reach zarr as whole chunks (only the last may be partial).

    This spies on zarr's own array writes, so it runs the 'zarr' write path; the 'direct' path's
    whole-chunk property is checked in test_direct_chunks.py."""
    writes = []
    original = zarr.Array.__setitem__

    def spy(self, key, value):
        if self.path.startswith("events/"):
            writes.append((self.path, key.start, key.stop))
        original(self, key, value)

    monkeypatch.setattr(zarr.Array, "__setitem__", spy)
    events = make_events(rng, 10_500)
    write_store(tmp_path / "w.zarr", events, rng, settings=StoreSettings(chunk_events=1000, chunk_writes="zarr"))
    for col in ("t", "x", "y", "p"):
        spans = [(a, b) for path, a, b in writes if path == f"events/{col}"]
        assert spans == [(i, min(i + 1000, 10_500)) for i in range(0, 10_500, 1000)]


def test_read_window_from_threads(recording, rng):
    """Dask tasks share one open store across threads: concurrent reads must not mix chunks."""
    from concurrent.futures import ThreadPoolExecutor

    store, events = recording
    t0s = rng.integers(events.t[0], events.t[-1], 200)

    def check(t0):
        got = store.read_window(int(t0), int(t0) + 3000)
        mask = (events.t >= t0) & (events.t < t0 + 3000)
        return np.array_equal(got.t, events.t[mask]) and np.array_equal(got.x, events.x[mask])

    with ThreadPoolExecutor(4) as pool:
        assert all(pool.map(check, t0s))
