"""Reading the zarr v3 event store: time windows via ``index/ms_to_idx``, streaming window iteration.

A time ``t`` maps to an event index with two ms_to_idx lookups (the ms bin of ``t`` and the
next one) and one ``searchsorted`` over the events of that bin; only the chunk holding that
bin is decompressed. :meth:`EventStore.iter_windows` streams chunk by chunk, holding at most
one window plus halos plus one chunk in memory.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from evproc.errors import StoreError, StoreIncompleteError
from evproc.events import Events, Triggers
from evproc.store.chunks import ChunkColumn
from evproc.store.settings import STORE_VERSION
from evproc.store.writer import MS_US

_COLUMNS = ("t", "x", "y", "p")


@dataclass(frozen=True)
class Window:
    """One time window of a store: ``events`` cover ``[t0_us - halo_us, t1_us + halo_us)``."""

    t0_us: int
    """Window start (inclusive), us."""
    t1_us: int
    """Window end (exclusive), us."""
    events: Events
    """Events of the window and its halos, shapes (N,)."""


def open_store(path: str | Path) -> "EventStore":
    """Open a complete store (StoreIncompleteError if it lacks ``complete: true``)."""
    return EventStore(path)


class EventStore:
    """A complete event store opened for reading."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise StoreError(f"{self.path}: no such store")
        try:
            group = zarr.open_group(self.path, mode="r")
            self.attrs: dict = dict(group.attrs)
        except (FileNotFoundError, zarr.errors.GroupNotFoundError, ValueError, KeyError) as exc:
            raise StoreError(f"{self.path}: not a zarr event store ({exc})") from exc
        if "evproc_store_version" not in self.attrs:
            raise StoreError(f"{self.path}: not an evproc event store (no evproc_store_version attribute)")
        if self.attrs.get("complete") is not True:
            raise StoreIncompleteError(f"{self.path}: store is incomplete (no complete: true); "
                                       "its ingest was interrupted or is still running -- re-run the ingest")
        if self.attrs["evproc_store_version"] != STORE_VERSION:
            raise StoreError(f"{self.path}: store version {self.attrs['evproc_store_version']} "
                             f"is not supported (this evproc reads {STORE_VERSION})")
        try:
            self.width = int(self.attrs["width"])
            self.height = int(self.attrs["height"])
            self.n_events = int(self.attrs["n_events"])
            self.t_first_us = None if self.attrs["t_first_us"] is None else int(self.attrs["t_first_us"])
            self.t_last_us = None if self.attrs["t_last_us"] is None else int(self.attrs["t_last_us"])
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{self.path}: store attributes are damaged ({type(exc).__name__}: {exc})") from None
        limits = {"x": self.width - 1, "y": self.height - 1, "p": 1}
        try:
            self._ev = {c: self._column(group, f"events/{c}", max_value=limits.get(c), non_decreasing=c == "t")
                        for c in _COLUMNS}
            self._tr = {c: self._column(group, f"triggers/{c}", max_value=1 if c == "value" else None,
                                        non_decreasing=c == "t") for c in ("t", "id", "value")}
            self._ms_array = self._column(group, "index/ms_to_idx", max_value=self.n_events, non_decreasing=True)
        except KeyError as exc:
            raise StoreError(f"{self.path}: store lacks array {exc}") from exc
        # crc32c proves events/t holds the writer's bytes, and the writer refuses a t that decreases:
        # checking the order again on every read of a checksummed store costs ~10 % of a read
        # (docs/store.md "Checksums"); stores without checksums get it, `info --verify` every store.
        self._ev["t"].non_decreasing = not self._ev["t"].checksummed
        for c, arr in self._ev.items():
            if arr.shape != (self.n_events,):
                raise StoreError(f"{self.path}: events/{c} has {arr.shape[0]} entries, attrs say {self.n_events}")
        n_ms = 0 if self.n_events == 0 else (self.t_last_us - self.t_first_us) // MS_US + 1
        if self._ms_array.shape != (n_ms,):
            raise StoreError(f"{self.path}: index/ms_to_idx has {self._ms_array.shape[0]} entries, the events' "
                             f"time span needs {n_ms}")
        for column in self.columns():
            column.check_files()  # a missing chunk would read as zeros: refuse before anything reads
        self.chunk_events = int(self._ev["t"].chunks[0])
        self._ms: np.ndarray | None = None
        self._t_cache: tuple[tuple[int, np.ndarray], ...] = ()

    def _column(self, group: zarr.Group, name: str, **checks) -> ChunkColumn:
        return ChunkColumn(group[name], self.path / name, name, **checks)

    def columns(self) -> tuple[ChunkColumn, ...]:
        """Every array of the store (events, triggers, index), as checked chunk readers."""
        return (*self._ev.values(), *self._tr.values(), self._ms_array)

    @property
    def checksummed(self) -> bool:
        """Whether every array carries crc32c checksums (False: written before checksums, unverified)."""
        return all(c.checksummed for c in self.columns())

    @property
    def ms_to_idx(self) -> np.ndarray:
        """(K,) int64: entry k is the first index with t >= t_first_us + k*1000 (loaded once)."""
        if self._ms is None:
            self._ms = np.asarray(self._ms_array[:], np.int64)
            if self._ms.size and self._ms[0] != 0:
                raise StoreError(f"{self._ms_array.chunk_file(0)}: index/ms_to_idx[0] is {self._ms[0]}, not 0; "
                                 "the store is damaged; re-ingest it from its source")
        return self._ms

    def _t_chunk(self, ci: int) -> np.ndarray:
        # The last two decoded chunks of t are cached: a window's two ends hit them, and its read
        # reuses them. The tuple is read and replaced whole, so threads sharing a store (dask
        # tasks) never see a half-updated cache.
        cache = self._t_cache
        for cj, values in cache:
            if cj == ci:
                return values
        c = self.chunk_events
        values = self._ev["t"][ci * c : min((ci + 1) * c, self.n_events)]
        self._t_cache = (cache[-1:] if cache else ()) + ((ci, values),)
        return values

    def _t_between(self, lo: int, hi: int, *, copy: bool = False) -> np.ndarray:
        """t of events [lo, hi); a view of a cached chunk when it lies in one (a copy of it with
        ``copy``), else a new array that takes whatever the cache holds of its first and last
        chunk and decodes the rest."""
        c = self.chunk_events
        first, last = lo // c, (hi - 1) // c
        if first == last:
            view = self._t_chunk(first)[lo - first * c : hi - first * c]
            return view.copy() if copy else view
        cached = dict(self._t_cache)
        if first not in cached and last not in cached:
            return self._ev["t"][lo:hi]
        out = np.empty(hi - lo, self._ev["t"].dtype)
        a, b = lo, hi
        if first in cached:
            a = (first + 1) * c
            out[: a - lo] = cached[first][lo - first * c :]
        if last in cached:
            b = last * c
            out[b - lo :] = cached[last][: hi - b]
        if b > a:
            self._ev["t"].read_into(out[a - lo : b - lo], a)  # decoded in place: no second copy
        return out

    def _bin_bounds(self, t_us: int) -> tuple[int, int] | int:
        """Index bounds [lo, hi) holding the first event with t >= t_us, or the answer itself."""
        if self.n_events == 0 or t_us <= self.t_first_us:
            return 0
        if t_us > self.t_last_us:
            return self.n_events
        ms = self.ms_to_idx
        k = (int(t_us) - self.t_first_us) // MS_US
        lo = int(ms[k])
        hi = int(ms[k + 1]) if k + 1 < ms.size else self.n_events
        return lo, hi

    def index_of_time(self, t_us: int) -> int:
        """First event index with t >= ``t_us`` (n_events if none)."""
        bounds = self._bin_bounds(t_us)
        if isinstance(bounds, int):
            return bounds
        lo, hi = bounds
        if lo == hi:
            return lo
        return lo + int(np.searchsorted(self._t_between(lo, hi), t_us, side="left"))

    def read_range(self, i0: int, i1: int) -> Events:
        """Events with index in [i0, i1), clipped to the store."""
        i0, i1 = max(0, int(i0)), min(self.n_events, int(i1))
        if i1 <= i0:
            return Events.empty()
        return Events(*(self._ev[c][i0:i1] for c in _COLUMNS))

    def read_window(self, t0_us: int, t1_us: int) -> Events:
        """Events with t0_us <= t < t1_us."""
        if t1_us <= t0_us:
            return Events.empty()
        i0, i1 = self.index_of_time(t0_us), self.index_of_time(t1_us)
        if i1 <= i0:
            return Events.empty()
        # The lookups left t's end chunks decoded in the cache: reuse them instead of decoding again.
        t = self._t_between(i0, i1, copy=True)  # never a view of the cache
        return Events(t, *(self._ev[c][i0:i1] for c in _COLUMNS[1:]))

    def triggers(self) -> Triggers:
        """All external triggers, shapes (M,)."""
        return Triggers(*(self._tr[c][:] for c in ("t", "id", "value")))

    def iter_windows(self, window_us: int, *, halo_us: int = 0, t_start_us: int | None = None,
                     t_end_us: int | None = None) -> Iterator[Window]:
        """Consecutive windows [t0, t0 + window_us) from t_start_us (default: first event) up to
        t_end_us (default: last event + 1 us; the last window is cut there), each with its halos."""
        if int(window_us) <= 0:
            raise StoreError(f"{self.path}: iter_windows window_us must be > 0, got {window_us}")
        if int(halo_us) < 0:
            raise StoreError(f"{self.path}: iter_windows halo_us must be >= 0, got {halo_us}")
        if self.n_events == 0 and (t_start_us is None or t_end_us is None):
            return
        start = self.t_first_us if t_start_us is None else int(t_start_us)
        end = self.t_last_us + 1 if t_end_us is None else int(t_end_us)
        buf = _StreamBuffer(self)
        for t0 in range(start, end, int(window_us)):
            t1 = min(t0 + int(window_us), end)
            yield Window(t0, t1, buf.window(t0 - halo_us, t1 + halo_us))


