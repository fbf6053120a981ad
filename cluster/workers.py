"""Worker process environment for JAX/numba/numpy tasks under dask.distributed.

Why each setting (see docs/cluster.md):
- Start method ``forkserver`` (``spawn`` where the platform lacks it; ``fork`` is refused): a child
  forked from the client inherits JAX's/XLA's threads and locks in an unknown state and can
  deadlock. The fork server is a clean interpreter that imports the workers' modules (jax, the
  pipeline; :func:`preload_worker_modules`) without starting any JAX backend or thread, then forks
  each worker from that state: the imports are paid once per run instead of once per worker.
- One compute thread per worker process: dask parallelises over processes; XLA's Eigen pool,
  OpenBLAS, MKL, OpenMP and numba would otherwise each start one thread per core in every
  worker and oversubscribe the machine. The variables must be set before numpy/jax are
  imported in the worker, which ``distributed.nanny.pre-spawn-environ`` guarantees.
- JAX persistent compilation cache (``JAX_COMPILATION_CACHE_DIR`` under ``$EVPROC_JAX_CACHE`` or
  ``~/.cache/evproc/jax``, every program cached whatever its compile time): each fresh worker
  process would otherwise spend tens of seconds recompiling the same kernels on every run.
- Fixed glibc malloc thresholds, ``MALLOC_MMAP_THRESHOLD_`` 32 MiB and ``MALLOC_TRIM_THRESHOLD_``
  64 MiB. glibc's default dynamic mmap threshold grows to the largest block freed, so chunk-sized
  arrays (a different size every chunk) stay in the heap and fragment it: worker RSS 770 MB and
  growing. dask's own default (trim 65536, which fixes the mmap threshold at 128 KiB) keeps memory
  flat but maps and unmaps every array above 128 KiB, and the fresh pages' faults cost 28.7 s of
  kernel time in 130 s of CPU over 260 chunks (2.4 M faults per 40). With the fixed 32 / 64 MiB
  pair, the same chunks take 1.5 s of kernel time, 1.46x less wall time, and RSS stays flat at
  506 MB after the first 26 chunks (bench/RESULTS.md). Each malloc arena keeps up to the trim
  threshold of free memory, and glibc opens one per thread that allocates (executor, XLA pool,
  ...), so ``MALLOC_ARENA_MAX=2`` bounds what a worker holds back.
- GPU: ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` stops each worker grabbing 75 % of the device,
  and ``XLA_PYTHON_CLIENT_MEM_FRACTION`` bounds what it may take when several share one GPU.
- Workers the client did not start (``--scheduler``) get the same settings from the
  :class:`WorkerEnvironment` plugin, at run time: what can still take effect there does (cache,
  malloc thresholds, XLA flags before JAX's first computation); what needed the
  variable before an import is named in one line per worker (:func:`environment_notes`).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import multiprocessing
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import dask
from distributed import WorkerPlugin

from evproc.errors import ClusterError


MALLOC_MMAP_THRESHOLD_B = 32 << 20
"""glibc mmap threshold of worker processes (fixed: no dynamic growth), bytes."""
MALLOC_TRIM_THRESHOLD_B = 64 << 20
"""glibc trim threshold of worker processes, bytes."""
MALLOC_ARENA_MAX = 2
"""glibc malloc arenas of worker processes (each keeps up to the trim threshold of free memory)."""

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8  # mallopt parameters, glibc malloc.h


@dataclass(frozen=True)
class WorkerSettings:
    """Process environment of each dask worker."""

    threads: int = 1
    """Compute threads per worker process (BLAS, OpenMP, numba, XLA intra-op), threads."""
    gpu: bool = False
    """Whether workers run JAX on a GPU (sets XLA client memory variables)."""
    gpu_mem_fraction: float | None = None
    """Fraction of GPU memory one worker may use, 0-1; None: 1 / workers per GPU left to XLA."""
    pin_cpus: bool = True
    """Local clusters: pin worker k to its own ``threads`` CPUs of the client's affinity mask."""


