"""Checksummed chunks: crc32c written as zarr writes it, damage refused on every read path, the
index verified against the events, stores without checksums readable and reported unverified."""

from __future__ import annotations

import google_crc32c
import numpy as np
import pytest
import zarr
from numcodecs import Blosc

from evproc.errors import StoreError
from evproc.events import Triggers
from evproc.info import info
from evproc.store import StoreSettings, open_store
from evproc.store.verify import verify_store
from tests.store.test_store import W, assert_events_equal, make_events, write_store


def _store(tmp_path, rng, **settings):
    events = make_events(rng, int(rng.integers(20_000, 30_000)))
    s = StoreSettings(chunk_events=int(rng.integers(1000, 4000)), ms_index_chunk=700, **settings)
    return write_store(tmp_path / "s.zarr", events, rng, settings=s), events


def _chunk(store, name: str, ci: int):
    return store.path / name / "c" / str(ci)


def test_every_chunk_ends_in_its_crc32c_like_zarr_writes_it(tmp_path, rng):
    store, events = _store(tmp_path, rng)
    group = zarr.open_group(store.path, mode="r")
    for name in ("events/t", "events/x", "events/y", "events/p", "index/ms_to_idx"):
        assert [c.to_dict()["name"] for c in group[name].metadata.codecs] == ["bytes", "blosc", "crc32c"]
        data = _chunk(store, name, 0).read_bytes()
        assert int.from_bytes(data[-4:], "little") == google_crc32c.value(data[:-4])  # the spec's layout
        np.testing.assert_array_equal(group[name][:], store._ev[name[7:]][:] if name[0] == "e" else store.ms_to_idx)
    assert store.checksummed
    assert_events_equal(store.read_range(0, store.n_events), events)


@pytest.mark.parametrize("column", ["t", "x", "y", "p"])
def test_flipped_bytes_are_refused_on_whole_and_partial_reads(tmp_path, rng, column):
    store, events = _store(tmp_path, rng)
    c = store.chunk_events
    path = _chunk(store, f"events/{column}", 1)
    data = bytearray(path.read_bytes())
    at = int(rng.integers(0, len(data) - 16))
    data[at : at + 16] = bytes(b ^ 0xFF for b in data[at : at + 16])
    path.write_bytes(bytes(data))
    fresh = open_store(store.path)
    for i0, i1 in ((c, 2 * c), (c + 3, c + 10), (0, 3 * c)):
        with pytest.raises(StoreError, match=rf"events/{column}/c/1: crc32c checksum mismatch"):
            getattr(fresh.read_range(i0, i1), column)
    assert_events_equal(fresh.read_range(0, c), events.slice(0, c))  # undamaged chunks still read


def test_flipped_blosc_header_without_checksums_is_one_store_error(tmp_path, rng):
    """The old layout: a damaged header used to give SystemError on a partial-chunk read."""
    store, _ = _store(tmp_path, rng, checksums=False)
    assert not store.checksummed
    path = _chunk(store, "events/x", 0)
    data = bytearray(path.read_bytes())
    data[4:16] = bytes(b ^ 0xFF for b in data[4:16])
    path.write_bytes(bytes(data))
    for i0, i1 in ((3, 40), (0, store.chunk_events)):
        with pytest.raises(StoreError, match=r"events/x/c/0: corrupt chunk of events/x \(blosc header says"):
            store.read_range(i0, i1)


def _rewrite_chunk(store, name: str, ci: int, values: np.ndarray) -> None:
    """Replace a chunk of a store without checksums by a valid blosc frame of other values."""
    (cfg,) = [c.to_dict()["configuration"] for c in zarr.open_array(store.path / name).metadata.codecs
              if c.to_dict()["name"] == "blosc"]
    codec = Blosc(cname=cfg["cname"], clevel=cfg["clevel"], shuffle={"shuffle": 1, "bitshuffle": 2}[cfg["shuffle"]],
                  typesize=cfg["typesize"])
    _chunk(store, name, ci).write_bytes(codec.encode(values))


