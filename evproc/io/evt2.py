"""Prophesee RAW EVT 2.0 reader (32-bit words, no vectors), streaming, chunk-size independent.

Word layouts (little-endian, type in bits 31..28), per the Prophesee "EVT 2.0 Format" page:
CD_OFF 0x0 / CD_ON 0x1 [t[5:0] @27..22, x @21..11, y @10..0]; EVT_TIME_HIGH 0x8 [t[33:6] @27..0];
EXT_TRIGGER 0xA [t[5:0] @27..22, id @12..8, value @0]; OTHERS 0xE and CONTINUED 0xF are skipped;
other types are undefined (corruption). ``t = (wraps << 34) | (time_high << 6) | t_low`` us: a
TIME_HIGH drop of at least half its 28-bit range is a wrap (every 4.77 h). Time may go back as in
EVT 3.0 (``evproc.io._evt3_kernel``): a TIME_HIGH more than the state's ``S_MAX_JUMP_US`` back is
corruption (DecodeError with the byte offset, or skipped and counted); an event or trigger behind
the latest one is kept and counted for the reader to sort, unless it is more than ``S_WINDOW_US``
behind. Events and triggers before the first TIME_HIGH have no time and are dropped (counted), as
in Metavision.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evproc.io._evt3_kernel import (C_DROPPED_EVENTS, C_MAX_BACK_US, S_MAX_JUMP_US, S_T_EMITTED, S_WINDOW_US,
                                    new_state, note_back, note_skip)
from evproc.io._raw_reader import RawWordReader

# State slots: wraps, time_high, have_time (then the shared S_T_EMITTED, S_WINDOW_US, S_MAX_JUMP_US).
_S_WRAPS, _S_HIGH, _S_HAVE_TIME = range(3)
_STATE_SIZE = 6
_HALF_HIGH = 1 << 27
_ERR_UNKNOWN_TYPE, _ERR_TIME_BACKWARDS, _ERR_OUTSIDE, _ERR_BEYOND_WINDOW = 1, 2, 3, 4


@njit(cache=True, nogil=True, inline="always")
def _behind(t, last_t, window, skip, counters, pos):
    """0: ``t`` is in order or kept behind (counted); 1: drop it (skip); 2: error, too far behind."""
    if t >= last_t:
        return 0
    back = last_t - t
    if back <= window:
        note_back(counters, 1, back)
        return 0
    if skip:
        counters[C_DROPPED_EVENTS] += 1
        return 1
    counters[C_MAX_BACK_US] = back  # for the message
    return 2


@njit(cache=True, nogil=True)
def decode_evt2_words(words, pos, state, width, height, skip, ev_t, ev_x, ev_y, ev_p, tr_t, tr_id, tr_value, counters):
    """Decode ``words[pos:]``; same contract as ``evproc.io._evt3_kernel.decode_words``."""
    ev_cap = ev_t.shape[0] - 1
    tr_cap = tr_t.shape[0]
    wraps = state[_S_WRAPS]
    high = state[_S_HIGH]
    last_t = state[S_T_EMITTED]
    window = state[S_WINDOW_US]
    max_jump = state[S_MAX_JUMP_US]
    have_time = state[_S_HAVE_TIME] != 0
    base_t = (wraps << 34) | (high << 6)
    n = 0
    m = 0
    err = 0
    nw = words.shape[0]
    while pos < nw and n <= ev_cap and m < tr_cap:
        w = np.int64(words[pos])
        kind = w >> 28
        if kind <= 1:  # CD_OFF / CD_ON
            if not have_time:
                counters[1] += 1
            else:
                t = base_t | ((w >> 22) & 0x3F)
                x = (w >> 11) & 0x7FF
                y = w & 0x7FF
                if x < width and y < height:
                    order = _behind(t, last_t, window, skip, counters, pos)
                    if order == 2:
                        err = _ERR_BEYOND_WINDOW
                        break
                    if order == 0:
                        ev_t[n] = t
                        ev_x[n] = x
                        ev_y[n] = y
                        ev_p[n] = kind
                        n += 1
                        last_t = max(last_t, t)
                elif not skip:
                    err = _ERR_OUTSIDE
                    break
                else:
                    counters[1] += 1
        elif kind == 0x8:
            new_high = w & 0xFFFFFFF
            if have_time and new_high < high:
                if high - new_high >= _HALF_HIGH:
                    wraps += 1
                    high = new_high
                elif (high - new_high) << 6 <= max_jump:
                    high = new_high
                elif skip:
                    note_skip(counters, pos)
                else:
                    err = _ERR_TIME_BACKWARDS
                    break
            else:
                high = new_high
                have_time = True
            base_t = (wraps << 34) | (high << 6)
        elif kind == 0xA:
            if not have_time:
                counters[1] += 1
            else:
                t = base_t | ((w >> 22) & 0x3F)
                order = _behind(t, last_t, window, skip, counters, pos)
                if order == 2:
                    err = _ERR_BEYOND_WINDOW
                    break
                if order == 0:
                    tr_t[m] = t
                    tr_id[m] = (w >> 8) & 0x1F
                    tr_value[m] = w & 1
                    m += 1
                    last_t = max(last_t, t)
        elif kind == 0xE or kind == 0xF:
            pass
        elif skip:
            note_skip(counters, pos)
        else:
            err = _ERR_UNKNOWN_TYPE
            break
        pos += 1
    state[_S_WRAPS] = wraps
    state[_S_HIGH] = high
    state[S_T_EMITTED] = last_t
    state[_S_HAVE_TIME] = have_time
    return pos, n, m, err


class Evt2Reader(RawWordReader):
    """Stream a Prophesee EVT 2.0 RAW file as ``(Events, Triggers)`` chunks."""

    format_name = "evt2"
    encoding = "evt2"
    label = "EVT 2.0"
    word_bytes = 4

    def _new_state(self) -> np.ndarray:
        return new_state(_STATE_SIZE, window_us=self.settings.reorder_window_us,
                         max_jump_us=self.settings.max_time_jump_us)

    def _kernel(self, *args):
        return decode_evt2_words(*args)

    def _describe(self, err: int, word: int, state: np.ndarray, counters: np.ndarray, width: int,
                  height: int) -> str:
        kind = word >> 28
        if err == _ERR_UNKNOWN_TYPE:
            return f"undefined EVT 2.0 word type 0x{kind:X} (word 0x{word:08X})"
        if err == _ERR_TIME_BACKWARDS:
            back = (int(state[_S_HIGH]) - (word & 0xFFFFFFF)) << 6
            return (f"time jumps {back} us back (EVT_TIME_HIGH word 0x{word:08X}), more than the "
                    f"{self.settings.max_time_jump_us} us a camera's clock can step back")
        if err == _ERR_BEYOND_WINDOW:
            return self._beyond_window_text(counters)
        x, y = (word >> 11) & 0x7FF, word & 0x7FF
        return f"event x={x}, y={y} outside {self._geometry_text(width, height)}"