def worker_environment(settings: WorkerSettings | None = None) -> dict[str, str]:
    """Environment variables for worker processes (strings, ready for ``os.environ``)."""
    s = settings or WorkerSettings()
    if not isinstance(s.threads, int) or s.threads < 1:
        raise ClusterError(f"workers: threads must be a positive integer, got {s.threads!r}")
    n = str(s.threads)
    env = {
        "OMP_NUM_THREADS": n,
        "OPENBLAS_NUM_THREADS": n,
        "MKL_NUM_THREADS": n,
        "NUMBA_NUM_THREADS": n,
        "XLA_FLAGS": _xla_flags(s.threads),
        "MALLOC_MMAP_THRESHOLD_": str(MALLOC_MMAP_THRESHOLD_B),
        "MALLOC_TRIM_THRESHOLD_": str(MALLOC_TRIM_THRESHOLD_B),
        "MALLOC_ARENA_MAX": str(MALLOC_ARENA_MAX),
        **jax_cache_environment(),
    }
    if s.gpu:
        env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
        if s.gpu_mem_fraction is not None:
            if not 0.0 < s.gpu_mem_fraction <= 1.0:
                raise ClusterError(f"workers: gpu_mem_fraction must be in (0, 1], got {s.gpu_mem_fraction!r}")
            env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{s.gpu_mem_fraction:.3f}"
    else:
        env.setdefault("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    return env


def jax_cache_dir() -> Path:
    """Folder of JAX's persistent compilation cache: ``$EVPROC_JAX_CACHE`` or ``~/.cache/evproc/jax``."""
    return Path(os.environ.get("EVPROC_JAX_CACHE") or Path.home() / ".cache" / "evproc" / "jax")


def jax_cache_environment() -> dict[str, str]:
    """JAX config variables that turn the persistent compilation cache on for every program."""
    return {
        "JAX_COMPILATION_CACHE_DIR": str(jax_cache_dir()),
        # Cache even programs that compile fast or are small: the pipelines compile dozens of them.
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }


def exported_programs_dir() -> Path | None:
    """Folder of the exported pipeline programs (``evproc.programs``), beside the compilation cache:
    ``<cache>-exported``; None when ``$EVPROC_EXPORTED_PROGRAMS`` is ``off`` (trace every process)."""
    if os.environ.get("EVPROC_EXPORTED_PROGRAMS", "").lower() in ("off", "0", "false", "no"):
        return None
    cache = jax_cache_dir()
    return cache.with_name(cache.name + "-exported")


def enable_jax_cache() -> Path:
    """Turn the persistent compilation cache on in this process (in-process runs, and workers the
    client did not start), count its hits (:func:`compile_stats`), and run the pipelines' programs
    from their exported copies (:func:`exported_programs_dir`)."""
    import jax

    from evproc import programs

    cache = jax_cache_dir()
    if jax.config.jax_compilation_cache_dir != str(cache):
        jax.config.update("jax_compilation_cache_dir", str(cache))
        try:  # a cache opened before at another folder would be kept (JAX opens it once per process)
            from jax._src.compilation_cache import reset_cache
            reset_cache()
        except ImportError:
            pass
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    watch_compiles()
    programs.enable(exported_programs_dir())
    return cache


_COUNTS = {"/jax/compilation_cache/compile_requests_use_cache": "requests",
           "/jax/compilation_cache/cache_hits": "hits"}
_SECONDS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
            "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
            "/jax/core/compile/backend_compile_duration": "compile_or_load_s"}
_STATS: dict[str, float] = {}


def watch_compiles() -> None:
    """Count this process's persistent-cache requests and hits and time its tracing, lowering and
    compiling (or cache loading), from JAX's monitoring events; once per process."""
    if _STATS:
        return
    from jax import monitoring

    _STATS.update({k: 0 for k in (*_COUNTS.values(), *_SECONDS.values())})

    def count(event: str, **_) -> None:
        if event in _COUNTS:
            _STATS[_COUNTS[event]] += 1

    def seconds(event: str, duration_s: float, **_) -> None:
        if event in _SECONDS:
            _STATS[_SECONDS[event]] += duration_s

    monitoring.register_event_listener(count)
    monitoring.register_event_duration_secs_listener(seconds)


