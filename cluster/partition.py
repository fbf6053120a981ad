"""Partition a recording into time chunks whose results equal one unchunked pass.

The dask-image pattern (``ndfilters/_gaussian.py``): validate the parameters, derive the halo
from them, then map. Output windows sit on one global grid ``t0_k = origin_us + k * step_us``,
``t1_k = t0_k + window_us``; a chunk owns the windows whose start lies in its core
``[t0_us, t1_us)`` and must read events up to the end of its last window, so the halo after
the core is ``window_us - step_us`` (none before it). Chunk cores are whole numbers of steps,
so every window is owned by exactly one chunk and sees exactly the events it would see in a
single pass: results do not depend on the chunking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from evproc.errors import ClusterError


@dataclass(frozen=True)
class PartitionSettings:
    """How a recording is cut into tasks."""

    chunk_s: float | None = None
    """Core length of one chunk, s; None: chosen from the event rate (see events_per_task)."""
    n_chunks: int | None = None
    """Exact number of chunks (overrides chunk_s); None: not fixed."""
    events_per_task: int = 4_000_000
    """Target events per task when chunk_s is None (~0.2-2 s of work at 2-20 M events/s), events."""
    max_chunks: int = 100_000
    """Upper bound on the number of chunks (bounds scheduler overhead), chunks."""
    max_window_overlap: int = 100
    """Most windows one event may fall in (window_us / step_us): each event is processed that many
    times, so a run beyond it (e.g. 20 ms windows at 10 kHz output: 200) takes hours; windows."""


@dataclass(frozen=True)
class Chunk:
    """One task: the windows starting in ``[t0_us, t1_us)`` and the events they need."""

    index: int
    """Position in time order, 0-based."""
    t0_us: int
    """Core start (first owned window start), us, sensor clock."""
    t1_us: int
    """Core end (exclusive), us."""
    read_t0_us: int
    """First event time the chunk reads, us (core start minus the halo before it)."""
    read_t1_us: int
    """Event time the chunk reads up to (exclusive), us (core end plus the halo after it)."""

    @property
    def halo_us(self) -> tuple[int, int]:
        """(before, after) halo, us."""
        return self.t0_us - self.read_t0_us, self.read_t1_us - self.t1_us


def derive_halo_us(*, window_us: int, step_us: int) -> tuple[int, int]:
    """Halo (before, after) in us that windows of ``window_us`` every ``step_us`` need."""
    validate_window(window_us=window_us, step_us=step_us)
    return 0, max(window_us - step_us, 0)


def validate_window(*, window_us: int, step_us: int) -> None:
    """Raise ClusterError unless window and step are positive integers of us."""
    for name, value in (("window_us", window_us), ("step_us", step_us)):
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise ClusterError(f"partition: {name} must be a positive integer of us, got {value!r}")


def window_grid(*, t_first_us: int, t_last_us: int, window_us: int, step_us: int) -> tuple[int, int]:
    """(origin_us, n_windows): windows start at origin + k*step for k < n_windows.

    The origin is ``t_first_us`` floored to a multiple of ``step_us`` so the grid depends only
    on the step, not on where a recording or chunk happens to begin; the last window is the
    last one starting at or before ``t_last_us``.
    """
    validate_window(window_us=window_us, step_us=step_us)
    if t_last_us < t_first_us:
        raise ClusterError(f"partition: t_last_us {t_last_us} < t_first_us {t_first_us}")
    origin = (t_first_us // step_us) * step_us
    return origin, (t_last_us - origin) // step_us + 1


def partition(
    *,
    t_first_us: int,
    t_last_us: int,
    n_events: int,
    window_us: int,
    step_us: int,
    settings: PartitionSettings | None = None,
) -> list[Chunk]:
    """Cut ``[t_first_us, t_last_us]`` into chunks of whole steps with the derived halo.

    Chunks cover the whole window grid in order; chunk k's core is
    ``[origin + k*m*step_us, origin + (k+1)*m*step_us)`` with ``m`` steps per chunk.
    """
    s = settings or PartitionSettings()
    before, after = derive_halo_us(window_us=window_us, step_us=step_us)
    origin, n_windows = window_grid(
        t_first_us=t_first_us, t_last_us=t_last_us, window_us=window_us, step_us=step_us
    )
    if s.n_chunks is not None:
        if not isinstance(s.n_chunks, int) or s.n_chunks <= 0:
            raise ClusterError(f"partition: n_chunks must be a positive integer, got {s.n_chunks!r}")
        steps_per_chunk = math.ceil(n_windows / s.n_chunks)
    elif s.chunk_s is not None:
        if not (s.chunk_s > 0 and math.isfinite(s.chunk_s)):
            raise ClusterError(f"partition: chunk_s must be a finite number > 0 s, got {s.chunk_s!r}")
        steps_per_chunk = max(1, round(s.chunk_s * 1e6 / step_us))
    else:
        if s.events_per_task <= 0:
            raise ClusterError(f"partition: events_per_task must be > 0, got {s.events_per_task!r}")
        # Each event is read by ceil(window/step) windows; aim the read volume at the target.
        events_per_step = max(n_events, 1) / n_windows * math.ceil(window_us / step_us)
        steps_per_chunk = max(1, math.floor(s.events_per_task / events_per_step))
    steps_per_chunk = max(steps_per_chunk, math.ceil(n_windows / s.max_chunks))
    chunks = []
    for k, w0 in enumerate(range(0, n_windows, steps_per_chunk)):
        t0 = origin + w0 * step_us
        t1 = origin + min(w0 + steps_per_chunk, n_windows) * step_us
        chunks.append(Chunk(index=k, t0_us=t0, t1_us=t1, read_t0_us=t0 - before, read_t1_us=t1 + after))
    return chunks
