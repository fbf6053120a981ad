"""CPU of a task's chunk read (``EventStore.read_window`` over a span of windows), t's middle chunks
decoded in place (``ChunkColumn.read_into``) against decoded into a new array and copied (the
earlier path), alternating in one process pinned to one CPU; every read's arrays compared.

Run: ``python bench/store_read.py FLIGHT [FLIGHT ...] [--windows 30] [--reads 16]`` (a FLIGHT is a
folder of ``evproc simulate``; windows are 20 ms).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from evproc.cluster.workers import limit_heap_growth
from evproc.store import open_store
from evproc.store.chunks import ChunkColumn

IN_PLACE = ChunkColumn.read_into


def copied(self: ChunkColumn, out: np.ndarray, i0: int) -> None:
    """The earlier path: a new array decoded, then copied into ``out``."""
    out[:] = self[i0:i0 + out.size]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("flights", nargs="+", type=Path)
    ap.add_argument("--windows", type=int, default=30, help="20 ms windows per read (a task's chunk)")
    ap.add_argument("--reads", type=int, default=16, help="reads per path")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, [sorted(os.sched_getaffinity(0))[0]])
    limit_heap_growth()  # the malloc thresholds a dask worker runs with
    print(f"load average at start: {os.getloadavg()[0]:.1f}")
    for folder in args.flights:
        store = open_store(folder / "recording.zarr")
        span = args.windows * 20_000
        spent: dict[str, list[float]] = {"copied": [], "in place": []}
        for r in range(args.reads):
            t0 = store.t_first_us + 100_000 + (r % 4) * span
            got = {}
            for name, fn in (("copied", copied), ("in place", IN_PLACE))[:: 1 if r % 2 else -1]:
                ChunkColumn.read_into = fn
                store.read_window(t0 + 7 * span, t0 + 8 * span)  # another span's ends in the t cache
                c0 = time.process_time()
                got[name] = store.read_window(t0, t0 + span)
                spent[name].append((time.process_time() - c0) / args.windows)
            ChunkColumn.read_into = IN_PLACE
            a, b = got.values()
            if not all(np.array_equal(getattr(a, c), getattr(b, c)) for c in "txyp"):
                raise SystemExit(f"{folder.name}: the two reads of [{t0}, {t0 + span}) differ")
        n_ev = len(got["in place"]) / args.windows
        print(f"{folder.name} ({n_ev / 1e3:.0f} k events per window): CPU ms per window, median (mean) of "
              f"{args.reads}: " + ", ".join(f"{k} {1e3 * np.median(v):.2f} ({1e3 * np.mean(v):.2f})"
                                            for k, v in spent.items())
              + f"; reads identical; load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
