"""A literal, slow libcaer_cmp decoder written from event_camera_codecs' ``libcaer_cmp_decoder.h``.

It shares no code with ``evproc.io.bag_codecs``; it exists only to check it. Packets are decoded
one after another; each 16-bit little-endian word has its type in bits 15..12:

    0 TIME_HIGH  bits 11..0 -> time high (us after the packet's time_base, bits 23..12)
    1 TIME_LOW   bits 11..0 -> time low
    2 ADDR_X     bits 10..0 -> current column
    3 ADDR_Y     bits 10..0 row, bit 11 polarity -> one event
    4 VECT_BASE_Y bits 10..0 base row, bit 11 polarity
    5 VECT_8     bits 7..0 valid -> events at base row + i, then base row += 8

Time restarts at 0 with each packet; column, base row and vector polarity carry over.
Conventions evproc chose (the codec differs): an event outside the geometry and any other word
type raise instead of being dropped or ignored.
"""

from __future__ import annotations

import struct


class Corrupt(Exception):
    pass


def decode(packets, width: int, height: int):
    """``packets``: iterable of (time_base_ns, bytes). Returns a list of (t_us, x, y, p)."""
    events = []
    column = 0
    base_row = 0
    vector_pol = 0
    for time_base_ns, payload in packets:
        high = 0
        low = 0
        for k in range(len(payload) // 2):
            (word,) = struct.unpack_from("<H", payload, 2 * k)
            typ = word >> 12
            now = time_base_ns // 1000 + high * 4096 + low
            if typ == 0:
                high = word & 0xFFF
            elif typ == 1:
                low = word & 0xFFF
            elif typ == 2:
                column = word & 0x7FF
            elif typ == 3:
                row = word & 0x7FF
                if column >= width or row >= height:
                    raise Corrupt(f"outside geometry at word {k}")
                events.append((now, column, row, (word >> 11) & 1))
            elif typ == 4:
                base_row = word & 0x7FF
                vector_pol = (word >> 11) & 1
            elif typ == 5:
                for i in range(8):
                    if word & (1 << i):
                        if column >= width or base_row + i >= height:
                            raise Corrupt(f"outside geometry at word {k}")
                        events.append((now, column, base_row + i, vector_pol))
                base_row += 8
            else:
                raise Corrupt(f"unknown type {typ} at word {k}")
    return events
