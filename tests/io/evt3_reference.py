"""A literal, slow EVT 3.0 decoder written from the Prophesee "EVT 3.0 Format" page, word by word.

It shares no code with ``evproc.io._evt3_kernel``; it exists only to check it. Each 16-bit
little-endian word has its type in bits 15..12:

    0x0 EVT_ADDR_Y    bits 10..0 y, bit 11 system type
    0x2 EVT_ADDR_X    bits 10..0 x, bit 11 polarity      -> one event at (x, y, p, time)
    0x3 VECT_BASE_X   bits 10..0 x, bit 11 polarity      -> base for following vectors
    0x4 VECT_12       bits 11..0 valid mask             -> events at base + i for set bits; base += 12
    0x5 VECT_8        bits 7..0 valid mask              -> same, base += 8
    0x6 EVT_TIME_LOW  bits 11..0 = time bits 11..0
    0x7 CONTINUED_4, 0xE OTHERS, 0xF CONTINUED_12: extensions, ignored
    0x8 EVT_TIME_HIGH bits 11..0 = time bits 23..12
    0xA EXT_TRIGGER   bits 11..8 channel id, bit 0 value

Conventions (the same decisions ``evproc.io.evt3`` documents): time needs a first TIME_HIGH; a
higher TIME_HIGH restarts TIME_LOW at 0; a TIME_HIGH drop of at least 2048 is a 24-bit wrap; a
TIME_LOW may go back, and so may a TIME_HIGH, restarting TIME_LOW at 0, unless it jumps more than
``max_jump_us`` back (corruption); events need a row (EVT_ADDR_Y) and vectors a base. Then evproc's
time policy, as in ``raw_references``: an event or trigger more than ``window_us`` behind the latest
is refused (dropped with skip), the rest is kept and the output sorted by time, stably.
"""

from __future__ import annotations

import struct

from raw_references import MAX_JUMP_US, WINDOW_US, Corrupt, _Policy, _sorted


def decode(payload: bytes, width: int = 2048, height: int = 2048, skip: bool = False):
    """Decode a payload (no header). Returns (events, triggers, skipped_words, dropped_events).

    events: list of (t, x, y, p); triggers: list of (t, id, value). Raises Corrupt unless ``skip``.
    """
    return decode_with_stats(payload, width, height, skip)[:4]


def decode_with_stats(payload: bytes, width: int = 2048, height: int = 2048, skip: bool = False,
                      window_us: int = WINDOW_US, max_jump_us: int = MAX_JUMP_US):
    """``decode``, plus the events/triggers sorted into place and the largest step back, us."""
    events: list[tuple[int, int, int, int]] = []
    triggers: list[tuple[int, int, int]] = []
    skipped = 0
    dropped = 0
    time_known = False
    loops = 0
    th = 0
    tl = 0
    row = None
    vbase = None
    vpol = 0
    policy = _Policy(skip, window_us)

    def now() -> int:
        return loops * 16777216 + th * 4096 + tl

    def emit(x: int, p: int, offset: int) -> None:
        nonlocal dropped
        if not time_known or row is None:
            dropped += 1
            return
        if now() < policy.latest - window_us:
            policy.admit(now(), offset)  # refuses, or counts it dropped
            return
        if x >= width or row >= height:
            if skip:
                dropped += 1
                return
            raise Corrupt(offset, "outside geometry")
        policy.admit(now(), offset)
        events.append((now(), x, row, p))

    n_words = len(payload) // 2
    for k in range(n_words):
        offset = 2 * k
        (word,) = struct.unpack_from("<H", payload, offset)
        typ = word >> 12
        body = word & 0x0FFF
        if typ == 0x0:
            row = body & 0x7FF
        elif typ == 0x2:
            emit(body & 0x7FF, body >> 11, offset)
        elif typ == 0x3:
            vbase = body & 0x7FF
            vpol = body >> 11
        elif typ in (0x4, 0x5):
            nbits = 12 if typ == 0x4 else 8
            if vbase is None:
                dropped += bin(body & ((1 << nbits) - 1)).count("1")
                continue
            for i in range(nbits):
                if body & (1 << i):
                    if vbase is None or not time_known or row is None:
                        dropped += 1
                    else:
                        emit(vbase + i, vpol, offset)
            vbase += nbits
        elif typ == 0x6:
            if time_known:
                tl = body
        elif typ == 0x8:
            if not time_known:
                time_known = True
                th, tl = body, 0
            elif body > th:
                th, tl = body, 0
            elif body < th:
                if th - body >= 2048:
                    loops += 1
                    th, tl = body, 0
                elif (th - body) * 4096 + tl <= max_jump_us:
                    th, tl = body, 0
                elif not skip:
                    raise Corrupt(offset, "time jumps back")
                else:
                    skipped += 1
        elif typ == 0xA:
            if time_known:
                if policy.admit(now(), offset):
                    triggers.append((now(), (body >> 8) & 0xF, body & 1))
            else:
                dropped += 1
        elif typ in (0x7, 0xE, 0xF):
            pass
        else:
            if not skip:
                raise Corrupt(offset, f"unknown type {typ:#x}")
            skipped += 1
    if len(payload) % 2:
        if not skip:
            raise Corrupt(len(payload) - 1, "truncated")
        skipped += 1
    return (_sorted(events), _sorted(triggers), skipped, dropped + policy.dropped, policy.reordered,
            policy.max_back_us)
