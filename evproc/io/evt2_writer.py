"""Streaming Prophesee EVT 2.0 writer (layouts in ``evproc.io.evt2``).

The stream starts with an EVT_TIME_HIGH and has one wherever ``t >> 6`` changes; across gaps longer
than 2**32 us extra TIME_HIGH words keep each 34-bit wrap visible as a drop of at least half the
TIME_HIGH range (how decoders count wraps).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evproc.events import Events, Triggers
from evproc.io._raw_writer import RawWriter

_HIGH_STEP = 1 << 26
"""Largest TIME_HIGH advance between consecutive TIME_HIGH words, in units of 64 us."""


@njit(cache=True, nogil=True)
def _emit_high(t_us, cur_high, out, n):
    """TIME_HIGH words taking the decoder from absolute ``cur_high`` (-1: none) to ``t_us >> 6``."""
    target = t_us >> 6
    if cur_high == target:
        return n, cur_high
    if cur_high < 0:
        cur_high = 0
        out[n] = 0x80000000
        n += 1
    while target - cur_high > _HIGH_STEP:
        cur_high = (cur_high // _HIGH_STEP + 1) * _HIGH_STEP
        out[n] = 0x80000000 | (cur_high & 0xFFFFFFF)
        n += 1
    if target != cur_high:
        out[n] = 0x80000000 | (target & 0xFFFFFFF)
        n += 1
    return n, target


@njit(cache=True, nogil=True)
def _encode(t, x, y, p, tr_t, tr_id, tr_value, state, out):
    """Encode sorted events and triggers (triggers first at equal t); ``state`` = [absolute time high]."""
    n = 0
    i = 0
    j = 0
    cur_high = state[0]
    while i < t.shape[0] or j < tr_t.shape[0]:
        if j < tr_t.shape[0] and (i >= t.shape[0] or tr_t[j] <= t[i]):
            n, cur_high = _emit_high(tr_t[j], cur_high, out, n)
            out[n] = 0xA0000000 | ((tr_t[j] & 0x3F) << 22) | (np.int64(tr_id[j]) << 8) | np.int64(tr_value[j])
            n += 1
            j += 1
        else:
            n, cur_high = _emit_high(t[i], cur_high, out, n)
            out[n] = (np.int64(p[i]) << 28) | ((t[i] & 0x3F) << 22) | (np.int64(x[i]) << 11) | np.int64(y[i])
            n += 1
            i += 1
    state[0] = cur_high
    return n


class Evt2Writer(RawWriter):
    """Write events (and external triggers) as a Prophesee EVT 2.0 RAW file (same use as Evt3Writer)."""

    max_trigger_id = 31

    def __init__(self, path, *, width: int, height: int, header: dict[str, str] | None = None) -> None:
        super().__init__(path, width=width, height=height, header=header)
        self._state = np.array([-1], dtype=np.int64)

    def _format_entries(self) -> dict[str, str]:
        return {
            "evt": "2.0",
            "format": f"EVT2;height={self.height};width={self.width}",
            "geometry": f"{self.width}x{self.height}",
        }

    def _encode(self, events: Events, triggers: Triggers) -> np.ndarray:
        cur = max(int(self._state[0]) << 6, 0)
        t_end = max(int(events.t[-1]) if len(events) else 0, int(triggers.t[-1]) if len(triggers) else 0)
        bound = 2 * (len(events) + len(triggers)) + (max(t_end - cur, 0) >> 32) + 4
        out = np.empty(bound, dtype="<u4")
        n = _encode(events.t, events.x, events.y, events.p, triggers.t, triggers.id, triggers.value, self._state, out)
        return out[:n]
