"""Run a per-chunk function over chunks with dask.distributed, resumably.

A chunk function maps one :class:`~evproc.cluster.partition.Chunk` to a table: a
``dict[str, np.ndarray]`` of equal-length columns (numeric or fixed-width strings). Each
finished table is written by the client, atomically (temporary file + ``os.replace``), to
``OUT/chunks/chunk-<index>-<t0_us>-<t1_us>-<job key>.npz``: named by its job and time range, so
a resume can only ever find its own job's chunks. A restarted run with the same job key skips
the chunks whose file loads (one that does not is recomputed), and a run with another job key
starts afresh. Failed tasks are retried (``retries``), lost workers are rescheduled by dask; an
:class:`~evproc.errors.EvprocError` (damaged input, bad settings) is not transient and fails
the run at once. :func:`merge_tables` concatenates tables in chunk order, so the merged result
is independent of completion order, chunking and worker count.
"""

from __future__ import annotations

import importlib.util
import io
import json
import math
import os
import re
import sys
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from evproc.cluster.partition import Chunk
from evproc.cluster.workers import (PinCpus, WorkerEnvironment, WorkerSettings, apply_environment, check_start_method,
                                    compile_stats, dask_config, environment_notes, preload_worker_modules,
                                    restored_environ, worker_environment)
from evproc.errors import ClusterError, EvprocError
from evproc.fileio import atomic_write_bytes

Table = dict[str, np.ndarray]
ChunkFn = Callable[[Chunk], Table]

_JOB_FILE = "job.json"
_KEY_CHARS = 16
"""Leading hex digits of the job key in chunk file names and dask task keys."""
SCHEDULER_SCHEMES = ("tcp", "tls", "inproc", "ucx")
"""Address schemes of dask's communication backends."""


@dataclass(frozen=True)
class ScheduleSettings:
    """Where and how chunk tasks run."""

    scheduler: str | None = None
    """Address of an existing dask scheduler (tcp://host:8786); None: start a local cluster."""
    n_workers: int | None = None
    """Local worker processes; None: one per CPU core; 0: run in this process without dask."""
    worker: WorkerSettings = field(default_factory=WorkerSettings)
    """Environment of local worker processes (threads, GPU memory)."""
    retries: int = 2
    """Times a failed task is resubmitted before the run fails, tries."""
    progress: bool = True
    """Show a progress bar over chunks on stderr."""
    host: str = "127.0.0.1"
    """Interface the local scheduler, workers and dashboard bind to (loopback unless told)."""
    dashboard: bool = False
    """Serve a local cluster's dask dashboard (needs bokeh); off unless asked: importing bokeh and
    serving the dashboard cost the client ~0.6-0.9 CPU-s of every run (bench/RESULTS.md)."""
    dashboard_port: int = 0
    """Local dashboard port (with ``dashboard``); 0: any free port."""
    threads: bool = False
    """Local cluster: run its ``n_workers`` as threads of this process (one dask worker) instead of
    worker processes, so imports, program loading and the cluster's start are paid once, not per
    worker (a noise-dense 3 s flight on 2 cores: 19 -> 11 CPU-s, bench/RESULTS.md). The windows'
    Python parts then share one interpreter lock, and a crash of one chunk's native code ends the
    whole run (processes: dask reschedules a lost worker's chunks)."""
    connect_timeout_s: float = 30.0
    """Time to wait for a remote scheduler and its first worker, s."""

    def __post_init__(self) -> None:
        if self.scheduler is not None:
            check_scheduler_address(self.scheduler)
        if self.n_workers is not None and (not isinstance(self.n_workers, int) or self.n_workers < 0):
            raise ClusterError(f"schedule: n_workers must be a non-negative integer, got {self.n_workers!r}")
        if not isinstance(self.retries, int) or self.retries < 0:
            raise ClusterError(f"schedule: retries must be a non-negative integer, got {self.retries!r}")
        if not isinstance(self.dashboard_port, int) or not 0 <= self.dashboard_port <= 65535:
            raise ClusterError(f"schedule: dashboard_port must be in 0..65535, got {self.dashboard_port!r}")
        if not (isinstance(self.connect_timeout_s, (int, float)) and math.isfinite(self.connect_timeout_s)
                and self.connect_timeout_s > 0):
            raise ClusterError(f"schedule: connect_timeout_s must be a finite number > 0 s, "
                               f"got {self.connect_timeout_s!r}")


