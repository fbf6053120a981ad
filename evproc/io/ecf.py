"""Prophesee's ECF event codec (HDF5 filter 0x8ECF), decoded without the plugin, one chunk at a time.

Written from the codec's open-source description (prophesee-ai/hdf5_ecf, ``ecf_codec.cpp``): each
HDF5 chunk of ``/CD/events`` is one ECF buffer of at most 65 535 events, which decodes to that many
``EventCD {uint16 x, uint16 y, int16 p, int64 t}`` records (16 bytes, the dataset's own type):

    uint32  header: n_events << 2 | ys_xs_ps_packed << 1 | xs_ps_packed
    uint64  t0, then bytes b = (dt << 4 | count):
              dt != 15: t += dt; the next ``count`` events get t (count 15: a uint16 follows)
              dt == 15: a time jump, 4 bits per byte (low nibble first) while the high nibble is 15
    then either
      ys_xs_ps_packed: per 4 events three uint32 holding four 24-bit values (y << 12 | x << 1 | p)
    or ys as uint16 runs (y << 5 | count; count 31: a uint16 count follows), and then either
      xs_ps_packed: per 4 events three uint16 holding four 12-bit values (x << 1 | p)
      or xs as uint16 (x << 5 | mask: bit 4 - j set -> one more event at x + j + 1), then
         ps as uint8 runs (p << 7 | count; count 127: a uint16 count follows)

All words are little-endian. Unlike the C++ decoder, this one checks every read against the
buffer's end and every run against the event count (a corrupt chunk is an error, not a read past
the buffer); the packed and masked layouts may decode up to 5 events past the count, as the
encoder's do: they are dropped.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ECF_FILTER_ID = 0x8ECF
"""HDF5 filter id of Prophesee's ECF event codec."""
MAX_EVENTS = 65535
"""Most events in one ECF buffer (the codec's kMaxBufferSize)."""
SLACK = 5
"""Decoded values the packed/masked layouts may write past the event count."""
ERR_NONE, ERR_TRUNCATED, ERR_TOO_MANY, ERR_RUN = range(4)


@njit(cache=True, nogil=True, inline="always")
def _u16(buf, pos):
    return np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8)


@njit(cache=True, nogil=True, inline="always")
def _u32(buf, pos):
    return _u16(buf, pos) | (_u16(buf, pos + 2) << 16)


