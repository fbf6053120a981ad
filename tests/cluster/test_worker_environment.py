"""Workers the client did not start (`dask worker` on loopback) get the local workers' environment
from the WorkerEnvironment plugin, and every run reports its compilation-cache hits (issue 18)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cloudpickle
import pytest

import chunkfns
from loopback import loopback_cluster
from evproc.cluster.partition import PartitionSettings, partition
from evproc.cluster.schedule import ScheduleSettings, merge_tables, run_chunks
from evproc.cluster.workers import MALLOC_MMAP_THRESHOLD_B, summarize_compile_stats

cloudpickle.register_pickle_by_value(chunkfns)


@pytest.fixture(scope="module")
def bare_workers(tmp_path_factory):
    """`dask scheduler` + two `dask worker` processes on 127.0.0.1 started WITHOUT the documented
    exports (no thread limits, no malloc settings, no cache variables), as the issue's slow run."""
    drop = ("MALLOC_", "OMP_", "OPENBLAS_", "MKL_", "NUMBA_", "XLA_", "JAX_", "EVPROC_")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    env["PYTHONPATH"] = os.pathsep.join(sys.path)
    with loopback_cluster(env) as address:
        yield address


def test_remote_workers_get_the_environment_and_the_cache(tmp_path, bare_workers, monkeypatch):
    cache = tmp_path / "jax-cache"
    monkeypatch.setenv("EVPROC_JAX_CACHE", str(cache))
    chunks = partition(t_first_us=0, t_last_us=999_999, n_events=1000, window_us=100_000, step_us=100_000,
                       settings=PartitionSettings(n_chunks=4))
    notes = []
    res = run_chunks(chunkfns.jax_environment, chunks, out_dir=tmp_path / "out", job_key="env",
                     settings=ScheduleSettings(scheduler=bare_workers, progress=False), log=notes.append)
    table = merge_tables(res.paths)
    assert set(table["MALLOC_MMAP_THRESHOLD_"].tolist()) == {str(MALLOC_MMAP_THRESHOLD_B)}
    assert set(table["OMP_NUM_THREADS"].tolist()) == {"1"}
    # The workers had not run JAX yet, so the XLA flags took effect (no note claims otherwise).
    assert all("intra_op_parallelism_threads=1" in f for f in table["XLA_FLAGS"].tolist())
    assert not any("XLA_FLAGS" in n for n in notes)
    assert set(table["cache_dir"].tolist()) == {str(cache)} and any(cache.iterdir())
    # dask's nanny already sets the BLAS/OpenMP limits to 1 for --nthreads 1: nothing needed a restart.
    assert not any("fresh worker" in n for n in notes)
    assert set(res.compile_stats) == {"worker-0", "worker-1"}
    summary = summarize_compile_stats(res.compile_stats)
    assert summary["requests"] >= 2 and 0 <= summary["hits"] <= summary["requests"]


_RUN = """
import json, sys
import jax, jax.numpy as jnp
from evproc.cluster.workers import compile_stats, enable_jax_cache
enable_jax_cache()
f = jax.jit(lambda x, k: jnp.cumsum(jnp.sin(x) * k))
for n in (10, 20, 40):
    f(jnp.arange(float(n)), 2.0).block_until_ready()
print(json.dumps(compile_stats()))
"""


def test_second_process_hits_the_persistent_cache(tmp_path):
    env = {**os.environ, "EVPROC_JAX_CACHE": str(tmp_path / "cache")}
    runs = [json.loads(subprocess.run([sys.executable, "-c", _RUN], env=env, check=True, capture_output=True,
                                      text=True).stdout) for _ in range(2)]
    first, second = runs
    assert first["requests"] >= 3 and first["hits"] == 0
    assert second["requests"] == first["requests"] and second["hits"] == second["requests"]
    assert summarize_compile_stats({"in-process": second})["hit_rate"] == 1.0


_POSE = """
import json
import numpy as np
from evproc.cluster.workers import compile_stats, enable_jax_cache
enable_jax_cache()
from evproc.kernels.camera import Camera
from evproc.pipelines.pose import solve_constellation
from evproc.pipelines.settings import PoseSettings
cam = Camera("pinhole-radtan", 640, 480, np.array([500.0, 500.0, 320.0, 240.0, 0, 0, 0, 0, 0]))
pts = np.array([[0.3, 0, 0], [0, 0.3, 0], [-0.3, 0, 0], [0, -0.3, 0.05]])
uv = pts[:, :2] / (pts[:, 2:] + 5.0) * 500.0 + [320.0, 240.0]
pose = solve_constellation(cam, uv, pts, np.tile([0.0, 0.0, -1.0], (4, 1)), PoseSettings(), pad_to=8)
print(json.dumps({**compile_stats(), "t": None if pose is None else pose.t_cam_body.tolist()}))
"""


