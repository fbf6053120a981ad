"""What every pipeline shares: the output-window grid, per-window event slicing, result tables.

A pipeline processes one chunk of events as a sequence of output windows
``[t0_k, t0_k + window_us)`` with ``t0_k = t0_us + k * step_us``. Each window is processed on its
own, with times relative to its own start and padded to a bucket chosen from its own event count,
so a window's result does not depend on which chunk it was computed in (byte-identical outputs
whatever the chunking).

Tables are ``dict[str, np.ndarray]``; pose columns are prefixed ``pose__``, blob (detection)
columns ``blob__``. :data:`POSE_COLUMNS` follows the poses.parquet contract.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from evproc.errors import PipelineError
from evproc.events import Events

POSE_COLUMNS: dict[str, np.dtype] = {
    "t_us": np.dtype(np.int64), "window_t0_us": np.dtype(np.int64), "window_t1_us": np.dtype(np.int64),
    "x_m": np.dtype(np.float64), "y_m": np.dtype(np.float64), "z_m": np.dtype(np.float64),
    "distance_m": np.dtype(np.float64),
    "qx": np.dtype(np.float64), "qy": np.dtype(np.float64), "qz": np.dtype(np.float64), "qw": np.dtype(np.float64),
    "roll_rad": np.dtype(np.float64), "pitch_rad": np.dtype(np.float64),
    "n_leds": np.dtype(np.int16), "leds_used": np.dtype("U64"), "residual_px": np.dtype(np.float64),
    "flags": np.dtype(np.uint32), "valid": np.dtype(bool),
}
"""Per-window pose columns (poses.parquet contract plus ``valid``: a pose was found)."""

BLOB_COLUMNS: dict[str, np.dtype] = {
    "t_us": np.dtype(np.int64), "window": np.dtype(np.int64), "cam": np.dtype(np.int16),
    "x_px": np.dtype(np.float64), "y_px": np.dtype(np.float64),
    "area_px": np.dtype(np.int32), "n_events": np.dtype(np.int32),
    "freq_hz": np.dtype(np.float64), "snr": np.dtype(np.float64), "led_id": np.dtype(np.int32),
}
"""Per-window detections: blob centroid, size, dominant frequency, LED identity (-1: none)."""


def steps_us(output_hz: float, where: str) -> int:
    """Window step for an output rate, us; it must be a whole number of us."""
    if not output_hz > 0:
        raise PipelineError(f"{where}.output_hz must be > 0 Hz, got {output_hz!r}")
    step = 1e6 / output_hz
    if abs(step - round(step)) > 1e-6:
        raise PipelineError(f"{where}.output_hz {output_hz} Hz gives a step of {step} us; use a rate "
                            "whose period is a whole number of us")
    return int(round(step))


def iter_window_events(events: Events, *, t0_us: int, n_windows: int, window_us: int,
                       step_us: int) -> Iterator[tuple[int, int, Events]]:
    """Yield ``(k, t0_k, events in [t0_k, t0_k + window_us))`` for the chunk's windows."""
    starts = t0_us + step_us * np.arange(n_windows, dtype=np.int64)
    lo = np.searchsorted(events.t, starts, side="left")
    hi = np.searchsorted(events.t, starts + window_us, side="left")
    for k in range(n_windows):
        yield k, int(starts[k]), events.slice(int(lo[k]), int(hi[k]))


def empty_pose_row(t0_us: int, window_us: int) -> dict[str, object]:
    """A pose row for a window without a pose: NaN geometry, identity unknown."""
    row: dict[str, object] = {k: np.nan for k, dt in POSE_COLUMNS.items() if dt.kind == "f"}
    row.update(t_us=t0_us + window_us // 2, window_t0_us=t0_us, window_t1_us=t0_us + window_us,
               n_leds=0, leds_used="", flags=0, valid=False)
    return row


def build_table(pose_rows: list[dict[str, object]], blob_rows: list[dict[str, object]]) -> dict[str, np.ndarray]:
    """Column arrays with the contract dtypes, prefixed ``pose__`` / ``blob__``."""
    table = {}
    for prefix, columns, rows in (("pose__", POSE_COLUMNS, pose_rows), ("blob__", BLOB_COLUMNS, blob_rows)):
        for name, dtype in columns.items():
            table[prefix + name] = np.array([r[name] for r in rows], dtype=dtype).reshape(len(rows))
    return table


def split_table(table: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Inverse of :func:`build_table`: (pose columns, blob columns) without prefixes."""
    poses = {k[6:]: v for k, v in table.items() if k.startswith("pose__")}
    blobs = {k[6:]: v for k, v in table.items() if k.startswith("blob__")}
    return poses, blobs
