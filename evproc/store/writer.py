"""Streaming writer of the zarr v3 event store (layout in docs/store.md).

Appends are buffered into whole chunks (or whole shards) before they reach zarr, so every chunk
is compressed and written exactly once, by a writer thread per column while the caller goes on
decoding; memory stays at ``in_flight_chunks + 1`` buffers per column. A decoder can also write
into the free part of those buffers itself (``reserve`` / ``commit``) and spare the copy. The
``index/ms_to_idx`` table (DSEC convention) is built incrementally from each appended batch, so
finalizing never reloads ``t``. ``complete: true`` is the last attribute written; an interrupted
writer leaves ``complete: false`` and :func:`evproc.store.open_store` refuses the store.
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import google_crc32c
import numpy as np
import zarr
from numcodecs import Blosc
from zarr.codecs import BloscCodec, Crc32cCodec
from zarr.storage import LocalStore

from evproc.errors import StoreError
from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Triggers
from evproc.store.settings import STORE_VERSION, StoreSettings

MS_US = 1000
"""Microseconds per ms_to_idx bin."""
RESERVE_SLACK = 64
"""Events a chunk buffer holds beyond its chunk, so that :meth:`StoreWriter.reserve` always offers
a decoder room for a whole vector word (what lands past the chunk starts the next one), events."""


WRITER_NICE = 2
"""Niceness each column writer thread adds to its own (Linux, where niceness is per thread). The
decoding thread that feeds the writers is an ingest's critical path; with it ahead of the four
writers on two cores, a 255 M-event thesis-like file ingests 5-9 % faster (+5 measured 8 % on
it, but 7 % slower next to a busy process; +2 is within noise there). See docs/store.md."""


def _lower_priority() -> None:
    """Thread initializer of the writer threads: add WRITER_NICE to this thread's niceness."""
    if sys.platform != "linux":  # elsewhere PRIO_PROCESS would renice the whole process
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + WRITER_NICE))
    except OSError:  # a sandbox that forbids it: run at the caller's priority
        pass


def _blosc(settings: StoreSettings, shuffle: str) -> BloscCodec:
    return BloscCodec(cname=settings.cname, clevel=settings.clevel, shuffle=shuffle)


_SHUFFLE = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}


class _DirectChunks:
    """Encodes whole chunks of an unsharded array itself and writes them as the array's chunk files.

    The codecs (``bytes`` little-endian, blosc, then ``crc32c``) are read back from the array's own
    metadata and the file name from its chunk key encoding, so plain zarr reads exactly what it
    would have written; only zarr's per-chunk overhead (buffer copies, event-loop hops: ~30 % of
    the write's CPU time) is skipped. The array's shape is set once, at the end.
    """

    def __init__(self, array: zarr.Array) -> None:
        store = array.store_path.store
        if not isinstance(store, LocalStore):
            raise StoreError(f"direct chunk writes need a local store, not {type(store).__name__}")
        self._metadata = array.metadata
        (blosc,) = [c.to_dict()["configuration"] for c in array.metadata.codecs if c.to_dict()["name"] == "blosc"]
        self._codec = Blosc(cname=blosc["cname"], clevel=blosc["clevel"], shuffle=_SHUFFLE[blosc["shuffle"]],
                            blocksize=blosc["blocksize"], typesize=blosc["typesize"])
        self._crc32c = any(c.to_dict()["name"] == "crc32c" for c in array.metadata.codecs)
        self._root = Path(store.root) / array.path
        self._dirs: set[Path] = set()

    def write(self, index: int, values: np.ndarray) -> None:
        path = self._root / self._metadata.encode_chunk_key((index,))
        if path.parent not in self._dirs:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._dirs.add(path.parent)
        frame = self._codec.encode(np.ascontiguousarray(values, values.dtype.newbyteorder("<")))
        with open(path, "wb") as fh:
            fh.write(frame)
            if self._crc32c:  # zarr v3 crc32c codec: CRC-32C of the bytes before it, 4 bytes little-endian
                fh.write(google_crc32c.value(frame).to_bytes(4, "little"))