def compile_stats() -> dict[str, float | int]:
    """This process's compilation figures since :func:`watch_compiles`: ``requests`` and ``hits`` of
    the persistent cache (a request that misses is compiled and written), the wall seconds spent
    tracing, lowering and compiling or loading programs, the pipeline programs run (``programs``)
    with the CPU seconds of their first calls, and the exported programs' figures
    (``exported_*``, :func:`evproc.programs.stats`)."""
    from evproc import programs

    out = {k: (round(v, 3) if k.endswith("_s") else int(v)) for k, v in _STATS.items()}
    plain = {"programs": "programs", "first_call_cpu_s": "programs_first_call_cpu_s"}
    return out | {plain.get(k, f"exported_{k}"): v for k, v in programs.stats().items()}


def summarize_compile_stats(per_process: dict[str, dict]) -> dict[str, object]:
    """run.json's ``jax_compilation_cache`` entry: totals, hit rate, and each process's figures."""
    requests = sum(int(s.get("requests", 0)) for s in per_process.values())
    hits = sum(int(s.get("hits", 0)) for s in per_process.values())
    exp_hits = sum(int(s.get("exported_hits", 0)) for s in per_process.values())
    exp_asked = exp_hits + sum(int(s.get("exported_misses", 0)) + int(s.get("exported_fallbacks", 0))
                               for s in per_process.values())
    exported = exported_programs_dir()
    return {"dir": str(jax_cache_dir()), "requests": requests, "hits": hits,
            "hit_rate": round(hits / requests, 4) if requests else None,
            "exported_dir": str(exported) if exported else None, "exported_loads": exp_asked,
            "exported_hits": exp_hits, "exported_hit_rate": round(exp_hits / exp_asked, 4) if exp_asked else None,
            "per_process": per_process}


def limit_heap_growth() -> bool:
    """This process's malloc thresholds set at run time as workers get them (in-process runs);
    False without glibc."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return bool(libc and libc.mallopt(_M_MMAP_THRESHOLD, MALLOC_MMAP_THRESHOLD_B)
                    and libc.mallopt(_M_TRIM_THRESHOLD, MALLOC_TRIM_THRESHOLD_B)
                    and libc.mallopt(_M_ARENA_MAX, MALLOC_ARENA_MAX))
    except (OSError, AttributeError):
        return False


def cpu_share(index: int, threads: int, cpus: Sequence[int]) -> list[int]:
    """The CPUs of worker ``index``: its own run of ``threads`` CPUs of ``cpus``, wrapping around
    when there are more worker threads than CPUs."""
    cpus = sorted(cpus)
    return sorted({cpus[(index * threads + i) % len(cpus)] for i in range(threads)})


def pin_process(cpus: Sequence[int]) -> bool:
    """Set the CPU affinity of every thread of this process; False where the OS has no affinity."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # the thread ended meanwhile
            pass
    return True


class PinCpus(WorkerPlugin):
    """Pins each worker of a local cluster (names 0..n-1) to :func:`cpu_share` of the client's CPUs.

    XLA:CPU sizes its thread pool by the affinity mask and runs independent parts of a program on
    it (no XLA flag limits that); an unpinned worker took 1.47 CPU-ms per ms of wall time, its idle
    pool threads spinning on the other workers' cores. Pinned before its first JAX call, a worker's
    pool has its own CPUs only: on 2 cores, the detection program of a 20 ms EVK4 window costs
    32.9 CPU-ms pinned against 39.6 unpinned (bench/RESULTS.md).
    """

    name = "evproc-pin-cpus"

    def __init__(self, threads: int, cpus: Sequence[int]) -> None:
        self.threads, self.cpus = int(threads), sorted(cpus)

    def setup(self, worker) -> None:
        if isinstance(worker.name, int):
            pin_process(cpu_share(worker.name, self.threads, self.cpus))


