"""Decoders of the event payloads that ROS bags carry, except EVT 3.0 (``_evt3_kernel``).

- ``event_camera_msgs/EventPacket`` encoding ``libcaer_cmp`` (event_camera_codecs'
  ``libcaer_cmp_decoder.h``, what ros-event-camera's libcaer_driver records from DAVIS/DVXplorer
  cameras): 16-bit little-endian words, the type in bits 15..12:

      0x0 TIME_HIGH   bits 11..0 = time bits 23..12 (us after the packet's time_base)
      0x1 TIME_LOW    bits 11..0 = time bits 11..0
      0x2 ADDR_X      bits 10..0 x (the column of the events that follow)
      0x3 ADDR_Y      bits 10..0 y, bit 11 polarity          -> one event at (x, y)
      0x4 VECT_BASE_Y bits 10..0 y, bit 11 polarity          -> base row of the next VECT_8 words
      0x5 VECT_8      bits 7..0 valid mask                   -> events at base + i; base += 8

  Time restarts at 0 in every packet (``t = time_base + (TIME_HIGH << 12 | TIME_LOW)`` us, the
  codec's ``timeMult`` of 1000 ns), while x, the vector base row and its polarity carry over from
  packet to packet, as the codec keeps them. Other types are not written by the encoder:
  corruption (the codec ignores them). An event outside the message's geometry is an error here
  (the codec drops it silently), or skipped and counted with ``on_corrupt='skip'``.
- ``event_camera_msgs/EventPacket`` encoding ``mono``: 64-bit words, bit 63 polarity, bits 62..48 y,
  47..32 x, 31..0 dt; sensor time ``time_base + dt`` in ns (event_camera_msgs' README and
  ``mono_decoder.h``), stored as us (floor).
- ``dvs_msgs/EventArray`` and ``prophesee_event_msgs/EventArray``: arrays of ``{uint16 x, uint16 y,
  time ts, bool polarity}``, cut out of the serialised message by their fixed layout (13 packed
  bytes each in ROS 1; CDR alignment in ROS 2, see :func:`_cdr_event_fields`) instead of building
  one Python object per event; ts (ROS time) becomes us (floor of the ns).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE

CMP_X, CMP_BASE_Y, CMP_POL, CMP_HIGH, CMP_LOW = range(5)
"""Slots of the libcaer_cmp state vector (int64); CMP_HIGH and CMP_LOW restart with each packet."""
CMP_STATE_SIZE = 5
CMP_MAX_EVENTS = 8
"""Most events one libcaer_cmp word decodes to (VECT_8)."""
ERR_NONE, ERR_UNKNOWN_TYPE, ERR_X_OUTSIDE, ERR_Y_OUTSIDE = 0, 1, 3, 4
"""Error codes (the numbers of the EVT 3.0 kernel, so one describer reads both)."""
C_SKIPPED_WORDS, C_DROPPED_EVENTS, C_FIRST_SKIP = range(3)


def new_cmp_state() -> np.ndarray:
    """libcaer_cmp decoder state at the start of a topic: x = 0, base row 0, OFF (the codec's)."""
    return np.zeros(CMP_STATE_SIZE, dtype=np.int64)


@njit(cache=True, nogil=True)
def decode_libcaer_cmp(words, pos, state, time_base_us, width, height, skip, ev_t, ev_x, ev_y, ev_p, counters):
    """Decode ``words[pos:]`` of one libcaer_cmp packet until the words end or the output fills.

    Returns ``(next_pos, n_events, error)``; ``state`` is read at entry and written at exit (the
    caller zeroes CMP_HIGH/CMP_LOW at a packet's first word). Outputs hold ``CMP_MAX_EVENTS`` slack.
    """
    cap = ev_t.shape[0] - CMP_MAX_EVENTS
    x = state[CMP_X]
    base_y = state[CMP_BASE_Y]
    pol = state[CMP_POL]
    high = state[CMP_HIGH]
    low = state[CMP_LOW]
    n = 0
    err = ERR_NONE
    nw = words.shape[0]
    while pos < nw and n <= cap:
        w = np.int64(words[pos])
        kind = w >> 12
        if kind == 0x3:  # ADDR_Y: one event in column x
            y = w & 0x7FF
            if x < width and y < height:
                ev_t[n] = time_base_us + ((high << 12) | low)
                ev_x[n] = x
                ev_y[n] = y
                ev_p[n] = (w >> 11) & 1
                n += 1
            elif skip:
                counters[C_DROPPED_EVENTS] += 1
            else:
                err = ERR_X_OUTSIDE if x >= width else ERR_Y_OUTSIDE
                break
        elif kind == 0x2:  # ADDR_X
            x = w & 0x7FF
        elif kind == 0x1:  # TIME_LOW
            low = w & 0xFFF
        elif kind == 0x0:  # TIME_HIGH
            high = w & 0xFFF
        elif kind == 0x4:  # VECT_BASE_Y
            base_y = w & 0x7FF
            pol = (w >> 11) & 1
        elif kind == 0x5:  # VECT_8: rows base_y .. base_y + 7 of column x
            t = time_base_us + ((high << 12) | low)
            for b in range(8):
                if (w >> b) & 1:
                    if x < width and base_y + b < height:
                        ev_t[n] = t
                        ev_x[n] = x
                        ev_y[n] = base_y + b
                        ev_p[n] = pol
                        n += 1
                    elif skip:
                        counters[C_DROPPED_EVENTS] += 1
                    else:
                        err = ERR_X_OUTSIDE if x >= width else ERR_Y_OUTSIDE
                        break
            if err != ERR_NONE:
                break
            base_y += 8
        elif skip:
            counters[C_SKIPPED_WORDS] += 1
            if counters[C_FIRST_SKIP] < 0:
                counters[C_FIRST_SKIP] = pos
        else:
            err = ERR_UNKNOWN_TYPE
            break
        pos += 1
    state[CMP_X] = x
    state[CMP_BASE_Y] = base_y
    state[CMP_POL] = pol
    state[CMP_HIGH] = high
    state[CMP_LOW] = low
    return pos, n, err


def decode_mono(payload: np.ndarray, time_base_ns: int, big_endian: bool):
    """``(t_us, x, y, p)`` of a ``mono`` packet's bytes (a whole number of 8-byte words)."""
    words = payload.view(">u8" if big_endian else "<u8").astype(np.uint64, copy=False)
    t_ns = np.uint64(time_base_ns) + (words & np.uint64(0xFFFFFFFF))
    return ((t_ns // np.uint64(1000)).astype(T_DTYPE), ((words >> np.uint64(32)) & np.uint64(0xFFFF)).astype(XY_DTYPE),
            ((words >> np.uint64(48)) & np.uint64(0x7FFF)).astype(XY_DTYPE), (words >> np.uint64(63)).astype(P_DTYPE))


class ArrayLayoutError(ValueError):
    """A serialised EventArray is shorter than its own lengths say."""


def _u32(raw: bytes, offset: int) -> int:
    if offset + 4 > len(raw):
        raise ArrayLayoutError(f"message ends at byte {len(raw)}, inside a field at byte {offset}")
    return int.from_bytes(raw[offset : offset + 4], "little")


_ROS1_EVENT = np.dtype({"names": ["x", "y", "sec", "nsec", "p"], "formats": ["<u2", "<u2", "<u4", "<u4", "u1"],
                        "offsets": [0, 2, 4, 8, 12], "itemsize": 13})
_CDR_TAIL = np.dtype({"names": ["x", "y", "sec", "nsec", "p"], "formats": ["<u2", "<u2", "<u4", "<u4", "u1"],
                      "offsets": [0, 2, 6, 10, 14], "itemsize": 16})


def _cdr_event_fields(raw: bytes, start: int, n: int) -> dict[str, np.ndarray]:
    """The fields of n CDR-serialised events from byte ``start`` (4-aligned relative to the CDR origin).

    CDR aligns each field to its size relative to the origin (byte 4, after the encapsulation
    header). Event 0 sits at a 4-aligned offset: x +0, y +2, sec +4, nsec +8, polarity +12, 13
    bytes; event 1 then starts at +14 (x needs 2), where sec needs 2 bytes of padding, and every
    later event has the same 16-byte layout (x +0, y +2, sec +6, nsec +10, polarity +14)."""
    end = start + (0 if n == 0 else 13 if n == 1 else 14 + 16 * (n - 2) + 15)
    if end > len(raw):
        raise ArrayLayoutError(f"{n} events need {end} bytes, the message has {len(raw)}")
    head = np.frombuffer(raw, _ROS1_EVENT, count=min(n, 1), offset=start)
    # The last event has no padding after its polarity byte: read the tail from a copy one byte longer.
    tail = np.frombuffer(raw[start + 14 : end] + b"\0", _CDR_TAIL, count=max(n - 1, 0))
    return {name: np.concatenate([head[name], tail[name]]) for name in _ROS1_EVENT.names}


def parse_event_array(raw: bytes, ros_version: int):
    """``(stamp_ns, width, height, t_us, x, y, p)`` of a serialised dvs/prophesee EventArray."""
    if ros_version == 1:
        sec, nsec = _u32(raw, 4), _u32(raw, 8)
        pos = 16 + _u32(raw, 12)  # after seq, stamp and frame_id (uint32 length + bytes)
        height, width, n = _u32(raw, pos), _u32(raw, pos + 4), _u32(raw, pos + 8)
        pos += 12
        if pos + 13 * n > len(raw):
            raise ArrayLayoutError(f"{n} events need {pos + 13 * n} bytes, the message has {len(raw)}")
        ev = np.frombuffer(raw, _ROS1_EVENT, count=n, offset=pos)
    else:
        if raw[:2] != b"\x00\x01":
            raise ArrayLayoutError(f"CDR encapsulation {raw[:2].hex()} is not little-endian CDR (0001)")
        origin = 4
        sec = int.from_bytes(raw[origin : origin + 4], "little", signed=True)
        nsec = _u32(raw, origin + 4)
        rel = 12 + _u32(raw, origin + 8)  # frame_id: uint32 length (with its NUL) + bytes
        rel = (rel + 3) & ~3
        height, width, n = _u32(raw, origin + rel), _u32(raw, origin + rel + 4), _u32(raw, origin + rel + 8)
        ev = _cdr_event_fields(raw, origin + rel + 12, n)
    t_us = ev["sec"].astype(T_DTYPE) * 1_000_000 + (ev["nsec"] // 1000).astype(T_DTYPE)
    return (sec * 1_000_000_000 + nsec, width, height, t_us, ev["x"].astype(XY_DTYPE), ev["y"].astype(XY_DTYPE),
            (ev["p"] != 0).astype(P_DTYPE))
