"""Streaming writer of the zarr v3 event store (layout in docs/store.md).

Appends are buffered into whole chunks (or whole shards) before they reach zarr, so every chunk
is compressed and written exactly once and memory stays at one buffer per column. The
``index/ms_to_idx`` table (DSEC convention) is built incrementally from each appended batch, so
finalizing never reloads ``t``. ``complete: true`` is the last attribute written; an interrupted
writer leaves ``complete: false`` and :func:`evproc.store.open_store` refuses the store.
"""

from __future__ import annotations

import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from evproc.errors import StoreError
from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Triggers
from evproc.store.settings import STORE_VERSION, StoreSettings

MS_US = 1000
"""Microseconds per ms_to_idx bin."""


def _blosc(settings: StoreSettings, shuffle: str) -> BloscCodec:
    return BloscCodec(cname=settings.cname, clevel=settings.clevel, shuffle=shuffle)


class _Column:
    """One appendable 1-D zarr array fed through a fixed-size buffer of whole write units."""

    def __init__(self, group: zarr.Group, name: str, dtype: np.dtype, chunk: int, shard_chunks: int,
                 compressor: BloscCodec) -> None:
        shards = (chunk * shard_chunks,) if shard_chunks > 1 else None
        # write_empty_chunks: every chunk is stored (no all-zero p chunk goes missing) and zarr skips
        # its per-chunk "equals fill value" scan, which cost as much as the compression.
        self.array = group.create_array(name, shape=(0,), dtype=dtype, chunks=(chunk,), shards=shards,
                                        compressors=[compressor], fill_value=0,
                                        config={"write_empty_chunks": True})
        self.unit = chunk * shard_chunks
        self.buffer = np.empty(self.unit, dtype)
        self.filled = 0
        self.written = 0
        self.capacity = 0

    def append(self, values: np.ndarray) -> None:
        pos = 0
        while pos < values.size:
            take = min(self.unit - self.filled, values.size - pos)
            self.buffer[self.filled : self.filled + take] = values[pos : pos + take]
            self.filled += take
            pos += take
            if self.filled == self.unit:
                self.flush()

    def flush(self) -> None:
        if self.filled == 0:
            return
        end = self.written + self.filled
        if end > self.capacity:
            # Grow geometrically: each resize rewrites the array metadata, which cost as much as
            # compressing a chunk when done per chunk. close() trims to the written length.
            self.capacity = max(end, 2 * self.capacity, 8 * self.unit)
            self.array.resize((self.capacity,))
        self.array[self.written : end] = self.buffer[: self.filled]
        self.written = end
        self.filled = 0

    def close(self) -> None:
        """Flush the last (partial) chunk and trim the array to the written length."""
        self.flush()
        if self.array.shape[0] != self.written:
            self.array.resize((self.written,))


