"""Literal, slow decoders of Prophesee EVT 2.0 words and DAT records, written from the formats'
descriptions word by word, plus evproc's documented time policy, written out as plainly: they share
no code with ``evproc.io`` and exist only to check it.

The policy (docs/formats.md, "Time"): times are what the file says; a time word (or DAT record)
more than ``max_jump_us`` behind is corruption; an event or trigger behind the latest one emitted
is kept if it is at most ``window_us`` behind (counted as reordered), else it is refused (or
dropped with ``skip``); the output is then sorted by time, stably (file order among equal times).
"""

from __future__ import annotations

import struct

WINDOW_US = 1000
MAX_JUMP_US = 1_000_000


class Corrupt(Exception):
    def __init__(self, byte_offset: int, why: str) -> None:
        super().__init__(f"{why} at byte offset {byte_offset}")
        self.byte_offset = byte_offset


class _Policy:
    """The running latest time, and what is behind it."""

    def __init__(self, skip: bool, window_us: int) -> None:
        self.skip, self.window_us = skip, window_us
        self.latest = -1
        self.reordered = 0
        self.max_back_us = 0
        self.dropped = 0

    def admit(self, t: int, offset: int) -> bool:
        """Whether an event/trigger at ``t`` is kept (Corrupt if too far behind, unless skip)."""
        if t < self.latest - self.window_us:
            if not self.skip:
                raise Corrupt(offset, f"{self.latest - t} us behind")
            self.dropped += 1
            return False
        if t < self.latest:
            self.reordered += 1
            self.max_back_us = max(self.max_back_us, self.latest - t)
        self.latest = max(self.latest, t)
        return True


def _sorted(rows):
    return sorted(rows, key=lambda r: r[0])  # Python's sort is stable


def evt2_decode(payload: bytes, width: int = 1280, height: int = 720, skip: bool = False,
                window_us: int = WINDOW_US, max_jump_us: int = MAX_JUMP_US):
    """EVT 2.0: 32-bit LE words, type = bits 31..28. CD_OFF 0 / CD_ON 1: t low 6 bits at 27..22,
    x at 21..11, y at 10..0; TIME_HIGH 8: bits 27..0 are t bits 33..6 (a drop of at least half the
    range is a wrap); EXT_TRIGGER 0xA: t low at 27..22, id at 12..8, value at bit 0; 0xE/0xF ignored.

    Returns (events, triggers, skipped_words, dropped, reordered, max_back_us)."""
    events, triggers, skipped, dropped = [], [], 0, 0
    policy = _Policy(skip, window_us)
    th = None
    wraps = 0
    for k in range(len(payload) // 4):
        (w,) = struct.unpack_from("<I", payload, 4 * k)
        typ = w >> 28
        if typ == 8:
            v = w & 0x0FFFFFFF
            if th is not None and v < th:
                if th - v >= 1 << 27:
                    wraps += 1
                elif (th - v) * 64 > max_jump_us:
                    if not skip:
                        raise Corrupt(4 * k, "time jumps back")
                    skipped += 1
                    continue
            th = v
        elif typ in (0, 1, 0xA):
            if th is None:
                dropped += 1
                continue
            t = wraps * 2**34 + th * 64 + ((w >> 22) & 63)
            if typ == 0xA:
                if policy.admit(t, 4 * k):
                    triggers.append((t, (w >> 8) & 31, w & 1))
                continue
            x, y = (w >> 11) & 2047, w & 2047
            if x >= width or y >= height:
                if not skip:
                    raise Corrupt(4 * k, "outside the geometry")
                dropped += 1
                continue
            if policy.admit(t, 4 * k):
                events.append((t, x, y, typ))
        elif typ in (0xE, 0xF):
            pass
        elif skip:
            skipped += 1
        else:
            raise Corrupt(4 * k, f"undefined type {typ:#x}")
    return (_sorted(events), _sorted(triggers), skipped, dropped + policy.dropped, policy.reordered,
            policy.max_back_us)


def dat_decode(payload: bytes, width: int, height: int, skip: bool = False, window_us: int = WINDOW_US,
               max_jump_us: int = MAX_JUMP_US):
    """DAT (the ``EventDatReader`` layout): records of uint32 t, uint32 data with x = bits 13..0,
    y = 27..14, p = 31..28, after the header and the type/size bytes. t is unwrapped: a drop of at
    least 2**31 from the last kept record is the 32-bit counter wrapping (71.6 min).

    Returns (events, skipped_records, dropped, reordered, max_back_us)."""
    events, skipped, dropped = [], 0, 0
    policy = _Policy(skip, window_us)
    wraps = 0
    prev = 0
    for k in range(len(payload) // 8):
        t32, data = struct.unpack_from("<II", payload, 8 * k)
        w = wraps + 1 if prev - t32 >= 2**31 else wraps
        t = w * 2**32 + t32
        x, y, p = data & 0x3FFF, (data >> 14) & 0x3FFF, data >> 28
        if t < policy.latest - max_jump_us:
            if not skip:
                raise Corrupt(8 * k, "time jumps back")
            skipped += 1
            continue
        if t < policy.latest - window_us:
            policy.admit(t, 8 * k)  # refuses, or counts it dropped
            continue
        if p > 1:
            if not skip:
                raise Corrupt(8 * k, f"polarity {p}")
            skipped += 1
            continue
        if x >= width or y >= height:
            if not skip:
                raise Corrupt(8 * k, "outside the geometry")
            dropped += 1
            continue
        policy.admit(t, 8 * k)
        events.append((t, x, y, p))
        wraps, prev = w, t32
    if len(payload) % 8 and not skip:
        raise Corrupt(len(payload) - len(payload) % 8, "truncated")
    return _sorted(events), skipped, dropped + policy.dropped, policy.reordered, policy.max_back_us
