"""Chunk functions for the cluster tests (pickled by value so spawned workers need no test path)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from evproc.cluster.partition import Chunk


def synthetic_times(seed: int, t_first_us: int, t_last_us: int, n: int) -> np.ndarray:
    """Sorted event times including both ends, int64 us."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(t_first_us, t_last_us + 1, size=n, dtype=np.int64))
    t[0], t[-1] = t_first_us, t_last_us
    return t


def window_counts(chunk: Chunk, *, t: np.ndarray, window_us: int, step_us: int,
                  delay_s: float = 0.0, fail_dir: str | None = None) -> dict[str, np.ndarray]:
    """Events per window for the windows this chunk owns, reading only its [read_t0, read_t1)."""
    if fail_dir is not None:
        marker = Path(fail_dir) / f"failed-{chunk.index}"
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            raise RuntimeError(f"injected failure in chunk {chunk.index}")
    if delay_s:
        time.sleep(delay_s)
    sub = t[np.searchsorted(t, chunk.read_t0_us):np.searchsorted(t, chunk.read_t1_us)]
    t0 = np.arange(chunk.t0_us, chunk.t1_us, step_us, dtype=np.int64)
    n = np.searchsorted(sub, t0 + window_us) - np.searchsorted(sub, t0)
    return {"t0_us": t0, "n": n.astype(np.int64), "pid": np.full(t0.shape, os.getpid(), np.int64)}


def affinity(chunk: Chunk) -> dict[str, np.ndarray]:
    """The CPU affinity of the process (as a bit mask) that ran this chunk, and its pid."""
    mask = sum(1 << c for c in os.sched_getaffinity(0))
    return {"mask": np.array([mask], np.int64), "pid": np.array([os.getpid()], np.int64)}


def damaged_input(chunk: Chunk, *, call_dir: str) -> dict[str, np.ndarray]:
    """Counts its calls in ``call_dir`` and raises the error of a damaged store chunk."""
    from evproc.errors import StoreError

    (Path(call_dir) / f"call-{chunk.index}-{time.monotonic_ns()}").write_text(str(os.getpid()))
    raise StoreError(f"/data/rec.zarr/events/t/c/{chunk.index}: crc32c checksum mismatch in a chunk of events/t")


def jax_environment(chunk: Chunk) -> dict[str, np.ndarray]:
    """One small jitted computation, then what the worker's JAX and environment look like."""
    import jax
    import jax.numpy as jnp

    value = float(jax.jit(lambda x: jnp.sum(x * x))(jnp.arange(chunk.index + 3.0)))
    env = {k: os.environ.get(k, "") for k in ("MALLOC_MMAP_THRESHOLD_", "OMP_NUM_THREADS", "XLA_FLAGS")}
    return {"value": np.array([value]), "cache_dir": np.array([str(jax.config.jax_compilation_cache_dir)]),
            **{k: np.array([v]) for k, v in env.items()}}