class StoreWriter:
    """Write one event store. Use :meth:`create`; append in time order; :meth:`finalize` last."""

    def __init__(self, group: zarr.Group, path: Path, settings: StoreSettings) -> None:
        self._group = group
        self.path = path
        self.settings = settings
        c, s = settings.chunk_events, settings.shard_chunks
        ev = group.require_group("events")
        self._t = _Column(ev, "t", T_DTYPE, c, s, _blosc(settings, "shuffle"))
        self._x = _Column(ev, "x", XY_DTYPE, c, s, _blosc(settings, "bitshuffle"))
        self._y = _Column(ev, "y", XY_DTYPE, c, s, _blosc(settings, "bitshuffle"))
        self._p = _Column(ev, "p", P_DTYPE, c, s, _blosc(settings, "bitshuffle"))
        tg = group.require_group("triggers")
        tc = settings.trigger_chunk
        self._tr_t = _Column(tg, "t", T_DTYPE, tc, 1, _blosc(settings, "shuffle"))
        self._tr_id = _Column(tg, "id", P_DTYPE, tc, 1, _blosc(settings, "bitshuffle"))
        self._tr_value = _Column(tg, "value", P_DTYPE, tc, 1, _blosc(settings, "bitshuffle"))
        ix = group.require_group("index")
        self._ms = _Column(ix, "ms_to_idx", T_DTYPE, settings.ms_index_chunk, 1, _blosc(settings, "shuffle"))
        self.n_events = 0
        self.t_first_us: int | None = None
        self.t_last_us: int | None = None
        self._t_last_trigger: int | None = None
        self._ms_next = 0
        self._width = int(group.attrs["width"])
        self._height = int(group.attrs["height"])
        self.finalized = False
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="evproc-store")

    @classmethod
    def create(cls, path: str | Path, *, width: int, height: int, source_name: str, source_format: str,
               header: dict[str, str] | None = None, overwrite: bool = False,
               settings: StoreSettings | None = None) -> "StoreWriter":
        """Create an empty store at ``path``; refuses an existing path unless ``overwrite``."""
        path = Path(path)
        if not (0 < int(width) <= 65536 and 0 < int(height) <= 65536):
            raise StoreError(f"{path}: sensor geometry {width}x{height} px is not in 1..65536")
        if path.exists() or path.is_symlink():
            if not overwrite:
                raise StoreError(f"{path}: already exists (pass overwrite=True / --overwrite to replace it)")
            if not (path.is_dir() and (path / "zarr.json").is_file()):
                raise StoreError(f"{path}: exists and is not a zarr store; refusing to delete it")
            shutil.rmtree(path)
        try:
            group = zarr.open_group(path, mode="w-", zarr_format=3)
        except (OSError, FileExistsError) as exc:
            raise StoreError(f"{path}: cannot create store ({exc})") from exc
        group.attrs.update({
            "evproc_store_version": STORE_VERSION,
            "width": int(width),
            "height": int(height),
            "source_name": str(source_name),
            "source_format": str(source_format),
            "source_header": {str(k): str(v) for k, v in (header or {}).items()},
            "complete": False,
        })
        return cls(group, path, settings or StoreSettings())

    def append(self, events: Events) -> None:
        """Append a batch, shapes (N,); t must continue non-decreasing from the previous batch."""
        self._check_open()
        n = len(events)
        if n == 0:
            return
        t = np.asarray(events.t, T_DTYPE)
        if np.any(t[1:] < t[:-1]):
            bad = int(np.flatnonzero(t[1:] < t[:-1])[0]) + 1
            raise StoreError(f"{self.path}: t decreases inside the appended batch at event {self.n_events + bad}")
        if self.t_last_us is not None and t[0] < self.t_last_us:
            raise StoreError(f"{self.path}: appended t={int(t[0])} us precedes the stored t={self.t_last_us} us "
                             f"(event {self.n_events})")
        if int(events.x.max()) >= self._width or int(events.y.max()) >= self._height:
            raise StoreError(f"{self.path}: events outside the {self._width}x{self._height} px sensor "
                             f"in the batch starting at event {self.n_events}")
        if int(events.p.max()) > 1:
            raise StoreError(f"{self.path}: polarity > 1 in the batch starting at event {self.n_events}")
        if self.t_first_us is None:
            self.t_first_us = int(t[0])
        self._index_ms(t)
        # The four columns compress in parallel threads (blosc releases the GIL).
        columns = (self._t, self._x, self._y, self._p)
        values = (t, np.asarray(events.x, XY_DTYPE), np.asarray(events.y, XY_DTYPE), np.asarray(events.p, P_DTYPE))
        for future in [self._pool.submit(c.append, v) for c, v in zip(columns, values)]:
            future.result()
        self.n_events += n
        self.t_last_us = int(t[-1])

    @property
    def n_triggers(self) -> int:
        """Triggers appended so far."""
        return self._tr_t.written + self._tr_t.filled

    def _index_ms(self, t: np.ndarray) -> None:
        # DSEC ms_to_idx: entry k = first index with t >= t_first + k*1000. Every boundary up to this
        # batch's last t has its answer inside this batch (earlier boundaries were answered already).
        k_end = (int(t[-1]) - self.t_first_us) // MS_US + 1
        if k_end <= self._ms_next:
            return
        bounds = self.t_first_us + np.arange(self._ms_next, k_end, dtype=np.int64) * MS_US
        self._ms.append(self.n_events + np.searchsorted(t, bounds, side="left").astype(np.int64))
        self._ms_next = k_end

    def append_triggers(self, triggers: Triggers) -> None:
        """Append external triggers, shapes (M,), t non-decreasing across calls."""
        self._check_open()
        if len(triggers) == 0:
            return
        t = np.asarray(triggers.t, T_DTYPE)
        if np.any(t[1:] < t[:-1]) or (self._t_last_trigger is not None and t[0] < self._t_last_trigger):
            raise StoreError(f"{self.path}: trigger t decreases (after {self.n_triggers} triggers)")
        self._tr_t.append(t)
        self._tr_id.append(np.asarray(triggers.id, P_DTYPE))
        self._tr_value.append(np.asarray(triggers.value, P_DTYPE))
        self._t_last_trigger = int(t[-1])

    def finalize(self, extra_attrs: dict | None = None) -> None:
        """Flush buffers, write counts and times, then ``complete: true`` as the very last write."""
        self._check_open()
        reserved = {"complete", "evproc_store_version", "width", "height"} & set(extra_attrs or {})
        if reserved:
            raise StoreError(f"{self.path}: extra_attrs may not set {sorted(reserved)}")
        for col in (self._t, self._x, self._y, self._p, self._tr_t, self._tr_id, self._tr_value, self._ms):
            col.close()
        attrs = dict(extra_attrs or {})
        attrs.setdefault("skipped", 0)
        attrs.update({
            "n_events": self.n_events,
            "t_first_us": self.t_first_us,
            "t_last_us": self.t_last_us,
            "n_triggers": self.n_triggers,
            "ms_to_idx_len": self._ms.written,
        })
        # Rewrite without `complete` (still refused by readers), then add it as the last key and write.
        merged = {k: v for k, v in self._group.attrs.asdict().items() if k != "complete"}
        merged.update(attrs)
        self._group.attrs.put(merged)
        self._group.attrs["complete"] = True
        self.finalized = True
        self._pool.shutdown()

    def _check_open(self) -> None:
        if self.finalized:
            raise StoreError(f"{self.path}: store already finalized")

    def __enter__(self) -> "StoreWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # An exception leaves the store incomplete on purpose; a clean exit finalizes it.
        if exc_type is None and not self.finalized:
            self.finalize()
        self._pool.shutdown()