def check_scheduler_address(address: str) -> None:
    """ClusterError unless ``address`` is SCHEME://HOST:PORT (port 1..65535) or inproc://..., checked
    before anything connects (an impossible port used to wait out connect_timeout_s)."""
    hint = "give SCHEME://HOST:PORT, e.g. tcp://127.0.0.1:8786"
    if not isinstance(address, str):
        raise ClusterError(f"schedule: scheduler address must be a string, got {address!r}")
    scheme, sep, rest = address.partition("://")
    if not sep:
        raise ClusterError(f"schedule: scheduler address {address!r} has no scheme; {hint}")
    if scheme not in SCHEDULER_SCHEMES:
        raise ClusterError(f"schedule: scheduler address {address!r}: scheme {scheme!r} is not one of dask's "
                           f"{', '.join(SCHEDULER_SCHEMES)}; {hint}")
    if scheme == "inproc":
        if not rest:
            raise ClusterError(f"schedule: scheduler address {address!r} names no in-process scheduler")
        return
    m = re.fullmatch(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?)(?::(?P<port>.*))?",
                     rest)
    if m is None:
        raise ClusterError(f"schedule: scheduler address {address!r} has no valid host; {hint}")
    port = m["port"]
    if port is None or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ClusterError(f"schedule: scheduler address {address!r}: port "
                           f"{'missing' if port is None else repr(port)} is not in 1..65535; {hint}")


@dataclass(frozen=True)
class ScheduleResult:
    """What a scheduled run did."""

    n_chunks: int
    """Chunks in the job."""
    n_computed: int
    """Chunks computed in this run."""
    n_skipped: int
    """Chunks found finished from an earlier run and skipped."""
    seconds: float
    """Wall time of the run, s."""
    where: str
    """'in-process', 'local:<n> workers' or the scheduler address."""
    dashboard: str | None
    """Dashboard address, if one is served."""
    paths: tuple[Path, ...]
    """Chunk files in chunk order."""
    compile_stats: dict[str, dict] = field(default_factory=dict)
    """JAX compilation figures per process that ran chunks (``workers.compile_stats``)."""


def chunk_path(chunks_dir: Path, chunk: Chunk, job_key: str) -> Path:
    """``chunk-<index>-<t0_us>-<t1_us>-<job key>.npz``: only this job's chunk has this name."""
    return chunks_dir / f"chunk-{chunk.index:06d}-{chunk.t0_us}-{chunk.t1_us}-{job_key[:_KEY_CHARS]}.npz"


def prepare_chunks_dir(out_dir: Path, job_key: str, *, fresh: bool = False) -> Path:
    """Create ``out_dir/chunks``; clear finished chunks if they belong to another job (or all of them
    with ``fresh``) and the temporary files of a killed run."""
    chunks_dir = Path(out_dir) / "chunks"
    chunks_dir.mkdir(parents=True, exist_ok=True)
    job_file = chunks_dir / _JOB_FILE
    previous = None
    if job_file.exists() and not fresh:
        try:
            previous = json.loads(job_file.read_text()).get("job_key")
        except (ValueError, AttributeError):
            previous = None
    if previous != job_key:
        for stale in chunks_dir.glob("chunk-*.npz"):
            stale.unlink()
        atomic_write_bytes(job_file, json.dumps({"job_key": job_key}, indent=1).encode())
    for tmp in chunks_dir.glob(".tmp-*"):
        tmp.unlink()
    return chunks_dir


def _finished(path: Path, say: Callable[[str], None]) -> bool:
    """Whether a chunk file of an earlier run exists and loads; one that does not is deleted (and said)."""
    if not path.exists():
        return False
    try:
        read_table(path)
        return True
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        say(f"{path}: chunk file of an earlier run does not load ({type(exc).__name__}: {exc}); recomputing it")
        path.unlink()
        return False


def write_table(path: Path, table: Table) -> None:
    """Write a table atomically (tmp in the same folder + os.replace)."""
    if not isinstance(table, dict):
        raise ClusterError(f"schedule: chunk function returned {type(table).__name__}, expected dict of arrays")
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in table.items()})
    atomic_write_bytes(path, buf.getvalue())


