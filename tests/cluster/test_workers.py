"""Worker process environment: thread limits, heap growth bound, JAX cache; checked in a real child process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from evproc.cluster.workers import (MALLOC_MMAP_THRESHOLD_B, MALLOC_TRIM_THRESHOLD_B, WorkerSettings,
                                    worker_environment)
from evproc.errors import ClusterError


def test_environment_fixes_malloc_thresholds_and_limits_threads():
    env = worker_environment(WorkerSettings(threads=2))
    assert env["MALLOC_MMAP_THRESHOLD_"] == str(MALLOC_MMAP_THRESHOLD_B) == str(32 * 2**20)
    assert env["MALLOC_TRIM_THRESHOLD_"] == str(MALLOC_TRIM_THRESHOLD_B) == str(64 * 2**20)
    assert env["MALLOC_ARENA_MAX"] == "2"
    assert env["OMP_NUM_THREADS"] == env["NUMBA_NUM_THREADS"] == "2"
    assert "intra_op_parallelism_threads=2" in env["XLA_FLAGS"]
    with pytest.raises(ClusterError, match="threads"):
        worker_environment(WorkerSettings(threads=0))


_HEAP = """
import json, resource, sys, psutil, numpy as np
from evproc.cluster.workers import limit_heap_growth
if sys.argv[1] == "limit":
    assert limit_heap_growth()
elif sys.argv[1] == "trim64k":  # dask's default, MALLOC_TRIM_THRESHOLD_=65536
    import ctypes; assert ctypes.CDLL("libc.so.6").mallopt(-1, 65536)
p = psutil.Process()
rng = np.random.default_rng(0)
keep = []
base, faults = p.memory_info().rss, resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for k in range(60):
    # Per-chunk temporaries of 4-30 MB, a new size each time, each freed under a long-lived block.
    a = np.ones(int(rng.integers(500_000, 3_800_000)))
    keep.append(np.ones(25_000))  # 200 kB kept
    del a
print(json.dumps({"grew_mb": (p.memory_info().rss - base) / 2**20,
                  "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults}))
"""


def _heap(mode: str) -> dict:
    # glibc defaults in the child: no MALLOC_* variable (dask sets some in the processes it runs in).
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", _HEAP, mode], check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_heap_thresholds_reuse_chunk_temporaries_and_stay_bounded():
    """Chunk-sized temporaries are reused from the heap (few page faults, unlike dask's 64 KiB trim
    threshold, which maps and faults in every one afresh) and RSS grows by at most a few chunks."""
    limited, trim = _heap("limit"), _heap("trim64k")
    assert limited["grew_mb"] < 12 + 2 * 30  # the kept 12 MB plus at most two chunk-sized holes
    assert trim["faults"] > 5 * limited["faults"]


def test_cpu_share_gives_each_worker_its_own_cpus_then_wraps():
    from evproc.cluster.workers import cpu_share

    assert [cpu_share(k, 1, [0, 1]) for k in range(3)] == [[0], [1], [0]]
    assert [cpu_share(k, 2, [4, 5, 6, 7]) for k in range(2)] == [[4, 5], [6, 7]]
    assert cpu_share(0, 3, [2, 3]) == [2, 3]
