"""Whole-chunk reads (``chunks.ChunkColumn``) against plain zarr on the same arrays."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

from evproc.errors import StoreError
from evproc.store import StoreSettings
from evproc.store.chunks import ChunkColumn
from tests.store.test_store import make_events, write_store

COLUMNS = ("t", "x", "y", "p")


@pytest.fixture
def store(tmp_path, rng):
    events = make_events(rng, int(rng.integers(20_000, 40_000)))
    chunk = int(rng.integers(300, 4000))  # the last chunk is partial almost surely
    return write_store(tmp_path / "s.zarr", events, rng, settings=StoreSettings(chunk_events=chunk))


def test_ranges_equal_plain_zarr(store, rng):
    group = zarr.open_group(store.path, mode="r")
    assert all(store._ev[c].direct for c in COLUMNS)
    n, c = store.n_events, store.chunk_events
    ranges = [(0, n), (0, c), (c, 2 * c), (n - 1, n), (n - c // 2, n), (5, 5), (n - 3, n + 10)]
    ranges += [tuple(sorted(rng.integers(0, n + 1, 2))) for _ in range(40)]
    for i0, i1 in ranges:
        for col in COLUMNS:
            got, ref = store._ev[col][i0:i1], group[f"events/{col}"][i0:i1]
            np.testing.assert_array_equal(got, ref, err_msg=f"{col}[{i0}:{i1}]")
            assert got.dtype == ref.dtype


def test_missing_chunk_is_a_store_error_unlike_zarr(store):
    """zarr reads a missing chunk as the fill value; inside a complete store it is damage."""
    c = store.chunk_events
    (store.path / "events" / "x" / "c" / "1").unlink()
    assert not zarr.open_group(store.path, mode="r")["events/x"][c : 2 * c].any()
    with pytest.raises(StoreError, match=r"events/x/c/1: chunk file of events/x is missing"):
        store._ev["x"][c // 2 : 3 * c]


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_corrupt_chunk_is_a_store_error_naming_the_file(store, damage):
    path = store.path / "events" / "t" / "c" / "0"
    data = path.read_bytes()
    path.write_bytes(data[:10] if damage == "truncate" else bytes(len(data)))
    with pytest.raises(StoreError, match=r"events/t/c/0: crc32c checksum mismatch"):
        store.read_range(0, 5)


def test_other_layouts_read_through_zarr(tmp_path, rng):
    values = rng.integers(0, 2**40, 10_000)
    arr = zarr.create_array(tmp_path / "a.zarr", shape=values.shape, chunks=(700,), dtype="int64",
                            compressors=zarr.codecs.ZstdCodec())
    arr[:] = values
    col = ChunkColumn(zarr.open_array(tmp_path / "a.zarr", mode="r"), tmp_path / "a.zarr", "a")
    assert not col.direct
    np.testing.assert_array_equal(col[123:9_000], values[123:9_000])


def test_read_into_fills_the_given_array_as_a_slice_reads(store, rng):
    """read_into decodes whole chunks in place; it must give what a slice gives, anywhere."""
    group = zarr.open_group(store.path, mode="r")
    n, c = store.n_events, store.chunk_events
    ranges = [(0, n), (c, 3 * c), (c - 1, 2 * c + 1), (n - 1, n), (7, 7)]
    ranges += [tuple(sorted(rng.integers(0, n + 1, 2))) for _ in range(30)]
    for col in COLUMNS:
        for i0, i1 in ranges:
            out = np.full(i1 - i0, 99, store._ev[col].dtype)
            store._ev[col].read_into(out, int(i0))
            np.testing.assert_array_equal(out, group[f"events/{col}"][i0:i1], err_msg=f"{col}[{i0}:{i1}]")
    with pytest.raises(ValueError, match="read_into needs"):
        store._ev["t"].read_into(np.empty(4, np.int32), 0)
    with pytest.raises(ValueError, match="read_into needs"):
        store._ev["t"].read_into(np.empty(4, np.int64), n - 2)


def test_windows_across_chunks_with_cached_ends_equal_plain_zarr(store, rng):
    """read_window assembles t from the cached end chunks and the middle decoded into place."""
    group = zarr.open_group(store.path, mode="r")
    t_all = group["events/t"][:]
    c = store.chunk_events
    t_lo, t_hi = int(t_all[0]), int(t_all[-1]) + 1
    spans = [(int(t_all[c // 2]), int(t_all[min(4 * c + c // 3, t_all.size - 1)]))]
    spans += [tuple(sorted(int(v) for v in rng.integers(t_lo, t_hi, 2))) for _ in range(20)]
    for t0, t1 in spans:
        store.index_of_time(t0), store.index_of_time(t1)  # both ends' chunks now cached, as in a task
        ev = store.read_window(t0, t1)
        i0, i1 = np.searchsorted(t_all, [t0, t1])
        for col in COLUMNS:
            np.testing.assert_array_equal(getattr(ev, col), group[f"events/{col}"][i0:i1], err_msg=f"{col} {t0}..{t1}")
