"""Prophesee DAT (Event2d, ``% Version 2``) reader, streaming, chunk-size independent.

Layout: ``% key value`` header lines (``% Version 2``, ``% Width``, ``% Height``, ``% Date``, no
``% end``), then one byte event type and one byte event size (8), then 8-byte little-endian records:
uint32 ``t`` us, uint32 ``data`` with ``x = data[13:0]``, ``y = data[27:14]``, ``p = data[31:28]``.
``t`` wraps every 2**32 us (71.6 min): a drop of at least 2**31 counts a wrap. A record behind the
latest one is kept and counted for the reader to sort into place (as in ``evproc.io.evt2``), unless
it is more than the state's ``S_WINDOW_US`` behind (or, more than ``S_MAX_JUMP_US``: a clock no camera
has, corruption). A polarity other than 0/1 is corruption. DAT carries no triggers.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evproc.errors import DecodeError
from evproc.io._evt3_kernel import (C_MAX_BACK_US, S_MAX_JUMP_US, S_T_EMITTED, S_WINDOW_US, new_state, note_back,
                                    note_skip)
from evproc.io._raw_reader import RawWordReader
from evproc.io.raw_header import parse_header

EVENT_SIZE_BYTES = 8
"""Bytes per Event2d record, B."""

_S_WRAPS, _S_LAST_T32 = range(2)  # then the shared S_T_EMITTED, S_WINDOW_US, S_MAX_JUMP_US
_STATE_SIZE = 5
_ERR_TIME_BACKWARDS, _ERR_OUTSIDE, _ERR_POLARITY, _ERR_BEYOND_WINDOW = 1, 2, 3, 4


@njit(cache=True, nogil=True)
def decode_dat_records(words, pos, state, width, height, skip, ev_t, ev_x, ev_y, ev_p, tr_t, tr_id, tr_value, counters):
    """Decode ``words[pos:]`` (uint64 records); same contract as ``evproc.io._evt3_kernel.decode_words``."""
    ev_cap = ev_t.shape[0] - 1
    wraps = state[_S_WRAPS]
    last_t32 = state[_S_LAST_T32]
    last_t = state[S_T_EMITTED]
    window = state[S_WINDOW_US]
    max_jump = state[S_MAX_JUMP_US]
    n = 0
    err = 0
    nw = words.shape[0]
    while pos < nw and n <= ev_cap:
        w = words[pos]
        t32 = np.int64(w & np.uint64(0xFFFFFFFF))
        data = np.int64(w >> np.uint64(32))
        x = data & 0x3FFF
        y = (data >> 14) & 0x3FFF
        p = (data >> 28) & 0xF
        w_wraps = wraps + 1 if last_t32 - t32 >= (1 << 31) else wraps
        t = (w_wraps << 32) | t32
        code = 0
        if t < last_t - max_jump:
            code = _ERR_TIME_BACKWARDS
        elif t < last_t - window:
            code = _ERR_BEYOND_WINDOW
            if not skip:
                counters[C_MAX_BACK_US] = last_t - t  # for the message
        elif p > 1:
            code = _ERR_POLARITY
        elif x >= width or y >= height:
            code = _ERR_OUTSIDE
        if code == 0:
            if t < last_t:
                note_back(counters, 1, last_t - t)
            ev_t[n] = t
            ev_x[n] = x
            ev_y[n] = y
            ev_p[n] = p
            n += 1
            wraps = w_wraps
            last_t32 = t32
            last_t = max(last_t, t)
        elif not skip:
            err = code
            break
        elif code == _ERR_OUTSIDE or code == _ERR_BEYOND_WINDOW:
            counters[1] += 1
        else:
            note_skip(counters, pos)
        pos += 1
    state[_S_WRAPS] = wraps
    state[_S_LAST_T32] = last_t32
    state[S_T_EMITTED] = last_t
    return pos, n, 0, err


class DatReader(RawWordReader):
    """Stream a Prophesee DAT (Event2d) file as ``(Events, Triggers)`` chunks (no triggers)."""

    format_name = "dat"
    encoding = None
    label = "DAT Event2d"
    word_bytes = EVENT_SIZE_BYTES
    supports_triggers = False
    max_coordinate = 1 << 14

    def __init__(self, path, settings=None) -> None:
        super().__init__(path, settings)
        with self.path.open("rb") as fh:
            fh.seek(self._raw.data_offset)
            type_size = fh.read(2)
        if len(type_size) < 2:
            raise DecodeError(
                f"{self.path}: DAT header ends without the event type/size bytes at byte offset {self._raw.data_offset}"
            )
        if type_size[1] != EVENT_SIZE_BYTES:
            raise DecodeError(
                f"{self.path}: DAT event size {type_size[1]} B (byte offset {self._raw.data_offset + 1}), "
                f"only {EVENT_SIZE_BYTES}-byte Event2d records are supported"
            )

    @classmethod
    def sniff(cls, path, head: bytes) -> bool:
        header = parse_header(head)
        if not header.entries or header.encoding is not None:
            return False
        type_size = head[header.data_offset : header.data_offset + 2]
        return len(type_size) == 2 and type_size[1] == EVENT_SIZE_BYTES and "Version" in header.entries

    @property
    def data_offset(self) -> int:
        return self._raw.data_offset + 2

    def _new_state(self) -> np.ndarray:
        return new_state(_STATE_SIZE, window_us=self.settings.reorder_window_us,
                         max_jump_us=self.settings.max_time_jump_us)

    def _kernel(self, *args):
        return decode_dat_records(*args)

    def _describe(self, err: int, word: int, state: np.ndarray, counters: np.ndarray, width: int,
                  height: int) -> str:
        t32, data = word & 0xFFFFFFFF, word >> 32
        if err == _ERR_TIME_BACKWARDS:
            return (f"time jumps back (record t={t32} us after t={int(state[S_T_EMITTED])} us), more than the "
                    f"{self.settings.max_time_jump_us} us a camera's clock can step back")
        if err == _ERR_BEYOND_WINDOW:
            return self._beyond_window_text(counters)
        if err == _ERR_POLARITY:
            return f"record polarity {(data >> 28) & 0xF} is not 0 or 1"
        x, y = data & 0x3FFF, (data >> 14) & 0x3FFF
        return f"event x={x}, y={y} outside {self._geometry_text(width, height)}"