@pytest.mark.parametrize("column,bad", [("x", W), ("y", 10_000), ("p", 2), ("t", None)])
def test_values_out_of_range_are_refused(tmp_path, rng, column, bad):
    """What a checksum cannot catch in a store without them: decodable but impossible values."""
    store, _ = _store(tmp_path, rng, checksums=False)
    c = store.chunk_events
    values = store._ev[column][c : 2 * c].copy()
    if bad is None:
        values[c // 2] = values[c // 2 - 1] - 1  # t goes back inside the chunk
    else:
        values[c // 2] = bad
    _rewrite_chunk(store, f"events/{column}", 1, values)
    with pytest.raises(StoreError, match=rf"events/{column}/c/1: events/{column}\[{c + c // 2}\] holds .*"
                                         r"\(the store has no checksums\)"):
        store.read_range(c, 2 * c)


@pytest.mark.parametrize("name", ["events/x", "index/ms_to_idx", "triggers/t"])
def test_missing_chunk_is_refused_when_the_store_opens(tmp_path, rng, name):
    store, _ = _store(tmp_path, rng)
    if name.startswith("triggers"):
        triggers = Triggers.from_arrays(np.arange(5) * 10, np.zeros(5), np.ones(5))
        store = write_store(tmp_path / "tr.zarr", make_events(rng, 2000), rng, triggers=triggers)
    _chunk(store, name, 0).unlink()
    with pytest.raises(StoreError, match=rf"{name}/c/0: chunk file of {name} is missing inside the store"):
        open_store(store.path)
    with pytest.raises(StoreError, match=rf"{name}/c/0"):
        info(store.path)


def test_verify_reads_every_chunk_and_checks_the_index(tmp_path, rng):
    store, _ = _store(tmp_path, rng)
    result = verify_store(store)
    n_files = sum(c.n_files for c in store.columns())
    assert result.checksummed and result.n_chunks == n_files
    assert info(store.path, verify=True).verified.startswith(f"verified:   {n_files} chunks: crc32c")


def test_verify_finds_a_wrong_index_entry_in_a_store_without_checksums(tmp_path, rng):
    store, _ = _store(tmp_path, rng, checksums=False)
    ms = store.ms_to_idx.copy()
    k = int(rng.choice(np.flatnonzero(np.diff(ms[1:]) > 1))) + 1  # an entry that can move up and stay sorted
    ms[k] += 1  # now one past the first event of its ms bin
    ci = k // 700
    chunk = np.zeros(700, np.int64)
    part = ms[ci * 700 : (ci + 1) * 700]
    chunk[: part.size] = part
    _rewrite_chunk(store, "index/ms_to_idx", ci, chunk)
    with pytest.raises(StoreError, match=rf"index/ms_to_idx: entry {k} = {ms[k]} is not the first event"):
        verify_store(open_store(store.path))


def test_store_without_checksums_reads_and_is_reported_unverified(tmp_path, rng):
    store, events = _store(tmp_path, rng, checksums=False)
    group = zarr.open_group(store.path, mode="r")
    assert [c.to_dict()["name"] for c in group["events/t"].metadata.codecs] == ["bytes", "blosc"]
    assert_events_equal(open_store(store.path).read_range(0, store.n_events), events)
    result = info(store.path, verify=True)
    assert result.checksums == "none"
    assert any("UNVERIFIED" in line for line in result.lines())
    assert "UNVERIFIED bytes" in result.verified


def test_sharded_layout_reads_through_zarr_with_the_same_checks(tmp_path, rng):
    store, events = _store(tmp_path, rng, shard_chunks=3)
    col = store._ev["x"]
    assert not col.direct and col.checksummed
    assert_events_equal(store.read_range(0, store.n_events), events)
    path = store.path / "events" / "x" / "c" / "1"  # one shard file: chunks 3..5
    data = bytearray(path.read_bytes())
    data[20] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"events/x: corrupt chunk of events/x"):
        store.read_range(0, store.n_events)
    path.unlink()
    with pytest.raises(StoreError, match=r"events/x/c/1: chunk file of events/x is missing"):
        open_store(store.path)