class _StreamBuffer:
    """Events of a sliding index range [b0, b1), filled in whole chunks, dropped behind."""

    def __init__(self, store: EventStore) -> None:
        self.store = store
        self.b0 = 0
        self.cols = {c: np.empty(0, store._ev[c].dtype) for c in _COLUMNS}

    @property
    def b1(self) -> int:
        return self.b0 + self.cols["t"].size

    def _ensure(self, lo: int, hi: int) -> None:
        s = self.store
        c = s.chunk_events
        if lo < self.b0 or lo > self.b1:  # jumped outside the buffer: restart at lo's chunk
            self.b0 = (lo // c) * c
            self.cols = {k: np.empty(0, v.dtype) for k, v in self.cols.items()}
        elif lo > self.b0:
            self.cols = {k: v[lo - self.b0 :] for k, v in self.cols.items()}
            self.b0 = lo
        if hi > self.b1:
            # Reads end on chunk boundaries so each chunk is decompressed once.
            end = min(s.n_events, -(-hi // c) * c)
            new = {k: s._ev[k][self.b1 : end] for k in _COLUMNS}
            self.cols = {k: np.concatenate([self.cols[k], new[k]]) for k in _COLUMNS}

    def _index(self, t_us: int, keep_from: int | None) -> tuple[int, int]:
        """(first index with t >= t_us, start of its ms bin), keeping the buffer from keep_from."""
        bounds = self.store._bin_bounds(t_us)
        if isinstance(bounds, int):
            return bounds, bounds
        lo, hi = bounds
        self._ensure(lo if keep_from is None else min(lo, keep_from), hi)
        return lo + int(np.searchsorted(self.cols["t"][lo - self.b0 : hi - self.b0], t_us, side="left")), lo

    def window(self, t0_us: int, t1_us: int) -> Events:
        # Keep from the start of t0's ms bin, not from i0: the next window's t0 falls in this bin
        # or a later one, so the buffer only ever moves forward.
        i0, bin0 = self._index(t0_us, None)
        i1, _ = self._index(t1_us, bin0)
        i1 = max(i0, i1)
        self._ensure(min(bin0, i0), i1)
        o0, o1 = i0 - self.b0, i1 - self.b0
        return Events(*(self.cols[c][o0:o1] for c in _COLUMNS))
