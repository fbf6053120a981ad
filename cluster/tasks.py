"""Chunk tasks: read a chunk's events from a store and hand them to a pipeline function.

A task is a small picklable object (store path, pipeline function, its keyword arguments); the
worker opens the store once per process and reads ``[read_t0_us, read_t1_us)`` of each chunk.
The pipeline function has the signature
``process(events, *, t0_us, n_windows, **kwargs) -> dict[str, np.ndarray]`` and knows nothing of
stores or dask; this module knows nothing of what the pipeline computes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evproc.cluster.partition import Chunk
from evproc.events import Events
from evproc.store import EventStore, open_store

_OPEN: dict[str, EventStore] = {}


def _store(path: str) -> EventStore:
    # One open store per worker process and path: zarr metadata is read once, not per chunk.
    if path not in _OPEN:
        _OPEN[path] = open_store(path)
    return _OPEN[path]


def read_chunk_events(path: str, chunk: Chunk) -> Events:
    """Events of ``path`` with ``read_t0_us <= t < read_t1_us``."""
    return _store(path).read_window(chunk.read_t0_us, chunk.read_t1_us)


@dataclass(frozen=True)
class StoreTask:
    """Run ``process`` on one store's chunk."""

    store_path: str
    """Event store (.zarr) path as the workers see it."""
    step_us: int
    """Window step of the pipeline, us (chunk cores are whole numbers of steps)."""
    process: Callable[..., dict[str, np.ndarray]]
    """Pipeline chunk function (module-level, so it pickles by reference)."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of ``process`` (settings, camera and marker model)."""

    def __call__(self, chunk: Chunk) -> dict[str, np.ndarray]:
        events = read_chunk_events(self.store_path, chunk)
        n_windows = (chunk.t1_us - chunk.t0_us) // self.step_us
        return self.process(events, t0_us=chunk.t0_us, n_windows=n_windows, **self.kwargs)


@dataclass(frozen=True)
class MultiStoreTask:
    """Run ``process`` on the same chunk of several synchronised stores (stereo)."""

    store_paths: tuple[str, ...]
    """Event stores, one per camera, in camera order."""
    step_us: int
    """Window step of the pipeline, us."""
    process: Callable[..., dict[str, np.ndarray]]
    """Pipeline chunk function taking a list of Events (one per camera)."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of ``process``."""

    def __call__(self, chunk: Chunk) -> dict[str, np.ndarray]:
        events = [read_chunk_events(p, chunk) for p in self.store_paths]
        n_windows = (chunk.t1_us - chunk.t0_us) // self.step_us
        return self.process(events, t0_us=chunk.t0_us, n_windows=n_windows, **self.kwargs)


def store_extent(paths: list[str | Path]) -> tuple[int, int, int]:
    """(t_first_us, t_last_us, n_events) over one or several stores (union of their spans)."""
    stores = [open_store(p) for p in paths]
    nonempty = [s for s in stores if s.n_events > 0]
    if not nonempty:
        return 0, 0, 0
    return (min(s.t_first_us for s in nonempty), max(s.t_last_us for s in nonempty),
            sum(s.n_events for s in nonempty))