def test_second_process_loads_the_exported_pose_program(tmp_path):
    pytest.importorskip("flatbuffers", reason="jax.export serialization needs flatbuffers (pip install -e .)")
    env = {**os.environ, "EVPROC_JAX_CACHE": str(tmp_path / "cache")}
    env.pop("EVPROC_EXPORTED_PROGRAMS", None)
    first, second = (json.loads(subprocess.run([sys.executable, "-c", _POSE], env=env, check=True,
                                               capture_output=True, text=True).stdout) for _ in range(2))
    assert first["exported_misses"] == 1 and first["exported_hits"] == 0
    assert second["exported_hits"] == 1 and second["exported_misses"] == 0
    assert first["t"] is not None and second["t"] == first["t"]
    assert list((tmp_path / "cache-exported").glob("solve-*.jaxexp"))
    summary = summarize_compile_stats({"in-process": second})
    assert summary["exported_hit_rate"] == 1.0 and summary["hit_rate"] == 1.0
    off = json.loads(subprocess.run([sys.executable, "-c", _POSE], env={**env, "EVPROC_EXPORTED_PROGRAMS": "off"},
                                    check=True, capture_output=True, text=True).stdout)
    assert "exported_hits" not in off and off["t"] == first["t"]


_LATE = """
import json, os
os.environ["OPENBLAS_NUM_THREADS"] = "4"
import numpy, jax, jax.numpy as jnp
jnp.ones(3).block_until_ready()  # JAX has started: its flags can no longer change
from evproc.cluster.workers import apply_environment
notes = apply_environment()
print(json.dumps({"notes": notes, "cache": jax.config.jax_compilation_cache_dir,
                  "openblas": os.environ["OPENBLAS_NUM_THREADS"]}))
"""


def test_settings_that_need_a_fresh_process_are_named(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(EVPROC_JAX_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = json.loads(subprocess.run([sys.executable, "-c", _LATE], env=env, check=True, capture_output=True,
                                    text=True).stdout)
    assert len([n for n in out["notes"] if n.startswith("OPENBLAS_NUM_THREADS=1 ")]) == 1
    assert len([n for n in out["notes"] if n.startswith("XLA_FLAGS=")]) == 1
    assert all("fresh worker" in n for n in out["notes"]) and len(out["notes"]) == 2
    assert out["cache"] == str(tmp_path / "cache")  # the cache still applies at run time


_PRELOAD = """
import json, os, sys
import numpy as np
from evproc.cluster.partition import Chunk
from evproc.cluster.schedule import ScheduleSettings, merge_tables, run_chunks


class Task:
    # The pipeline function is named only in the client: the task pickles without it, so a worker
    # holds its module only if the fork server imported it before forking the worker.
    @property
    def process(self):
        from evproc.eval.stats import error_stats
        return error_stats

    def __call__(self, chunk):
        return {"t0_us": np.array([chunk.t0_us]), "seen": np.array(["evproc.eval.stats" in sys.modules]),
                "environ": np.array([os.environ.get("MALLOC_ARENA_MAX", "")])}


if __name__ == "__main__":
    from evproc.cluster.workers import WorkerSettings, start_fork_server

    threads = int(sys.argv[3])
    chunks = [Chunk(index=0, t0_us=0, t1_us=10, read_t0_us=0, read_t1_us=10)]
    if sys.argv[2] == "early":  # the fork server started before the run, as `evproc run` does
        assert start_fork_server(("evproc.eval.stats",))
    if sys.argv[2] == "after-cluster":  # a first cluster with the default settings starts the server
        run_chunks(Task(), chunks, out_dir=sys.argv[1] + "-first", job_key="k", log=lambda m: None,
                   settings=ScheduleSettings(n_workers=1, progress=False))
    res = run_chunks(Task(), chunks, out_dir=sys.argv[1], job_key="k", log=lambda m: None,
                     settings=ScheduleSettings(n_workers=1, progress=False, worker=WorkerSettings(threads=threads)))
    t = merge_tables(res.paths)
    print(json.dumps({"seen": bool(t["seen"][0]), "environ": str(t["environ"][0])}))
"""


@pytest.mark.parametrize("start, threads, seen", [("with-cluster", 1, True), ("early", 1, True), ("early", 2, False),
                                                  ("after-cluster", 1, True), ("after-cluster", 2, False)])
def test_local_workers_fork_from_a_server_that_imported_the_task_modules(tmp_path, start, threads, seen):
    # Each worker would otherwise import Python, distributed, jax and the pipeline anew (~3-4 CPU-s
    # per worker per run, bench/RESULTS.md issue 18); the fork server imports them once. One started
    # (early or by a first cluster) with the default worker environment serves a run with other
    # thread limits by spawning.
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork server on this platform: workers are spawned")
    script = tmp_path / "preload.py"
    script.write_text(_PRELOAD)
    out = json.loads(subprocess.run([sys.executable, str(script), str(tmp_path / "out"), start, str(threads)],
                                    check=True, capture_output=True, text=True, timeout=600).stdout)
    assert out["seen"] == seen, "a worker holds the preloaded module exactly when it was forked from the server"
    assert out["environ"] == "2"  # the worker environment still reaches forked workers