_NOTES: list[str] = []
_log = logging.getLogger("evproc.cluster.workers")


class WorkerEnvironment(WorkerPlugin):
    """The worker environment applied inside workers the client did not start (``--scheduler``).

    At setup, on every worker of the cluster (and on workers that join later): JAX's persistent
    compilation cache and its hit counter, the fixed malloc thresholds (``mallopt``), and, while
    the worker has not yet run a JAX computation, the XLA flags and JAX platform. A variable that only a fresh process can honour (a thread limit of a library imported
    already, XLA flags after JAX started) gets one line in the worker's log and in
    :func:`environment_notes`, which the client prints.
    """

    name = "evproc-worker-environment"

    def __init__(self, settings: WorkerSettings | None = None, cache_dir: str | None = None) -> None:
        self.settings = settings or WorkerSettings()
        self.cache_dir = cache_dir if cache_dir is not None else os.environ.get("EVPROC_JAX_CACHE")
        """The client's ``$EVPROC_JAX_CACHE``, used where the worker has none of its own."""

    def setup(self, worker) -> None:
        if self.cache_dir and not os.environ.get("EVPROC_JAX_CACHE"):
            os.environ["EVPROC_JAX_CACHE"] = self.cache_dir
        _NOTES.clear()
        _NOTES.extend(apply_environment(self.settings))
        for note in _NOTES:
            _log.warning("evproc: %s", note)


def apply_environment(settings: WorkerSettings | None = None) -> list[str]:
    """Apply :func:`worker_environment` to this running process as far as it still can; the lines
    returned name what needs a fresh process (start the worker with :func:`shell_exports`)."""
    env = worker_environment(settings)
    notes = []
    late = {"OMP_NUM_THREADS": "numpy", "OPENBLAS_NUM_THREADS": "numpy", "MKL_NUM_THREADS": "numpy"}
    for var, module in late.items():
        if os.environ.get(var) != env[var] and module in sys.modules:
            notes.append(f"{var}={env[var]} was not set when this worker imported {module}: it takes effect "
                         f"only in a fresh worker started with the exports of shell_exports()")
    started = "jax" in sys.modules and _jax_started()
    if started and os.environ.get("XLA_FLAGS", "") != env["XLA_FLAGS"]:
        notes.append(f"XLA_FLAGS='{env['XLA_FLAGS']}' was not set when this worker started JAX: it takes effect "
                     f"only in a fresh worker started with the exports of shell_exports()")
    for var, value in env.items():
        if started and var.startswith(("XLA_", "JAX_PLATFORMS")):
            continue
        if var == "NUMBA_NUM_THREADS" and "numba" in sys.modules:
            # numba read its pool size at import; changing the variable now makes its next
            # compile raise ("Cannot set NUMBA_NUM_THREADS ... once the threads have been
            # launched"). evproc runs no parallel numba code, so the pool size is moot here.
            continue
        os.environ[var] = value
    import jax

    if not started and "JAX_PLATFORMS" in env:
        jax.config.update("jax_platforms", env["JAX_PLATFORMS"])
    enable_jax_cache()
    limit_heap_growth()
    return notes


