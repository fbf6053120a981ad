"""Streaming Prophesee EVT 3.0 writer (for the simulator and tests).

Word layouts (16-bit little-endian, type in the top 4 bits), as in the Prophesee "EVT 3.0 Format"
documentation: EVT_ADDR_Y 0x0 [y:11], EVT_ADDR_X 0x2 [p:1 @11, x:11], VECT_BASE_X 0x3 [p:1 @11, x:11],
VECT_12 0x4 [valid:12], VECT_8 0x5 [valid:8], EVT_TIME_LOW 0x6 [t[11:0]], EVT_TIME_HIGH 0x8 [t[23:12]],
EXT_TRIGGER 0xA [id:4 @8, value:1 @0].

What the encoder guarantees, so that any spec-following decoder gets the exact times back:
- Every TIME_HIGH is followed by a TIME_LOW (as the sensor does), so decoders that keep the old
  TIME_LOW after a TIME_HIGH and decoders that reset it agree.
- The stream starts with TIME_HIGH 0, and between consecutive TIME_HIGH words the time advances by
  at most 2**22 us (extra TIME_HIGH words are inserted across long gaps): each 24-bit wrap then shows
  up as a drop of at least 3072 in TIME_HIGH, which is how decoders count wraps, and absolute times
  (including times beyond 16.78 s before the first event) survive.
- Within one timestamp, events are reordered by (y, p, x) so that x-runs become VECT_BASE_X +
  VECT_12/VECT_8 words; a run of n events takes vectors only when that is no longer than n ADDR_X
  words. Times, coordinates and polarities are kept exactly; only the order within a timestamp changes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evproc.errors import OutputError
from evproc.events import Events, Triggers
from evproc.io._raw_writer import RawWriter

_HIGH_STEP = 1024
"""Largest TIME_HIGH advance between consecutive TIME_HIGH words, in units of 4096 us."""
_KEY_T_LIMIT_US = 1 << 40
"""Timestamps the in-timestamp sort key can hold (12.7 days), us."""


@njit(cache=True, nogil=True)
def _emit_time(t_us, cur_t_us, out, n):
    """Words that move the decoder's time from ``cur_t_us`` (-1: none yet) to ``t_us``."""
    if t_us == cur_t_us:
        return n
    new_high = False
    if cur_t_us < 0:
        out[n] = 0x8000  # TIME_HIGH 0 establishes time at wrap 0
        n += 1
        hc = 0
        new_high = True
    else:
        hc = cur_t_us >> 12
    ht = t_us >> 12
    while ht - hc > _HIGH_STEP:
        hc = (hc // _HIGH_STEP + 1) * _HIGH_STEP
        out[n] = 0x8000 | (hc & 0xFFF)
        n += 1
        new_high = True
    if ht != hc:
        out[n] = 0x8000 | (ht & 0xFFF)
        n += 1
        new_high = True
    if new_high or (t_us & 0xFFF) != (cur_t_us & 0xFFF):
        out[n] = 0x6000 | (t_us & 0xFFF)
        n += 1
    return n


@njit(cache=True, nogil=True)
def _encode(t, x, y, p, tr_t, tr_id, tr_value, state, out):
    """Encode sorted events and triggers (triggers first at equal t) into ``out``; returns the word count.

    ``state`` = [time the decoder holds (-1 none), y the decoder holds (-1 none)], updated in place.
    """
    n = 0
    i = 0
    j = 0
    ne = t.shape[0]
    nt = tr_t.shape[0]
    cur_t = state[0]
    cur_y = state[1]
    while i < ne or j < nt:
        if j < nt and (i >= ne or tr_t[j] <= t[i]):
            n = _emit_time(tr_t[j], cur_t, out, n)
            cur_t = tr_t[j]
            out[n] = 0xA000 | (np.int64(tr_id[j]) << 8) | np.int64(tr_value[j])
            n += 1
            j += 1
            continue
        ti = t[i]
        yi = np.int64(y[i])
        pi = np.int64(p[i])
        # A run: same (t, y, p), strictly increasing x with steps <= 12, so that the 12-wide
        # vector blocks from the run's first x are all non-empty.
        k = i + 1
        while k < ne and t[k] == ti and y[k] == y[i] and p[k] == p[i] and x[k] > x[k - 1] and x[k] - x[k - 1] <= 12:
            k += 1
        n = _emit_time(ti, cur_t, out, n)
        cur_t = ti
        if yi != cur_y:
            out[n] = yi
            n += 1
            cur_y = yi
        base = np.int64(x[i])
        n_blocks = (np.int64(x[k - 1]) - base) // 12 + 1
        if k - i >= 2 and n_blocks + 1 <= k - i:
            out[n] = 0x3000 | (pi << 11) | base
            n += 1
            e = i
            for b in range(n_blocks):
                lo = base + 12 * b
                mask = 0
                while e < k and np.int64(x[e]) < lo + 12:
                    mask |= 1 << (np.int64(x[e]) - lo)
                    e += 1
                if b == n_blocks - 1 and mask < 256:
                    out[n] = 0x5000 | mask
                else:
                    out[n] = 0x4000 | mask
                n += 1
        else:
            for e in range(i, k):
                out[n] = 0x2000 | (pi << 11) | np.int64(x[e])
                n += 1
        i = k
    state[0] = cur_t
    state[1] = cur_y
    return n


def _sort_within_timestamps(events: Events) -> Events:
    """Reorder events of equal t by (y, p, x); t is already non-decreasing."""
    if len(events) < 2:
        return events
    if int(events.t[-1]) >= _KEY_T_LIMIT_US:
        raise OutputError(f"event t up to {int(events.t[-1])} us exceeds the {_KEY_T_LIMIT_US} us the writer supports")
    key = (
        (events.t << 23)
        | (events.y.astype(np.int64) << 12)
        | (events.p.astype(np.int64) << 11)
        | events.x.astype(np.int64)
    )
    if bool(np.all(key[1:] >= key[:-1])):
        return events
    return events.take(np.argsort(key, kind="stable"))


class Evt3Writer(RawWriter):
    """Write events (and external triggers) as a Prophesee EVT 3.0 RAW file.

    Use as ``with Evt3Writer(path, width=..., height=..., header=...) as w: w.write(events, triggers)``;
    ``write`` may be called repeatedly with non-decreasing ``t``.
    """

    max_trigger_id = 15

    def __init__(self, path, *, width: int, height: int, header: dict[str, str] | None = None) -> None:
        super().__init__(path, width=width, height=height, header=header)
        self._state = np.array([-1, -1], dtype=np.int64)

    def _format_entries(self) -> dict[str, str]:
        return {
            "evt": "3.0",
            "format": f"EVT3;height={self.height};width={self.width}",
            "geometry": f"{self.width}x{self.height}",
        }

    def _prepare(self, events: Events) -> Events:
        return _sort_within_timestamps(events)

    def _encode(self, events: Events, triggers: Triggers) -> np.ndarray:
        cur_t = max(int(self._state[0]), 0)
        t_end = max(int(events.t[-1]) if len(events) else 0, int(triggers.t[-1]) if len(triggers) else 0)
        bound = 4 * len(events) + 3 * len(triggers) + ((max(t_end - cur_t, 0) >> 22) + 8)
        out = np.empty(bound, dtype="<u2")
        n = _encode(
            events.t, events.x, events.y, events.p, triggers.t, triggers.id, triggers.value, self._state, out
        )
        return out[:n]
