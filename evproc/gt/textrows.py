"""Numeric text tables (TUM, EuRoC, GNSS CSV) read with their file line numbers kept.

Blank lines and comment lines (``#``) are skipped wherever they are, as evo and numpy do; every
message about a row names its line in the file. Repeated times are a property of real files (the
TUM RGB-D benchmark's own ground truth has one, VIO estimates several): :func:`first_of_repeats`
keeps the first row of each time and counts the rest, as evo does; a time going backwards stays
an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError


@dataclass(frozen=True)
class Rows:
    """The data rows of a text table: ``line_no (N,)`` and the fields of each row."""

    line_no: np.ndarray
    """int64 1-based line number of each data row in the file."""
    fields: list[list[str]]
    """Fields of each row, split at commas and/or white space."""
    header: list[str]
    """Comment lines (without '#') seen before the first data row."""


def read_rows(path: Path, *, header_rows: int = 0) -> Rows:
    """Data rows of ``path``; the first ``header_rows`` non-comment lines are returned as header too."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise GroundTruthError(f"{path}: cannot read ({exc.strerror})") from None
    line_no, fields, header = [], [], []
    for k, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if not fields:
                header.append(s[1:].strip())
            continue
        if header_rows > 0:
            header.append(s)
            header_rows -= 1
            continue
        line_no.append(k)
        fields.append(s.replace(",", " ").split())
    return Rows(np.array(line_no, np.int64), fields, header)


def numeric(rows: Rows, path: Path, what: str, columns: range | tuple[int, ...], *, min_columns: int) -> np.ndarray:
    """float64 ``(N, len(columns))`` of the given columns; a short or non-numeric row is an error naming its line."""
    counts = np.array([len(f) for f in rows.fields], np.int64)
    short = np.flatnonzero(counts < min_columns)
    if short.size:
        i = int(short[0])
        raise GroundTruthError(f"{path}: line {rows.line_no[i]}: {counts[i]} columns, a {what} row needs "
                               f"at least {min_columns}")
    cols = list(columns)
    try:
        return np.array([[f[c] for c in cols] for f in rows.fields], np.float64).reshape(-1, len(cols))
    except ValueError:
        for i, f in enumerate(rows.fields):
            for c in cols:
                try:
                    float(f[c])
                except ValueError:
                    raise GroundTruthError(f"{path}: line {rows.line_no[i]}: column {c + 1} {f[c][:20]!r} "
                                           "is not a number") from None
        raise


def first_of_repeats(t: np.ndarray, line_no: np.ndarray, path: Path, *,
                     row: str = "line") -> tuple[np.ndarray, int]:
    """Mask keeping the first row of each repeated time ``t (N,)`` (float s or integer ns), and the count dropped.

    ``t`` must be non-decreasing in file order: a time earlier than the row before is an error
    that names both rows (``row`` says what a row is: a file's line, a bag's message).
    """
    if t.size and not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise GroundTruthError(f"{path}: {row} {line_no[i]}: time is not a finite number")
    d = np.diff(t)
    back = np.flatnonzero(d < 0)
    if back.size:
        i = int(back[0]) + 1
        raise GroundTruthError(f"{path}: {row} {line_no[i]}: time {t[i].item()!r} is earlier than "
                               f"{t[i - 1].item()!r} on {row} {line_no[i - 1]} (times must not decrease)")
    keep = np.ones(t.size, bool)
    keep[1:] = d > 0
    return keep, int(t.size - np.count_nonzero(keep))