@contextlib.contextmanager
def restored_environ():
    """Put this process's environment variables back as they were on exit (a local cluster of
    threads applies the worker environment to the caller's own process for the run only).
    ``NUMBA_*`` stays as it is once numba is imported: numba compares it with the pool size it
    started with on every compile."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        keep_numba = "numba" in sys.modules
        for var in set(os.environ) - set(saved):
            if not (keep_numba and var.startswith("NUMBA_")):
                del os.environ[var]
        for var, value in saved.items():
            if os.environ.get(var) != value and not (keep_numba and var.startswith("NUMBA_")):
                os.environ[var] = value


def _jax_started() -> bool:
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return True  # cannot tell: assume it has, so only a fresh process is promised the flags


def environment_notes() -> list[str]:
    """What :class:`WorkerEnvironment` could not apply in this worker (empty: everything took effect)."""
    return list(_NOTES)


def _xla_flags(threads: int) -> str:
    # Keep flags the user already set (e.g. a device count for tests), replace only ours.
    ours = ("--xla_cpu_multi_thread_eigen", "intra_op_parallelism_threads")
    kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(ours)]
    multi = "true" if threads > 1 else "false"
    return " ".join(kept + [f"--xla_cpu_multi_thread_eigen={multi}", f"intra_op_parallelism_threads={threads}"])


def start_method() -> str:
    """``forkserver`` where the platform has it, else ``spawn`` (see the module docstring)."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


_HASH_SEED = "6640"  # the PYTHONHASHSEED distributed's nanny gives workers when none is set
_SERVER_ENV: dict[str, str] | None = None
"""The worker environment this process's fork server started with (early, or with the first local
cluster's first worker); None until then. Its imports read their thread limits at that start."""


def _server_environment(settings: WorkerSettings | None) -> dict[str, str]:
    return {**worker_environment(settings), "PYTHONHASHSEED": os.environ.get("PYTHONHASHSEED") or _HASH_SEED}


def dask_config(settings: WorkerSettings | None = None) -> dict[str, object]:
    """dask config for local clusters: the start method and the worker environment pre-spawn.
    The fork server is started once per process, with the environment of the first local cluster
    (or of :func:`start_fork_server`); a later cluster whose worker settings give another
    environment spawns its workers instead, since the server's imports kept the first limits."""
    global _SERVER_ENV
    env, method = _server_environment(settings), start_method()
    if method == "forkserver":
        if _SERVER_ENV is None:
            _SERVER_ENV = env
        elif _SERVER_ENV != env:
            method = "spawn"
    return {
        "distributed.worker.multiprocessing-method": method,
        "distributed.nanny.pre-spawn-environ": worker_environment(settings),
    }


def start_fork_server(modules: Sequence[str], settings: WorkerSettings | None = None) -> bool:
    """Start the local workers' fork server now, with the worker environment of ``settings``,
    preloading ``modules``: its imports (jax, ~3 CPU-s) then run beside the caller's own instead
    of after them, when its first worker is started. False where workers are spawned or a fork
    server runs already. A local cluster whose worker settings differ from ``settings`` spawns its
    workers instead (:func:`dask_config`); a run without local worker processes leaves it idle."""
    global _SERVER_ENV
    from multiprocessing import forkserver

    if _SERVER_ENV is not None or not preload_worker_modules(modules):
        return False
    env = _server_environment(settings)
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    _SERVER_ENV = env
    return True


def preload_worker_modules(modules: Sequence[str]) -> bool:
    """Have the fork server import ``modules`` (the tasks' own, e.g. a pipeline and with it jax)
    once, before it forks the first worker, so local workers start with them imported; False
    where workers are spawned. Takes effect only if the fork server has not started yet (it is
    started with the first worker, once per process); distributed's own preload (itself) is kept."""
    if start_method() != "forkserver":
        return False
    from distributed.utils import get_mp_context

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        ctx = get_mp_context()  # distributed sets its preload here, once per process
    ctx.set_forkserver_preload(["distributed", *modules])
    return True


def check_start_method() -> None:
    """Raise ClusterError if dask is configured to fork workers (unsafe with JAX threads)."""
    method = dask.config.get("distributed.worker.multiprocessing-method", "spawn")
    if method == "fork":
        raise ClusterError(
            "workers: distributed.worker.multiprocessing-method is 'fork', which can deadlock JAX; "
            "use 'spawn' or 'forkserver'"
        )


def shell_exports(settings: WorkerSettings | None = None) -> str:
    """``export NAME=value`` lines to put before ``dask worker`` on a remote machine."""
    return "\n".join(f"export {k}='{v}'" for k, v in sorted(worker_environment(settings).items()))