def read_table(path: Path) -> Table:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def merge_tables(paths: Sequence[Path]) -> Table:
    """Concatenate chunk tables in the given (chunk) order; columns must agree."""
    tables = [read_table(p) for p in paths]
    if not tables:
        return {}
    names = list(tables[0])
    for p, t in zip(paths, tables):
        if list(t) != names:
            raise ClusterError(f"schedule: {p} has columns {list(t)}, expected {names}")
    return {k: np.concatenate([t[k] for t in tables]) for k in names}


def run_chunks(
    fn: ChunkFn,
    chunks: Sequence[Chunk],
    *,
    out_dir: Path,
    job_key: str,
    settings: ScheduleSettings | None = None,
    log: Callable[[str], None] | None = None,
    fresh: bool = False,
) -> ScheduleResult:
    """Run ``fn`` on every unfinished chunk and write its table; see the module docstring.
    ``fresh``: discard every finished chunk first (``--overwrite``)."""
    s = settings or ScheduleSettings()
    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    chunks_dir = prepare_chunks_dir(Path(out_dir), job_key, fresh=fresh)
    todo = [c for c in chunks if not _finished(chunk_path(chunks_dir, c, job_key), say)]
    n_skipped = len(chunks) - len(todo)
    if n_skipped:
        say(f"resuming: {n_skipped} of {len(chunks)} chunks already finished")
    bar = tqdm(total=len(chunks), initial=n_skipped, unit="chunk", disable=not s.progress,
               file=sys.stderr, dynamic_ncols=True)
    try:
        if s.scheduler is None and s.n_workers == 0:
            where, dashboard = "in-process", None
            _run_in_process(fn, todo, chunks_dir, job_key, s.retries, bar)
            stats = {"in-process": compile_stats()}
        else:
            where, dashboard, stats = _run_distributed(fn, todo, chunks_dir, job_key, s, bar, say)
    finally:
        bar.close()
    return ScheduleResult(
        n_chunks=len(chunks), n_computed=len(todo), n_skipped=n_skipped,
        seconds=time.perf_counter() - start, where=where, dashboard=dashboard,
        paths=tuple(chunk_path(chunks_dir, c, job_key) for c in chunks), compile_stats=stats,
    )


def _run_in_process(fn: ChunkFn, todo: Sequence[Chunk], chunks_dir: Path, job_key: str, retries: int,
                    bar: tqdm) -> None:
    for chunk in todo:
        for attempt in range(retries + 1):
            try:
                table = fn(chunk)
                break
            except EvprocError:  # damaged input or bad settings: the same again on every try
                raise
            except Exception as exc:  # any other task failure is retried
                if attempt == retries:
                    raise ClusterError(
                        f"schedule: chunk {chunk.index} [{chunk.t0_us}, {chunk.t1_us}) us failed after "
                        f"{retries + 1} tries: {type(exc).__name__}: {exc}"
                    ) from exc
        write_table(chunk_path(chunks_dir, chunk, job_key), table)
        bar.update(1)


def _run_distributed(fn, todo, chunks_dir, job_key, s: ScheduleSettings, bar, say):
    check_start_method()
    if s.scheduler is None and s.threads:
        # The caller's process is the worker: its environment is the run's for the run only.
        with restored_environ():
            return _run_on_cluster(fn, todo, chunks_dir, job_key, s, bar, say)
    return _run_on_cluster(fn, todo, chunks_dir, job_key, s, bar, say)


