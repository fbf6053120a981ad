"""NMEA 0183 sentences found anywhere in a byte stream, vectorized.

Receivers that share one port between NMEA and binary protocols (u-blox UBX, RTCM 3) put a
``$GNGGA`` right after a binary frame, in the middle of a "line"; logs mix CR, LF and CRLF and
may be NUL-padded. So a sentence is not looked for at line starts but at every ``$``:

    '$' address ',' body '*' h h

where the address is 3-8 upper-case letters or digits (``GNGGA``, ``PUBX``), the body holds no
control byte (< 0x20), DEL, ``$`` or ``*``, and ``hh`` are two hex digits equal to the XOR of
every byte strictly between ``$`` and ``*`` (NMEA 0183 sec. 5.3.1; both nibbles, either case).
Nothing is assumed about what follows the checksum. Bytes above 0x7F are allowed in the body (the
checksum decides); a ``$`` that is not followed by an address is binary, not a sentence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_DOLLAR, _STAR, _COMMA = 36, 42, 44
_ADDRESS_MIN, _ADDRESS_MAX = 3, 8
_LINE_BYTES = (0, 10, 13)
"""NUL padding and line ends: not counted as skipped bytes."""


@dataclass(frozen=True)
class Sentences:
    """Sentence candidates of one buffer, shapes ``(K,)``, in byte order."""

    start: np.ndarray
    """int64 offset of each candidate's ``$``."""
    star: np.ndarray
    """int64 offset where the body ends (the ``*`` when there is one)."""
    end: np.ndarray
    """int64 offset one past the candidate (past ``*hh`` when the checksum is there)."""
    valid: np.ndarray
    """bool: the checksum is present and right."""
    skipped_bytes: int
    """Bytes outside every candidate, less NUL and line ends (binary frames, comment lines)."""


def _hex_value(c: np.ndarray) -> np.ndarray:
    """Value of hex digit bytes (either case), -1 for any other byte."""
    c = c.astype(np.int16)
    low = c | 32  # fold upper-case letters to lower case; digits are unchanged by bit 5
    return np.where((c >= 48) & (c <= 57), c - 48, np.where((low >= 97) & (low <= 102), low - 87, -1))


def find_sentences(buf: np.ndarray, *, max_sentence_bytes: int) -> Sentences:
    """Every NMEA sentence candidate in ``buf`` (uint8, ``(N,)``); see the module docstring.

    A candidate whose body runs past ``max_sentence_bytes`` without a terminator has no
    checksum (invalid); the bound lets callers cut a stream into blocks at a ``$`` and get the
    same answer as for the whole stream.
    """
    n = buf.size
    if n == 0:
        empty = np.zeros(0, np.int64)
        return Sentences(empty, empty, empty, np.zeros(0, bool), 0)
    dollars = np.flatnonzero(buf == _DOLLAR)
    # Address: the first byte after '$' that is not [A-Z0-9] must be ',' at distance 3-8.
    win = dollars[:, None] + np.arange(1, _ADDRESS_MAX + 2)
    w = np.where(win < n, buf[np.minimum(win, n - 1)], 0)
    alnum = ((w >= 48) & (w <= 57)) | ((w >= 65) & (w <= 90))
    first_other = np.argmin(alnum, axis=1)  # one column more than the longest address: never all True
    addr_ok = (first_other >= _ADDRESS_MIN) & (w[np.arange(w.shape[0]), first_other] == _COMMA)
    start = dollars[addr_ok]

    # Body end: the first control byte, DEL, '$' or '*' after the '$' (or the length bound).
    stops = np.append(np.flatnonzero((buf < 32) | (buf == 127) | (buf == _DOLLAR) | (buf == _STAR)), n)
    star = np.minimum(stops[np.searchsorted(stops, start, side="right")], start + max_sentence_bytes)
    hi = _hex_value(buf[np.minimum(star + 1, n - 1)])
    lo = _hex_value(buf[np.minimum(star + 2, n - 1)])
    has_cs = (star + 2 < n) & (buf[np.minimum(star, n - 1)] == _STAR) & (hi >= 0) & (lo >= 0)
    # XOR of the bytes strictly between '$' and '*' as a difference of prefix XORs.
    acc = np.bitwise_xor.accumulate(buf)
    xor = acc[np.maximum(star - 1, 0)] ^ acc[start]
    valid = has_cs & (xor.astype(np.int16) == hi * 16 + lo)
    end = np.where(has_cs, star + 3, star)

    # Candidates never overlap (a body stops at the next '$') and hold no NUL, CR or LF (they stop a body;
    # the two digits after '*' are hex), so what lies outside them is a difference of counts.
    line_bytes = np.count_nonzero((buf == _LINE_BYTES[0]) | (buf == _LINE_BYTES[1]) | (buf == _LINE_BYTES[2]))
    skipped = int(n - np.sum(end - start) - line_bytes)
    return Sentences(start.astype(np.int64), star.astype(np.int64), end.astype(np.int64), valid, skipped)


def sentence_text(buf: np.ndarray, s: Sentences) -> tuple[np.ndarray, np.ndarray]:
    """Bytes and offsets ``(K + 1,)`` of the valid sentences, ``$`` to ``hh`` with ``*`` as ``,``.

    The ``*`` becomes a field separator so that the checksum is a field of its own; bytes above
    0x7F become ``?`` so the result is valid ASCII for string kernels.
    """
    start, star, end = s.start[s.valid], s.star[s.valid], s.end[s.valid]
    lengths = end - start
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    idx = np.repeat(start - offsets[:-1], lengths) + np.arange(offsets[-1])
    text = buf[idx]
    text[offsets[:-1] + (star - start)] = _COMMA
    text[text > 127] = ord("?")
    return text, offsets