@njit(cache=True, nogil=True)
def decode_chunk(buf):
    """Decode one ECF buffer (uint8, shape (B,)).

    Returns ``(t, x, y, p, n, error, byte_offset)``: the arrays hold ``n`` events (and slack);
    ``error`` is ERR_NONE or the first problem, found at ``byte_offset``."""
    size = buf.shape[0]
    n = 0
    if size < 12:
        return (np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8),
                0, ERR_TRUNCATED, size)
    header = _u32(buf, 0)
    n = header >> 2
    all_packed = (header >> 1) & 1
    xp_packed = header & 1
    if n > MAX_EVENTS:
        return (np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8),
                0, ERR_TOO_MANY, 0)
    t = np.empty(n + SLACK, np.int64)
    x = np.zeros(n + SLACK, np.uint16)
    y = np.zeros(n + SLACK, np.uint16)
    p = np.zeros(n + SLACK, np.uint8)
    t0 = _u32(buf, 4) | (_u32(buf, 8) << 32)
    pos = 12
    # -- time stamps
    cur = t0
    i = 0
    while i < n:
        if pos >= size:
            return t, x, y, p, 0, ERR_TRUNCATED, pos
        v = np.int64(buf[pos])
        dt = v >> 4
        c = v & 0xF
        if dt != 0xF:
            cur += dt
            if c == 0xF:
                if pos + 2 >= size:
                    return t, x, y, p, 0, ERR_TRUNCATED, pos
                c = _u16(buf, pos + 1)
                pos += 2
            if i + c > n:
                return t, x, y, p, 0, ERR_RUN, pos
            for j in range(c):
                t[i + j] = cur
            i += c
            pos += 1
        else:
            jump = np.int64(0)
            shift = 0
            while dt == 0xF:
                if shift > 60:
                    return t, x, y, p, 0, ERR_RUN, pos
                jump |= c << shift
                shift += 4
                pos += 1
                if pos >= size:
                    return t, x, y, p, 0, ERR_TRUNCATED, pos
                v = np.int64(buf[pos])
                dt = v >> 4
                c = v & 0xF
            cur += jump
    if all_packed:
        # -- y, x and p: four 24-bit values in three uint32 per group of 4 events
        for i in range(0, n, 4):
            if pos + 12 > size:
                return t, x, y, p, 0, ERR_TRUNCATED, pos
            w0, w1, w2 = _u32(buf, pos), _u32(buf, pos + 4), _u32(buf, pos + 8)
            pos += 12
            vs = (w0 >> 8, (w0 & 0xFF) | ((w1 >> 16) << 8), (w1 & 0xFFFF) | ((w2 >> 24) << 16), w2 & 0xFFFFFF)
            for j in range(4):
                y[i + j] = (vs[j] >> 12) & 0x7FF
                x[i + j] = (vs[j] >> 1) & 0x7FF
                p[i + j] = vs[j] & 1
        return t, x, y, p, n, ERR_NONE, pos
    # -- y runs
    i = 0
    while i < n:
        if pos + 2 > size:
            return t, x, y, p, 0, ERR_TRUNCATED, pos
        v = _u16(buf, pos)
        yy = v >> 5
        c = v & 0x1F
        if c == 0x1F:
            if pos + 4 > size:
                return t, x, y, p, 0, ERR_TRUNCATED, pos
            c = _u16(buf, pos + 2)
            pos += 2
        if i + c > n:
            return t, x, y, p, 0, ERR_RUN, pos
        for j in range(c):
            y[i + j] = yy
        i += c
        pos += 2
    if xp_packed:
        # -- x and p: four 12-bit values in three uint16 per group of 4 events
        for i in range(0, n, 4):
            if pos + 6 > size:
                return t, x, y, p, 0, ERR_TRUNCATED, pos
            w0, w1, w2 = _u16(buf, pos), _u16(buf, pos + 2), _u16(buf, pos + 4)
            pos += 6
            vs = (w0 >> 4, (w0 & 0xF) | ((w1 >> 8) << 4), (w1 & 0xFF) | ((w2 >> 12) << 8), w2 & 0xFFF)
            for j in range(4):
                x[i + j] = vs[j] >> 1
                p[i + j] = vs[j] & 1
        return t, x, y, p, n, ERR_NONE, pos
    # -- x with a mask of up to 5 following columns
    i = 0
    while i < n:
        if pos + 2 > size:
            return t, x, y, p, 0, ERR_TRUNCATED, pos
        v = _u16(buf, pos)
        xx = v >> 5
        x[i] = xx
        i += 1
        for j in range(5):
            if (v >> (4 - j)) & 1:
                x[i] = xx + j + 1
                i += 1
        pos += 2
    # -- p runs
    i = 0
    while i < n:
        if pos >= size:
            return t, x, y, p, 0, ERR_TRUNCATED, pos
        v = np.int64(buf[pos])
        pp = v >> 7
        c = v & 0x7F
        if c == 0x7F:
            if pos + 2 >= size:
                return t, x, y, p, 0, ERR_TRUNCATED, pos
            c = _u16(buf, pos + 1)
            pos += 2
        if i + c > n:
            return t, x, y, p, 0, ERR_RUN, pos
        for j in range(c):
            p[i + j] = pp
        i += c
        pos += 1
    return t, x, y, p, n, ERR_NONE, pos


def describe(err: int) -> str:
    """What an error code of :func:`decode_chunk` means."""
    return {ERR_TRUNCATED: "ends inside its data (truncated chunk)",
            ERR_TOO_MANY: f"says it holds more than {MAX_EVENTS} events",
            ERR_RUN: "has a run longer than its event count"}.get(err, f"error {err}")