def _run_on_cluster(fn, todo, chunks_dir, job_key, s: ScheduleSettings, bar, say):
    cluster = None
    if s.scheduler is None:
        n = s.n_workers if s.n_workers is not None else (os.cpu_count() or 1)
        # Without the dashboard the scheduler still serves its plain HTTP routes (health, metrics)
        # on this address, not bokeh's pages.
        common = dict(host=s.host, dashboard_address=f"{s.host}:{s.dashboard_port}",
                      scheduler_kwargs={"dashboard": s.dashboard}, silence_logs=40)
        if s.threads:
            # This process is the worker: its environment is set here, before the chunks' first
            # JAX computation (only the XLA flags cannot follow once JAX has started).
            if any("XLA_FLAGS" in note for note in apply_environment(s.worker)):
                say(f"schedule: JAX started in this process before its local cluster: the threads run with its "
                    f"XLA flags, not XLA_FLAGS='{worker_environment(s.worker)['XLA_FLAGS']}'")
            cluster = LocalCluster(n_workers=1, threads_per_worker=n, processes=False, protocol="tcp", **common)
            where = f"local:{n} threads"
        else:
            preload_worker_modules(_task_modules(fn))
            with dask.config.set(dask_config(s.worker)):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       env=worker_environment(s.worker), **common)
            where = f"local:{n} workers"
    else:
        where = s.scheduler
    try:
        try:
            client = Client(cluster if cluster is not None else s.scheduler, timeout=s.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"schedule: cannot reach scheduler {s.scheduler}: {exc}") from exc
        with client:
            if cluster is not None and not s.threads and s.worker.pin_cpus and hasattr(os, "sched_getaffinity"):
                client.register_plugin(PinCpus(s.worker.threads, sorted(os.sched_getaffinity(0))))
            # Every worker, local or not, gets the environment a local worker starts with (as far
            # as a running process can), the compilation cache and its hit counter included.
            if not s.threads:
                client.register_plugin(WorkerEnvironment(s.worker))
            for addr, notes in client.run(environment_notes).items():
                for note in notes:
                    say(f"dask worker {addr}: {note}")
            dashboard = _dashboard(client) if cluster is None or s.dashboard else None
            if dashboard and importlib.util.find_spec("bokeh") is None:
                dashboard += " (status pages need bokeh>=3.1 installed on the scheduler)"
            say(f"dask: {where}; dashboard: {dashboard or 'not served'}")
            if todo:
                _submit_and_collect(client, fn, todo, chunks_dir, job_key, s, bar)
            # Named by position, not address: run.json holds no host names.
            stats = {f"worker-{i}": v for i, (_, v) in enumerate(sorted(client.run(compile_stats).items()))}
    finally:
        if cluster is not None:
            cluster.close()
    return where, dashboard, stats


def _task_modules(fn: ChunkFn) -> list[str]:
    """Modules a worker imports to run ``fn``: the worker setup's (the compilation cache and the
    exported programs, and with them jax), the task's class and its pipeline function's."""
    mods = ["evproc.cluster.workers", "evproc.programs", type(fn).__module__]
    process = getattr(fn, "process", None)
    if getattr(process, "__module__", None):
        mods.append(process.__module__)
    return [m for m in dict.fromkeys(mods) if m != "__main__"]


def _dashboard(client: Client) -> str | None:
    try:
        return client.dashboard_link if "dashboard" in client.scheduler_info().get("services", {}) else None
    except (KeyError, AttributeError):
        return None


def _submit_and_collect(client, fn, todo, chunks_dir, job_key, s: ScheduleSettings, bar) -> None:
    # Retried here, not by dask (its `retries` would resubmit an EvprocError too): a damaged chunk
    # file or a bad setting fails the same way on every try, so it ends the run at once.
    tag = job_key[:_KEY_CHARS]

    def submit(chunk: Chunk, attempt: int):
        return client.submit(fn, chunk, key=f"evproc-chunk-{tag}-{chunk.index:06d}-{attempt}", pure=False)

    futures = {submit(c, 0): (c, 0) for c in todo}
    pending = as_completed(futures)
    for fut in pending:
        chunk, attempt = futures.pop(fut)
        if fut.status != "finished":
            exc = fut.exception()
            if not isinstance(exc, EvprocError) and attempt < s.retries:
                retry = submit(chunk, attempt + 1)
                futures[retry] = (chunk, attempt + 1)
                pending.add(retry)
                fut.release()
                continue
            for other in futures:
                other.cancel()
            if isinstance(exc, EvprocError):
                raise exc
            raise ClusterError(
                f"schedule: chunk {chunk.index} [{chunk.t0_us}, {chunk.t1_us}) us failed after "
                f"{attempt + 1} tries: {type(exc).__name__}: {exc}"
            ) from exc
        write_table(chunk_path(chunks_dir, chunk, job_key), fut.result())
        fut.release()
        bar.update(1)
