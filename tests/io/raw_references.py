"""Literal, slow decoders of Prophesee DAT records, written from the format's description (the
``EventDatReader`` layout: uint32 t, uint32 data with x = bits 13..0, y = 27..14, p = 31..28), record
by record. They share no code with ``evproc.io``; they give the events in file order with the times
the file states, and ``sorted_as_evproc`` applies evproc's documented time policy on top."""

from __future__ import annotations

import struct


def dat_decode(payload: bytes, width: int, height: int):
    """Records of a DAT payload (after the type/size bytes) as (t, x, y, p), file order.

    t is unwrapped: a drop of at least 2**31 is the 32-bit counter wrapping (71.6 min)."""
    out = []
    wraps = 0
    prev = None
    for k in range(len(payload) // 8):
        t32, data = struct.unpack_from("<II", payload, 8 * k)
        if prev is not None and prev - t32 >= 2**31:
            wraps += 1
        prev = t32
        x, y, p = data & 0x3FFF, (data >> 14) & 0x3FFF, data >> 28
        if x >= width or y >= height or p > 1:
            raise ValueError(f"record at byte offset {8 * k} outside {width}x{height} or p={p}")
        out.append((wraps * 2**32 + t32, x, y, p))
    return out


def sorted_as_evproc(events):
    """evproc's time policy on a literal decode: every event kept, a stable sort by time (Python's
    sort is stable, so events of one time keep their file order)."""
    return sorted(events, key=lambda e: e[0])
