"""The compiled EVT 3.0 word loop (numba), resumable, with every piece of decoder state carried.

Decoding follows the Prophesee "EVT 3.0 Format" documentation. Choices where a decoder has to
decide (documented in ``evproc.io.evt3``):
- Time is ``(wraps << 24) | (time_high << 12) | time_low``. TIME_LOW is combined with the CURRENT
  TIME_HIGH. A TIME_HIGH that advances sets TIME_LOW to 0 (the new 4096 us period starts at its
  beginning: the sensor emits TIME_HIGH when bit 12 of its counter ticks, and Metavision does the
  same); a repeated, equal TIME_HIGH changes nothing.
- A TIME_HIGH lower than the current one by >= 2048 (half the 12-bit range) is a 24-bit wrap.
  A smaller drop, or a TIME_LOW below the current one, is time going back, which the format
  allows (real Gen4.1 cameras write TIME_LOW 0x32B then 0x320 before any event): only a drop of
  more than ``S_MAX_JUMP_US`` (no camera does that) is corruption. Events emitted at a time below
  the latest event's (``S_T_EMITTED``) are kept and counted (``C_REORDERED``, ``C_MAX_BACK_US``)
  for the reader to sort into place; one more than ``S_WINDOW_US`` back cannot be placed
  (ERR_BEYOND_WINDOW, or dropped with skip). Both are settled once per time word, not per event:
  the events since the last time word all have its time.
- Nothing has a time before the first TIME_HIGH (Metavision waits for one too): events and
  triggers before it are dropped and counted; so are events before the first EVT_ADDR_Y and
  vector words before the first VECT_BASE_X.
- VECT_12/VECT_8 advance the vector base x by 12/8 whether or not their bits are set.
- OTHERS (0xE), CONTINUED_4 (0x7) and CONTINUED_12 (0xF) words (IMU and other extensions) are
  skipped; types 0x1, 0x9, 0xB, 0xC, 0xD are not defined and are corruption.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Slots of the carried state vector (int64). The last three are shared by every RAW kernel: the
# latest emitted event or trigger time (-1: none yet) and the reader's two time limits, us.
S_WRAPS, S_HIGH, S_LOW, S_Y, S_BASE_X, S_POL, S_HAVE_TIME, S_HAVE_Y, S_HAVE_BASE = range(9)
S_T_EMITTED, S_WINDOW_US, S_MAX_JUMP_US = -3, -2, -1
STATE_SIZE = 12

# Counter slots: words skipped as corrupt, events dropped, first skipped word index in this call;
# events (and triggers) emitted behind the latest time and the largest such step back, us (every
# RAW kernel fills them).
C_SKIPPED_WORDS, C_DROPPED_EVENTS, C_FIRST_SKIP, C_REORDERED, C_MAX_BACK_US = range(5)
N_COUNTERS = 5

ERR_NONE, ERR_UNKNOWN_TYPE, ERR_TIME_BACKWARDS, ERR_X_OUTSIDE, ERR_Y_OUTSIDE, ERR_BEYOND_WINDOW = range(6)

VECTOR_MAX_EVENTS = 12
"""Most events one word can produce (VECT_12)."""


def new_state(size: int = STATE_SIZE, *, window_us: int, max_jump_us: int) -> np.ndarray:
    """The state of any RAW kernel at the start of a stream (nothing decoded yet), ``size`` slots."""
    state = np.zeros(size, dtype=np.int64)
    state[S_T_EMITTED] = -1
    state[S_WINDOW_US] = window_us
    state[S_MAX_JUMP_US] = max_jump_us
    return state


def new_counters() -> np.ndarray:
    """Per-call counters as every RAW kernel expects them at entry."""
    counters = np.zeros(N_COUNTERS, dtype=np.int64)
    counters[C_FIRST_SKIP] = -1
    return counters


@njit(cache=True, nogil=True, inline="always")
def note_back(counters, n_back, back_us):
    """Count ``n_back`` events emitted ``back_us`` behind the latest time."""
    counters[C_REORDERED] += n_back
    if back_us > counters[C_MAX_BACK_US]:
        counters[C_MAX_BACK_US] = back_us


@njit(cache=True, nogil=True)
def _time_step(t_old, t_new, behind, t_emitted, nm_mark, nm, ev_t, n, tr_t, m, window, counters):
    """Where time steps back, or moves while behind the latest emitted time: settle what was
    emitted at ``t_old`` and decide where ``t_new`` stands. Returns ``(t_emitted, nm_mark,
    behind, time_ok)``. Not behind, the latest is simply the last event or trigger written (they
    are in order), so the forward path keeps no count at all; behind, the events and triggers
    since the last time word (``nm - nm_mark``) are counted as sorted into place."""
    if behind:
        if nm != nm_mark:
            note_back(counters, nm - nm_mark, t_emitted - t_old)
    else:
        if n > 0 and ev_t[n - 1] > t_emitted:
            t_emitted = ev_t[n - 1]
        if m > 0 and tr_t[m - 1] > t_emitted:
            t_emitted = tr_t[m - 1]
    behind = t_new < t_emitted
    return t_emitted, nm, behind, (not behind) or t_new >= t_emitted - window


@njit(cache=True, nogil=True, inline="always")
def note_skip(counters, pos):
    """Count one skipped word/record at ``pos``, remembering the first one (every RAW decoder)."""
    counters[C_SKIPPED_WORDS] += 1
    if counters[C_FIRST_SKIP] < 0:
        counters[C_FIRST_SKIP] = pos


@njit(cache=True, nogil=True, inline="always")
def _put_event(ev_t, ev_x, ev_y, ev_p, n, t, x, y, pol):
    """Write one event at slot ``n`` (inside the geometry, checked by the caller); returns n + 1."""
    i = np.uint64(n)  # unsigned: no negative-index wraparound select on the stores
    ev_t[i] = t
    ev_x[i] = x
    ev_y[i] = y
    ev_p[i] = pol
    return n + 1


@njit(cache=True, nogil=True)
def _put_vector(ev_t, ev_x, ev_y, ev_p, n, t, y, pol, base, mask):
    """Write the events of one vector word whose pixels all lie inside the geometry; returns the new n.

    Branch-free, constant trip counts (unrolled): t, y, p are the same for the whole word, so all
    12 slots are filled (VECT_8 has bits 8-11 clear); only x is compacted to the valid bits, and
    slots past the last valid one are overwritten by the next word. Each column gets its own loop:
    interleaved, the stores could not be merged into SIMD stores (the three arrays might alias),
    and the word loop took 12 % more time. Unsigned indices spare numba's negative-index
    wraparound select on every store (~20 % faster)."""
    for b in range(VECTOR_MAX_EVENTS):
        ev_t[np.uint64(n + b)] = t
    for b in range(VECTOR_MAX_EVENTS):
        ev_y[np.uint64(n + b)] = y
    for b in range(VECTOR_MAX_EVENTS):
        ev_p[np.uint64(n + b)] = pol
    for b in range(VECTOR_MAX_EVENTS):
        ev_x[np.uint64(n)] = base + b
        n += (mask >> b) & 1
    return n


@njit(cache=True, nogil=True)
def _vector_checked(mask, span, base, y, pol, t, ready, time_ok, width, height, skip, ev_t, ev_x, ev_y, ev_p, n,
                    counters):
    """The vector path with checks: no time/row/base yet (drop), time too far behind the latest
    (``time_ok`` false), or pixels outside the geometry."""
    for b in range(span):
        if not (mask >> b) & 1:
            continue
        if not ready:
            counters[C_DROPPED_EVENTS] += 1
        elif not time_ok:
            if not skip:
                return n, ERR_BEYOND_WINDOW
            counters[C_DROPPED_EVENTS] += 1
        elif base + b < width and y < height:
            ev_t[n] = t
            ev_x[n] = base + b
            ev_y[n] = y
            ev_p[n] = pol
            n += 1
        elif skip:
            counters[C_DROPPED_EVENTS] += 1
        else:
            return n, ERR_Y_OUTSIDE if y >= height else ERR_X_OUTSIDE
    return n, ERR_NONE


@njit(cache=True, nogil=True)
def decode_words(words, pos, state, width, height, skip, ev_t, ev_x, ev_y, ev_p, tr_t, tr_id, tr_value, counters):
    """Decode ``words[pos:]`` into the output arrays until the words end or an output fills up.

    Returns ``(next_pos, n_events, n_triggers, error)``; ``error`` is ``ERR_NONE`` or, unless
    ``skip``, the first corruption met, at word ``next_pos`` (where decoding stopped).
    ``state`` is read at entry and written back at exit, so calls can resume anywhere.
    """
    ev_cap = ev_t.shape[0] - VECTOR_MAX_EVENTS
    tr_cap = tr_t.shape[0]
    # The policy's limits are read from ``state`` only where time steps back (rare): as locals
    # they cost the vector loops registers.
    t_emitted = state[S_T_EMITTED]  # up to date only while behind, or after _time_step
    nm_mark = 0  # behind: n + m at the last time word (what came since lies behind)
    wraps = state[S_WRAPS]
    high = state[S_HIGH]
    low = state[S_LOW]
    y = state[S_Y]
    base = state[S_BASE_X]
    pol = state[S_POL]
    have_time = state[S_HAVE_TIME] != 0
    have_y = state[S_HAVE_Y] != 0
    have_base = state[S_HAVE_BASE] != 0
    t = (wraps << 24) | (high << 12) | low
    # An event at t more than the window behind the latest could not be sorted into place: such
    # a time sends every event word to the checked paths (row_ok false), which refuse or drop it.
    behind = t < t_emitted  # events now would lie behind the latest: counted where time moves on
    time_ok = t >= t_emitted - state[S_WINDOW_US]
    time_usable = have_time and time_ok  # events may be given the current time
    row_ok = time_usable and have_y and y < height
    n = 0
    m = 0
    err = ERR_NONE
    nw = words.shape[0]
    while pos < nw and n <= ev_cap:
        w = np.int64(words[np.uint64(pos)])
        kind = w >> 12
        if kind == 0x4:  # VECT_12 first: the bulk of a busy stream
            mask = w & 0xFFF
            if row_ok and have_base and base + 12 <= width:
                n = _put_vector(ev_t, ev_x, ev_y, ev_p, n, t, y, pol, base, mask)
            elif mask != 0:
                n, err = _vector_checked(mask, 12, base, y, pol, t, have_time and have_y and have_base, time_ok,
                                         width, height, skip, ev_t, ev_x, ev_y, ev_p, n, counters)
                if err != ERR_NONE:
                    break
            base += 12
        elif kind == 0x5:  # VECT_8
            mask = w & 0xFF
            if row_ok and have_base and base + 8 <= width:
                n = _put_vector(ev_t, ev_x, ev_y, ev_p, n, t, y, pol, base, mask)
            elif mask != 0:
                n, err = _vector_checked(mask, 8, base, y, pol, t, have_time and have_y and have_base, time_ok,
                                         width, height, skip, ev_t, ev_x, ev_y, ev_p, n, counters)
                if err != ERR_NONE:
                    break
            base += 8
        elif kind == 0x2:  # EVT_ADDR_X: one event
            x = w & 0x7FF
            if row_ok and x < width:
                n = _put_event(ev_t, ev_x, ev_y, ev_p, n, t, x, y, (w >> 11) & 1)
            elif not (have_time and have_y) or skip:
                counters[C_DROPPED_EVENTS] += 1
            else:
                err = ERR_BEYOND_WINDOW if not time_ok else ERR_Y_OUTSIDE if y >= height else ERR_X_OUTSIDE
                break
        elif kind == 0x0:  # EVT_ADDR_Y (bit 11: system type, not needed)
            y = w & 0x7FF
            have_y = True
            row_ok = time_usable and y < height
            # Scattered events come as EVT_ADDR_Y, EVT_ADDR_X pairs: 96 % of the words of a
            # thesis-like recording (2.0 words per event). The run of row and column words that
            # follows is decoded here, in a loop of its own (as vectors after VECT_BASE_X): 13 %
            # less time on such a stream, 2 % on the LED file. Whatever is not a plain in-geometry
            # row or column word ends the run and goes through the switch.
            while row_ok and pos + 1 < nw and n <= ev_cap:
                w2 = np.int64(words[np.uint64(pos + 1)])
                k2 = w2 >> 12
                if k2 == 0x2:
                    x = w2 & 0x7FF
                    if x >= width:
                        break
                    n = _put_event(ev_t, ev_x, ev_y, ev_p, n, t, x, y, (w2 >> 11) & 1)
                elif k2 == 0x0:
                    y2 = w2 & 0x7FF
                    if y2 >= height:
                        break
                    y = y2
                else:
                    break
                pos += 1
        elif kind == 0x3:  # VECT_BASE_X, then the run of vector words that follows it
            base = w & 0x7FF
            pol = (w >> 11) & 1
            have_base = True
            # The vector words of a row follow their VECT_BASE_X: decoding the run here, in a loop
            # of its own, gives the branch predictor a site that sees only vector words (the word
            # loop took 9 % less time); anything else ends the run and goes through the switch.
            while row_ok and pos + 1 < nw and n <= ev_cap:
                w2 = np.int64(words[np.uint64(pos + 1)])
                k2 = w2 >> 12
                span = 12 - 4 * (k2 & 1)  # VECT_12 (0x4) or VECT_8 (0x5)
                if (k2 >> 1) != 2 or base + span > width:
                    break
                n = _put_vector(ev_t, ev_x, ev_y, ev_p, n, t, y, pol, base, w2 & (0xFFF >> (4 * (k2 & 1))))
                base += span
                pos += 1
        elif kind == 0x6:  # EVT_TIME_LOW
            if have_time:
                new_low = w & 0xFFF
                t_new = (wraps << 24) | (high << 12) | new_low
                if new_low < low or behind:
                    t_emitted, nm_mark, behind, time_ok = _time_step(
                        t, t_new, behind, t_emitted, nm_mark, n + m, ev_t, n, tr_t, m, state[S_WINDOW_US], counters)
                    time_usable = time_ok
                    row_ok = have_y and y < height and time_ok
                low = new_low
                t = t_new
        elif kind == 0x8:  # EVT_TIME_HIGH
            new_high = w & 0xFFF
            t_old = t
            if not have_time:
                high = new_high
                low = 0
                have_time = True
                time_usable = time_ok
                row_ok = have_y and y < height and time_ok
            elif new_high > high:
                high = new_high
                low = 0
            elif new_high < high:
                if high - new_high >= 2048:
                    wraps += 1
                    high = new_high
                    low = 0
                elif ((high - new_high) << 12) + low > state[S_MAX_JUMP_US]:
                    if not skip:
                        err = ERR_TIME_BACKWARDS
                        break
                    note_skip(counters, pos)
                else:
                    high = new_high
                    low = 0
            t = (wraps << 24) | (high << 12) | low
            if t < t_old or behind:
                t_emitted, nm_mark, behind, time_ok = _time_step(
                    t_old, t, behind, t_emitted, nm_mark, n + m, ev_t, n, tr_t, m, state[S_WINDOW_US], counters)
                time_usable = time_ok
                row_ok = have_y and y < height and time_ok
        elif kind == 0xA:  # EXT_TRIGGER
            if m == tr_cap:
                break  # the trigger output is full: stop before this word
            if have_time and not time_ok and not skip:
                err = ERR_BEYOND_WINDOW
                break
            if have_time and time_ok:
                tr_t[m] = t
                tr_id[m] = (w >> 8) & 0xF
                tr_value[m] = w & 1
                m += 1
            else:
                counters[C_DROPPED_EVENTS] += 1
        elif kind == 0x7 or kind == 0xE or kind == 0xF:  # CONTINUED_4, OTHERS, CONTINUED_12
            pass
        elif skip:
            note_skip(counters, pos)
        else:
            err = ERR_UNKNOWN_TYPE
            break
        pos += 1
    t_emitted = _time_step(t, t, behind, t_emitted, nm_mark, n + m, ev_t, n, tr_t, m, 0, counters)[0]
    if err == ERR_BEYOND_WINDOW:
        counters[C_MAX_BACK_US] = t_emitted - t
    state[S_T_EMITTED] = t_emitted
    state[S_WRAPS] = wraps
    state[S_HIGH] = high
    state[S_LOW] = low
    state[S_Y] = y
    state[S_BASE_X] = base
    state[S_POL] = pol
    state[S_HAVE_TIME] = have_time
    state[S_HAVE_Y] = have_y
    state[S_HAVE_BASE] = have_base
    return pos, n, m, err


@njit(cache=True, nogil=True)
def split_point(words, start, state):
    """A word index ``q >= start`` where a second thread can start decoding, and the state there.

    ``q`` follows a TIME_HIGH that advances time (or wraps), so TIME_LOW is 0 there whatever came
    before; the 24-bit wrap count and TIME_HIGH come from a scan of the TIME_HIGH words alone, and
    the row and vector base from a backward scan to the last EVT_ADDR_Y and VECT_BASE_X. Returns
    ``(q, state_at_q)``, or ``(-1, state)`` if no such word exists. This is a prediction: the
    caller proves it by comparing with the state that decoding ``words[:q]`` really ends in.
    """
    guess = state.copy()
    wraps = state[S_WRAPS]
    high = state[S_HIGH]
    have_time = state[S_HAVE_TIME] != 0
    nw = words.shape[0]
    q = -1
    for i in range(nw):
        w = np.int64(words[i])
        if w >> 12 != 0x8:
            continue
        new_high = w & 0xFFF
        advances = (not have_time) or new_high > high or high - new_high >= 2048
        if have_time and new_high < high and high - new_high >= 2048:
            wraps += 1
        if advances:
            high = new_high
            have_time = True
            if i >= start:
                q = i + 1
                break
        # An equal TIME_HIGH changes nothing; a small drop is corruption, which the real decode
        # of the first part meets (and reports or skips) before the prediction is checked.
    if q < 0 or q >= nw:
        return -1, guess
    guess[S_T_EMITTED] = -1  # unknown at q: the join compares what the second part emits instead
    guess[S_WRAPS] = wraps
    guess[S_HIGH] = high
    guess[S_LOW] = 0
    guess[S_HAVE_TIME] = 1
    found_y = False
    found_base = False
    advance = 0
    for i in range(q - 1, -1, -1):
        w = np.int64(words[i])
        kind = w >> 12
        if kind == 0x0 and not found_y:
            guess[S_Y] = w & 0x7FF
            guess[S_HAVE_Y] = 1
            found_y = True
        elif not found_base:
            if kind == 0x4:
                advance += 12
            elif kind == 0x5:
                advance += 8
            elif kind == 0x3:
                guess[S_BASE_X] = (w & 0x7FF) + advance
                guess[S_POL] = (w >> 11) & 1
                guess[S_HAVE_BASE] = 1
                found_base = True
        if found_y and found_base:
            break
    if not found_base:
        guess[S_BASE_X] = state[S_BASE_X] + advance
    return q, guess