class _Column:
    """One appendable 1-D zarr array fed through fixed-size buffers of whole write units.

    A full unit is handed to this column's own writer thread (blosc releases the GIL), so
    compression and the zarr write overlap with decoding; one thread per column keeps every
    column's writes (and its resizes) in order. At most ``in_flight`` units wait per column,
    which bounds memory to ``in_flight + 1`` buffers and pushes back on a fast producer.
    """

    def __init__(self, group: zarr.Group, name: str, dtype: np.dtype, chunk: int, shard_chunks: int,
                 compressor: BloscCodec, in_flight: int, direct: bool, checksums: bool) -> None:
        shards = (chunk * shard_chunks,) if shard_chunks > 1 else None
        # write_empty_chunks: every chunk is stored (no all-zero p chunk goes missing) and zarr skips
        # its per-chunk "equals fill value" scan, which cost as much as the compression. crc32c after
        # blosc: a damaged or truncated chunk file is refused when read instead of decoding to
        # wrong events (docs/store.md "Checksums").
        self.array = group.create_array(name, shape=(0,), dtype=dtype, chunks=(chunk,), shards=shards,
                                        compressors=[compressor, Crc32cCodec()] if checksums else [compressor],
                                        fill_value=0,
                                        config={"write_empty_chunks": True})
        self.unit = chunk * shard_chunks
        self.dtype = dtype
        self.buffer = np.empty(self.unit + RESERVE_SLACK, dtype)
        self.filled = 0
        self.written = 0
        self.capacity = 0
        self.in_flight = in_flight
        self._pending: deque[tuple[Future, np.ndarray]] = deque()
        self._spare: list[np.ndarray] = []
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"evproc-store-{name}",
                                          initializer=_lower_priority)
        self._direct = _DirectChunks(self.array) if direct and shard_chunks == 1 else None

    def append(self, values: np.ndarray) -> None:
        pos = 0
        while pos < values.size:
            take = min(self.unit - self.filled, values.size - pos)
            self.buffer[self.filled : self.filled + take] = values[pos : pos + take]
            self.filled += take
            pos += take
            if self.filled == self.unit:
                self.flush()

    def commit(self, n: int, keep: int = 0) -> None:
        """Take ``n`` values written in place after the filled part (see StoreWriter.reserve); the
        ``keep`` values written after those move with them into the next buffer, uncommitted."""
        self.filled += n
        while self.filled >= self.unit:  # a small unit (tests) may take several
            self.flush(keep)

    def flush(self, keep: int = 0) -> None:
        """Hand the buffered values (one unit at most) to the writer thread and continue in another
        buffer, which starts with whatever was committed past the unit (and ``keep`` more)."""
        if self.filled == 0:
            return
        count = min(self.filled, self.unit)
        end = self.written + count
        full = self.buffer
        self.buffer = self._spare.pop() if self._spare else np.empty(self.unit + RESERVE_SLACK, self.dtype)
        over = self.filled - count
        self.buffer[: over + keep] = full[count : self.filled + keep]
        if self._direct is not None:
            # The array keeps shape 0 until close(): direct chunks need no resize on the way.
            full[count : self.unit] = 0  # a last, partial chunk is stored padded with the fill value
            self._submit(self._direct.write, self.written // self.unit, full[: self.unit], buffer=full)
        else:
            if end > self.capacity:
                # Grow geometrically: each resize rewrites the array metadata, which cost as much as
                # compressing a chunk when done per chunk. close() trims to the written length.
                self.capacity = max(end, 2 * self.capacity, 8 * self.unit)
                self._submit(self.array.resize, (self.capacity,))
            self._submit(self.array.__setitem__, slice(self.written, end), full[:count], buffer=full)
        self.written = end
        self.filled = over

    def _submit(self, fn, *args, buffer: np.ndarray | None = None) -> None:
        while len(self._pending) >= self.in_flight or (self._pending and self._pending[0][0].done()):
            self._retire()
        self._pending.append((self._thread.submit(fn, *args), buffer))

    def _retire(self) -> None:
        future, buffer = self._pending.popleft()
        future.result()  # re-raises a failed write here, in the appending thread
        if buffer is not None:
            self._spare.append(buffer)

    def close(self) -> None:
        """Flush the last (partial) chunk, wait for every write, trim the array to the written length."""
        self.flush()
        while self._pending:
            self._retire()
        self._thread.shutdown()
        if self.array.shape[0] != self.written:
            self.array.resize((self.written,))

    def abandon(self) -> None:
        """Wait for queued writes without raising (the store is left incomplete)."""
        self._thread.shutdown(wait=True, cancel_futures=True)


class StoreWriter:
    """Write one event store. Use :meth:`create`; append in time order; :meth:`finalize` last."""

    def __init__(self, group: zarr.Group, path: Path, settings: StoreSettings) -> None:
        self._group = group
        self.path = path
        self.settings = settings
        c, s = settings.chunk_events, settings.shard_chunks
        ev = group.require_group("events")
        f, d, k = settings.in_flight_chunks, settings.chunk_writes == "direct", settings.checksums
        self._t = _Column(ev, "t", T_DTYPE, c, s, _blosc(settings, "shuffle"), f, d, k)
        self._x = _Column(ev, "x", XY_DTYPE, c, s, _blosc(settings, "bitshuffle"), f, d, k)
        self._y = _Column(ev, "y", XY_DTYPE, c, s, _blosc(settings, "bitshuffle"), f, d, k)
        self._p = _Column(ev, "p", P_DTYPE, c, s, _blosc(settings, "bitshuffle"), f, d, k)
        tg = group.require_group("triggers")
        tc = settings.trigger_chunk
        self._tr_t = _Column(tg, "t", T_DTYPE, tc, 1, _blosc(settings, "shuffle"), f, d, k)
        self._tr_id = _Column(tg, "id", P_DTYPE, tc, 1, _blosc(settings, "bitshuffle"), f, d, k)
        self._tr_value = _Column(tg, "value", P_DTYPE, tc, 1, _blosc(settings, "bitshuffle"), f, d, k)
        ix = group.require_group("index")
        self._ms = _Column(ix, "ms_to_idx", T_DTYPE, settings.ms_index_chunk, 1, _blosc(settings, "shuffle"), f, d, k)
        self._columns = [self._t, self._x, self._y, self._p, self._tr_t, self._tr_id, self._tr_value, self._ms]
        self._side: dict[str, _Column] = {}  # index/NAME side tables, created on first append
        self.n_events = 0
        self.t_first_us: int | None = None
        self.t_last_us: int | None = None
        self._t_last_trigger: int | None = None
        self._ms_next = 0
        self._width = int(group.attrs["width"])
        self._height = int(group.attrs["height"])
        self.finalized = False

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
        t, x, y, p = (np.asarray(events.t, T_DTYPE), np.asarray(events.x, XY_DTYPE),
                      np.asarray(events.y, XY_DTYPE), np.asarray(events.p, P_DTYPE))
        self._check(t, x, y, p)
        for column, values in ((self._t, t), (self._x, x), (self._y, y), (self._p, p)):
            column.append(values)
        self.n_events += n
        self.t_last_us = int(t[-1])

    def reserve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Views ``(t, x, y, p)`` of free chunk-buffer space, shapes (K,), K > RESERVE_SLACK: a decoder
        writes events there in place, then calls :meth:`commit`. Valid until the next write call."""
        self._check_open()
        return tuple(c.buffer[c.filled :] for c in (self._t, self._x, self._y, self._p))

    def commit(self, n: int, *, verified: bool = False, keep: int = 0) -> None:
        """Append the first ``n`` events written into the views of :meth:`reserve`, checked as
        :meth:`append` checks a batch; the ``keep`` events written after them stay uncommitted at
        the front of the next :meth:`reserve` (a decoder's look-back, see ``evproc.io._holdback``).

        ``verified=True`` is for a decoder that has already checked, event by event as it decoded,
        that t never decreases, that x and y lie inside this store's geometry and that p is 0 or 1
        (the RAW kernels: ``EventReader.verifies_events``). The writer then checks only the join
        to the previous batch: the three scans over the batch cost 1.2-1.5 ms per 1 M events on
        the decoding thread, which is the critical path of an ingest (~12 % of it)."""
        self._check_open()
        if not (0 <= n and 0 <= keep and n + keep <= self._t.buffer.size - self._t.filled):
            raise StoreError(f"{self.path}: cannot commit {n} (+{keep} kept) events into the reserved space")
        if n == 0:
            return
        t, x, y, p = (c.buffer[c.filled : c.filled + n] for c in (self._t, self._x, self._y, self._p))
        if verified:
            self._check_join(t)
        else:
            self._check(t, x, y, p)
        self.t_last_us = int(t[-1])  # read before commit() may hand the buffer to a writer thread
        for column in (self._t, self._x, self._y, self._p):
            column.commit(n, keep)
        self.n_events += n

    def _check(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> None:
        """Refuse a batch that breaks the store's invariants; index it in ms_to_idx."""
        if np.any(t[1:] < t[:-1]):
            bad = int(np.flatnonzero(t[1:] < t[:-1])[0]) + 1
            raise StoreError(f"{self.path}: t decreases inside the appended batch at event {self.n_events + bad}")
        if int(x.max()) >= self._width or int(y.max()) >= self._height:
            raise StoreError(f"{self.path}: events outside the {self._width}x{self._height} px sensor "
                             f"in the batch starting at event {self.n_events}")
        if int(p.max()) > 1:
            raise StoreError(f"{self.path}: polarity > 1 in the batch starting at event {self.n_events}")
        self._check_join(t)

    def _check_join(self, t: np.ndarray) -> None:
        """Refuse a batch that starts before the stored events end; index it in ms_to_idx."""
        if self.t_last_us is not None and t[0] < self.t_last_us:
            raise StoreError(f"{self.path}: appended t={int(t[0])} us precedes the stored t={self.t_last_us} us "
                             f"(event {self.n_events})")
        if self.t_first_us is None:
            self.t_first_us = int(t[0])
        self._index_ms(t)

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

    def append_index(self, name: str, values: np.ndarray) -> None:
        """Append int64 values to the side table ``index/NAME``, shape (K,), created on first use
        (e.g. a ROS bag's ``bag_t_us`` / ``bag_stamp_ns``, one row per message; docs/store.md)."""
        self._check_open()
        values = np.asarray(values, dtype=T_DTYPE)
        if name not in self._side:
            if name == "ms_to_idx" or not name.isidentifier():
                raise StoreError(f"{self.path}: index/{name} is not a valid side table name")
            s = self.settings
            self._side[name] = _Column(self._group.require_group("index"), name, T_DTYPE, s.ms_index_chunk, 1,
                                       _blosc(s, "shuffle"), s.in_flight_chunks, s.chunk_writes == "direct",
                                       s.checksums)
            self._columns.append(self._side[name])
        self._side[name].append(values)

    def finalize(self, extra_attrs: dict | None = None) -> None:
        """Flush buffers, write counts and times, then ``complete: true`` as the very last write."""
        self._check_open()
        reserved = {"complete", "evproc_store_version", "width", "height"} & set(extra_attrs or {})
        if reserved:
            raise StoreError(f"{self.path}: extra_attrs may not set {sorted(reserved)}")
        for col in self._columns:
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

    def _check_open(self) -> None:
        if self.finalized:
            raise StoreError(f"{self.path}: store already finalized")

    def __enter__(self) -> "StoreWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # An exception leaves the store incomplete on purpose; a clean exit finalizes it.
        if exc_type is None and not self.finalized:
            self.finalize()
        elif not self.finalized:
            for col in self._columns:
                col.abandon()

