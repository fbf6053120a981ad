"""The simulator's ``visibility.csv`` (``t_s,visible_leds``): when the marker could be seen."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from evproc.errors import EvaluationError

_SEP = re.compile(r"[\s,;|]+")


def read_visibility(path: str | Path, *, min_visible: int) -> tuple[np.ndarray, np.ndarray]:
    """Times ``(V,)`` (s, camera clock) and whether >= ``min_visible`` LEDs (or the ring) were visible."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or [h.strip() for h in rows[0][:2]] != ["t_s", "visible_leds"]:
        raise EvaluationError(f"{path}: header must be 't_s,visible_leds'")
    t = np.empty(len(rows) - 1)
    n_vis = np.empty(len(rows) - 1, np.int64)
    for k, row in enumerate(rows[1:]):
        try:
            t[k] = float(row[0])
        except (ValueError, IndexError):
            raise EvaluationError(f"{path}: line {k + 2}: bad time {row[:1]!r}") from None
        # An unquoted id list spills into further columns; join them back.
        ids = [s for s in _SEP.split(" ".join(row[1:]).strip()) if s and s.lower() not in ("-", "none")]
        n_vis[k] = len(ids)
    return t, n_vis >= min_visible
