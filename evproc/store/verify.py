"""``evproc info --verify``: read every chunk of a store and check the index against the events.

Every chunk goes through the checked read path (:class:`evproc.store.chunks.ChunkColumn`: file
present, crc32c, blosc header, value ranges), one chunk at a time, so memory stays at one chunk
per column. ``t`` is checked non-decreasing within and across chunks (reads of a checksummed
store leave that to the checksum) and its ends against the attributes, and ``index/ms_to_idx`` against ``t``: entry k must be the first index with
``t >= t_first_us + k*1000`` (docs/store.md), i.e. ``t[ms[k] - 1] < b_k <= t[ms[k]]``.
The first problem raises a :class:`StoreError` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import StoreError
from evproc.store.reader import EventStore
from evproc.store.writer import MS_US


@dataclass(frozen=True)
class VerifyResult:
    """What a verification read."""

    n_chunks: int
    """Chunk files read and checked (all arrays)."""
    checksummed: bool
    """Whether their bytes were checked against crc32c (False: a store written before checksums)."""

    def line(self) -> str:
        if self.checksummed:
            return (f"verified:   {self.n_chunks} chunks: crc32c, value ranges and index/ms_to_idx against "
                    "events/t all match")
        return (f"verified:   UNVERIFIED bytes: {self.n_chunks} chunks have value ranges and an index/ms_to_idx "
                "that match events/t, but the store was written before checksums (no crc32c), so damage that "
                "stays in range cannot be seen; re-ingest it from its source to add them")


def _chunk_slices(n: int, chunk: int):
    for i0 in range(0, n, chunk):
        yield i0, min(i0 + chunk, n)


def verify_store(store: EventStore) -> VerifyResult:
    """Read and check every chunk of ``store``; StoreError at the first problem."""
    n_chunks = 0
    for column in store.columns():
        if column.name == "events/t":
            continue  # read below, with the index
        for i0, i1 in _chunk_slices(column.shape[0], column.chunks[0]):
            column[i0:i1]
            n_chunks += 1
    ms = store.ms_to_idx
    t_col = store._ev["t"]
    bounds = store.t_first_us + np.arange(ms.size, dtype=np.int64) * MS_US if ms.size else ms
    last = None
    for i0, i1 in _chunk_slices(store.n_events, store.chunk_events):
        t = t_col[i0:i1]
        n_chunks += 1
        where = t_col.chunk_file(i0 // store.chunk_events)
        if i0 == 0 and t[0] != store.t_first_us:
            raise StoreError(f"{where}: events/t[0] is {t[0]}, the attributes say t_first_us {store.t_first_us}")
        if last is not None and t[0] < last:
            raise StoreError(f"{where}: events/t[{i0}] = {t[0]} precedes the previous chunk's last t {last}")
        if np.any(t[1:] < t[:-1]):  # reads of a checksummed store leave the order to the checksum
            bad = i0 + int(np.argmax(t[1:] < t[:-1])) + 1
            raise StoreError(f"{where}: events/t[{bad}] decreases; the store is damaged; re-ingest it from its source")
        last = int(t[-1])
        # Entries pointing into this chunk: t[ms] >= b; entries whose previous event lies here: t[ms-1] < b.
        k = np.flatnonzero((ms >= i0) & (ms < i1))
        bad = k[t[ms[k] - i0] < bounds[k]]
        k_prev = np.flatnonzero((ms - 1 >= i0) & (ms - 1 < i1))
        bad_prev = k_prev[t[ms[k_prev] - 1 - i0] >= bounds[k_prev]]
        if bad.size or bad_prev.size:
            k0 = int(min(bad.min(initial=ms.size), bad_prev.min(initial=ms.size)))
            raise StoreError(f"{store.path / 'index' / 'ms_to_idx'}: entry {k0} = {ms[k0]} is not the first event "
                             f"with t >= {bounds[k0]} us (events/t chunk {where}); the store is damaged; "
                             "re-ingest it from its source")
    if last is not None and last != store.t_last_us:
        raise StoreError(f"{store.path}: the last event's t is {last}, the attributes say t_last_us {store.t_last_us}")
    if ms.size and int(ms[-1]) >= store.n_events:
        raise StoreError(f"{store.path / 'index' / 'ms_to_idx'}: last entry {ms[-1]} points past the "
                         f"{store.n_events} events")
    return VerifyResult(n_chunks=n_chunks, checksummed=store.checksummed)
