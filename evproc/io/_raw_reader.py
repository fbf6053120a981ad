"""Streaming of fixed-size-word Prophesee RAW payloads (EVT 3.0, EVT 2.0) through a compiled kernel.

The file is read ``chunk_bytes`` at a time into one reused buffer; a partial word at the end of a
read is carried to the next, and the kernel's state vector carries everything else, so what is
decoded never depends on the chunk size. Each kernel call fills fresh output arrays of at most
``BATCH_EVENTS`` (handed out as they are, no copy), so memory stays bounded by the chunk.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import ClassVar

import numpy as np

from evproc.errors import DecodeError
from evproc.io import _evt3_kernel
from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Triggers
from evproc.io.base import EventReader, ReaderSettings
from evproc.io._evt3_kernel import (C_DROPPED_EVENTS, C_FIRST_SKIP, C_MAX_BACK_US, C_REORDERED, C_SKIPPED_WORDS,
                                    S_T_EMITTED, S_WINDOW_US)
from evproc.io._holdback import Holdback
from evproc.io.raw_header import parse_header, read_header
from evproc.io.sensor_geometry import infer_geometry

_MAX_NOTES = 5
_SHARED_SLOTS = [S_T_EMITTED, S_WINDOW_US]
"""State slots a predicted state need not match: the latest time emitted and the look-back."""

SPLIT_WORDS = 0
"""Words per part of a two-thread decode step whatever ``ReaderSettings.decode_threads`` says, or 0
(the default: parts of ``TWO_THREAD_WORDS`` with ``decode_threads=2``, one thread otherwise); the
tests and fuzzers set it to tiny parts. One thread decodes a part while a second decodes the next
from a predicted state, which is checked once the first arrives there (a wrong prediction only
costs a re-decode)."""
TWO_THREAD_WORDS = 1 << 20
"""Words per part with ``decode_threads=2`` (2 MiB of EVT 3.0). Measured on the 100 M-event LED
file, best of 3 (M events/s): one thread 217; parts of 2**19 words 333, 2**20 332, 2**21 293
(2**21 words there hold more than SPLIT_EVENTS, so the second thread stops early and waits)."""
SPLIT_EVENTS = 1 << 22
"""Most events the second thread decodes ahead (52 MiB of output) before it waits to be joined."""

BATCH_EVENTS = 1 << 18
"""Most events per yielded batch. 256 Ki events are 3.75 MiB of output: small enough to stay in the
L3 cache while the consumer (compression, the store) reads them, large enough that the per-batch
Python overhead (~20 us) is < 3 % at 300 M events/s."""


class RawWordReader(EventReader):
    """Base of the RAW readers: header, chunked reading, error reporting. Subclasses give the kernel."""

    supports_triggers = True
    supports_header = True
    supports_geometry = True
    verifies_events = True  # every kernel checks time order, the geometry it is given, and p
    encoding: ClassVar[str]
    """Header encoding this reader decodes ('evt3', 'evt2')."""
    label: ClassVar[str]
    """Format name in messages ('EVT 3.0')."""
    word_bytes: ClassVar[int]
    """Bytes per word, B."""
    max_coordinate: ClassVar[int] = 2048
    """Coordinates the format can address (used when the header states no geometry), px."""
    max_events_per_word: ClassVar[int] = 1
    """Most events one word decodes to (the kernel stops this far before the output's end)."""

    def __init__(self, path, settings: ReaderSettings | None = None) -> None:
        super().__init__(path, settings)
        if self.settings.chunk_bytes < 1:
            raise DecodeError(f"{self.path}: chunk_bytes must be >= 1, got {self.settings.chunk_bytes}")
        self._raw = read_header(self.path)
        if not self._raw.entries:
            raise DecodeError(
                f"{self.path}: no '% key value' RAW header at byte offset 0, so not a Prophesee {self.label} file"
            )
        if self._raw.encoding not in (None, self.encoding):
            raise DecodeError(
                f"{self.path}: header says the payload is {self._raw.encoding!r}, not {self.label} ({self.encoding!r})"
            )
        self._width, self._height = self._raw.width, self._raw.height
        self._geometry_source = self._raw.geometry_source
        if self._width is None and self._height is None:
            inferred = infer_geometry(self._raw.entries)
            if inferred is not None:
                self._width, self._height, self._geometry_source = inferred
        self._fh = None

    @classmethod
    def sniff(cls, path, head: bytes) -> bool:
        return parse_header(head).encoding == cls.encoding

    @property
    def header(self) -> dict[str, str]:
        return dict(self._raw.entries)

    @property
    def data_offset(self) -> int:
        """Byte offset of the first payload word, B."""
        return self._raw.data_offset

    # -- what subclasses provide ------------------------------------------------------------------

    def _new_state(self) -> np.ndarray:
        raise NotImplementedError

    def _kernel(self, words, pos, state, width, height, skip, ev_t, ev_x, ev_y, ev_p, tr_t, tr_id, tr_value, counters):
        raise NotImplementedError

    def _describe(self, err: int, word: int, state: np.ndarray, counters: np.ndarray, width: int,
                  height: int) -> str:
        """What error code ``err`` at ``word`` means, for the message."""
        raise NotImplementedError

    def _split_point(self, words: np.ndarray, start: int, state: np.ndarray) -> tuple[int, np.ndarray]:
        """Where a second thread may start decoding ``words`` (>= start) and the state it predicts
        there, or ``(-1, state)`` (one thread): EVT 3.0 has a predictor, other encodings not yet."""
        if self.encoding == "evt3":
            return _evt3_kernel.split_point(words, start, state)
        return -1, state

    def _geometry_text(self, width: int, height: int) -> str:
        """'the WxH geometry (where it came from)', for messages about coordinates outside it."""
        return f"the {width}x{height} geometry ({self.geometry_source or 'the most the format can address'})"

    def _event_capacity(self, chunk_bytes: int) -> int:
        return min(max(chunk_bytes // 4, 16), BATCH_EVENTS) + self.max_events_per_word

    # -- streaming --------------------------------------------------------------------------------

    def _note(self, text: str) -> None:
        if len(self.stats.notes) < _MAX_NOTES:
            self.stats.notes.append(text)

    def chunks(self) -> Iterator[tuple[Events, Triggers]]:
        return self._stream(None)

    def decode_into(self, sink) -> Iterator[tuple[Events, Triggers]]:
        """Decode straight into ``sink``'s buffers; yield what still has to be appended.

        ``sink.reserve()`` gives ``(t, x, y, p)`` views of free space, each at least
        ``max_events_per_word + 1`` long; the kernel fills them in place and ``sink.commit(n, keep=k)``
        takes the first ``n``, keeping the ``k`` after them (the look-back, ``evproc.io._holdback``)
        at the front of the next ``reserve()`` (``evproc.store.StoreWriter`` is such a sink). This spares the copy
        from fresh per-batch arrays into the store's chunk buffers (0.23 of ~1 CPU-s in the
        decoding thread per 100 M events). Triggers, and what a second decode thread produced,
        are yielded as ``(Events, Triggers)`` for the caller to append in order."""
        return self._stream(sink)

    def _stream(self, sink) -> Iterator[tuple[Events, Triggers]]:
        chunk_bytes = self.settings.chunk_bytes
        skip = self.settings.on_corrupt == "skip"
        width = self.width or self.max_coordinate
        height = self.height or self.max_coordinate
        wb = self.word_bytes
        ev_cap = self._event_capacity(chunk_bytes)
        tr_cap = max(chunk_bytes // 64, 16)
        state = self._new_state()
        counters = _evt3_kernel.new_counters()
        hold = Holdback(sink, ev_cap, self.settings.reorder_window_us, 4 * (self.max_events_per_word + 1),
                        BATCH_EVENTS)
        # Two read buffers: while one is decoded a reader thread fills the other (readinto releases
        # the GIL), so a file that is not in the page cache streams from disk during the decode
        # instead of between decodes.
        bufs = [np.empty(chunk_bytes + wb, dtype=np.uint8) for _ in range(2)]
        carry = 0
        buf_offset = self.data_offset  # file offset of buf[0], B
        self._fh = self.path.open("rb")
        with self._fh as fh, ThreadPoolExecutor(max_workers=1, thread_name_prefix="evproc-decode") as pool, \
                ThreadPoolExecutor(max_workers=1, thread_name_prefix="evproc-read") as reader:
            fh.seek(buf_offset)
            if hasattr(os, "posix_fadvise"):
                os.posix_fadvise(fh.fileno(), 0, 0, os.POSIX_FADV_SEQUENTIAL)
            pending = reader.submit(fh.readinto, memoryview(bufs[0])[:chunk_bytes])
            k = 0
            while True:
                buf = bufs[k]
                got = pending.result()
                if not got:
                    break
                total = carry + got
                n_words = total // wb
                words = buf[: n_words * wb].view(f"<u{wb}")
                # The bytes after the last whole word start the next buffer; read on behind them.
                carry = total - n_words * wb
                nxt = bufs[1 - k]
                nxt[:carry] = buf[n_words * wb : total]
                pending = reader.submit(fh.readinto, memoryview(nxt)[carry : carry + chunk_bytes])
                pos = 0
                while pos < n_words:
                    ahead = self._decode_ahead(pool, words, pos, n_words, state, width, height, skip,
                                               ev_cap, tr_cap)
                    end = ahead[0] if ahead else n_words
                    while pos < end:
                        ev_t, ev_x, ev_y, ev_p = hold.views()
                        tr_t = np.empty(tr_cap, T_DTYPE)
                        tr_id = np.empty(tr_cap, P_DTYPE)
                        tr_value = np.empty(tr_cap, P_DTYPE)
                        counters[:] = _evt3_kernel.new_counters()
                        state[S_WINDOW_US] = hold.window(int(state[S_T_EMITTED]))
                        pos, n, m, err = self._kernel(
                            words[:end], pos, state, width, height, skip, ev_t, ev_x, ev_y, ev_p, tr_t, tr_id,
                            tr_value, counters
                        )
                        self._account(counters, buf_offset)
                        if err:
                            self._raise(err, words, pos, buf_offset, state, counters, width, height)
                        yield from hold.release(n, Triggers(tr_t[:m], tr_id[:m], tr_value[:m]),
                                                counters[C_REORDERED] > 0, int(state[S_T_EMITTED]))
                    if ahead:
                        # The first part ended in the state the second thread started from (or it did
                        # not, and the next part is decoded again from the true state).
                        pos, batches = self._join_ahead(ahead, state, words, buf_offset, width, height)
                        if batches is not None:
                            yield from hold.flush()
                            yield from hold.adopt(batches, int(state[S_T_EMITTED]))
                buf_offset += n_words * wb
                k = 1 - k
        yield from hold.flush()
        if carry:
            what = (
                f"truncated {self.label} data: {carry} trailing byte(s) at byte offset {buf_offset} "
                f"do not make a whole {8 * wb}-bit word"
            )
            if not skip:
                raise DecodeError(f"{self.path}: {what}")
            self.stats.skipped_words += 1
            self._note(what)

    def _raise(self, err, words, pos, buf_offset, state, counters, width, height) -> None:
        what = self._describe(int(err), int(words[pos]), state, counters, width, height)
        raise DecodeError(f"{self.path}: {what} at byte offset {buf_offset + pos * self.word_bytes}")

    def _beyond_window_text(self, counters: np.ndarray) -> str:
        """What ERR_BEYOND_WINDOW means, for the message."""
        return (f"time goes {int(counters[C_MAX_BACK_US])} us back behind the latest event, more than the "
                f"{self.settings.reorder_window_us} us look-back within which events are sorted into place "
                "(ReaderSettings.reorder_window_us)")

    def _decode_ahead(self, pool, words, pos, n_words, state, width, height, skip, ev_cap, tr_cap):
        """Start the second thread on the part after the next part of ``words`` from pos, if any.

        Returns ``(q, predicted_state, future)`` (decoding in the first thread must stop at ``q``)
        or None when the rest is too short to share or has no split point."""
        part = SPLIT_WORDS or (TWO_THREAD_WORDS if self.settings.decode_threads == 2 else 0)
        if part <= 0 or n_words - pos < 2 * part:
            return None
        q, guess = self._split_point(words[pos:], part, state)
        if q < 0:
            return None
        q += pos
        end = min(n_words, q + (q - pos))
        start_state = guess.copy()

        def second():
            # Batch-sized outputs, as in the first thread: allocations the heap reuses, not fresh
            # pages for every part.
            batches, events, pos, err = [], 0, q, 0
            counters = _evt3_kernel.new_counters()
            while pos < end and events < SPLIT_EVENTS and not err:
                out = (np.empty(ev_cap, T_DTYPE), np.empty(ev_cap, XY_DTYPE), np.empty(ev_cap, XY_DTYPE),
                       np.empty(ev_cap, P_DTYPE), np.empty(tr_cap, T_DTYPE), np.empty(tr_cap, P_DTYPE),
                       np.empty(tr_cap, P_DTYPE))
                counters[:] = _evt3_kernel.new_counters()
                pos, n, m, err = self._kernel(words[:end], pos, guess, width, height, skip, *out, counters)
                batches.append((Events(out[0][:n], out[1][:n], out[2][:n], out[3][:n]),
                                Triggers(out[4][:m], out[5][:m], out[6][:m]), counters.copy()))
                events += n
            return pos, err, batches, guess  # guess now holds the state at pos

        return q, start_state, pool.submit(second)

    def _join_ahead(self, ahead, state, words, buf_offset, width, height):
        """Accept the second thread's part if it started from the true state and needs no sorting
        against the first; ``(next_pos, batches)``, batches None where it is decoded again."""
        q, start_state, future = ahead
        next_pos, err, batches, end_state = future.result()
        # The second part started not knowing the latest time emitted before it (S_T_EMITTED): it
        # is taken only if it never went back, its first time not behind the first part's latest.
        same = np.array_equal(np.delete(start_state, _SHARED_SLOTS), np.delete(state, _SHARED_SLOTS))
        firsts = [b.t[0] for batch in batches for b in batch[:2] if len(b)]
        if (not same or any(c[C_REORDERED] for _, _, c in batches)
                or (firsts and min(firsts) < state[S_T_EMITTED])):
            return q, None
        for _, _, counters in batches:
            self._account(counters, buf_offset)
        latest = max(int(state[S_T_EMITTED]), int(end_state[S_T_EMITTED]))
        state[:] = end_state
        state[S_T_EMITTED] = latest
        if err:
            self._raise(err, words, next_pos, buf_offset, state, batches[-1][2], width, height)
        return next_pos, [(ev, tr) for ev, tr, _ in batches if len(ev) or len(tr)]

    def _account(self, counters: np.ndarray, buf_offset: int) -> None:
        skipped = int(counters[C_SKIPPED_WORDS])
        if skipped:
            self.stats.skipped_words += skipped
            first = buf_offset + int(counters[C_FIRST_SKIP]) * self.word_bytes
            self._note(f"skipped {skipped} corrupt {self.label} word(s), the first at byte offset {first}")
        self.stats.skipped_events += int(counters[C_DROPPED_EVENTS])
        self.stats.reordered_events += int(counters[C_REORDERED])
        self.stats.max_back_step_us = max(self.stats.max_back_step_us, int(counters[C_MAX_BACK_US]))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
