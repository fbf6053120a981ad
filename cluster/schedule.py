"""Run a per-chunk function over chunks with dask.distributed, resumably.

A chunk function maps one :class:`~evproc.cluster.partition.Chunk` to a table: a
``dict[str, np.ndarray]`` of equal-length columns (numeric or fixed-width strings). Each
finished table is written by the client, atomically (temporary file + ``os.replace``), to
``OUT/chunks/chunk-<index>.npz``; a restarted run with the same job key skips the chunks
whose file exists, and a run with another job key starts afresh. Failed tasks are retried
(``retries``), lost workers are rescheduled by dask. :func:`merge_tables` concatenates
tables in chunk order, so the merged result is independent of completion order, chunking
and worker count.
"""

from __future__ import annotations

import importlib.util
import io
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed
from tqdm import tqdm

from evproc.cluster.partition import Chunk
from evproc.cluster.workers import (PinCpus, WorkerEnvironment, WorkerSettings, check_start_method, compile_stats,
                                    dask_config, environment_notes, worker_environment)
from evproc.errors import ClusterError
from evproc.fileio import atomic_write_bytes

Table = dict[str, np.ndarray]
ChunkFn = Callable[[Chunk], Table]

_JOB_FILE = "job.json"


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
    dashboard_port: int = 0
    """Local dashboard port; 0: any free port."""
    connect_timeout_s: float = 30.0
    """Time to wait for a remote scheduler and its first worker, s."""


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


def chunk_path(chunks_dir: Path, chunk: Chunk) -> Path:
    return chunks_dir / f"chunk-{chunk.index:06d}.npz"


def prepare_chunks_dir(out_dir: Path, job_key: str) -> Path:
    """Create ``out_dir/chunks``; clear finished chunks if they belong to another job."""
    chunks_dir = Path(out_dir) / "chunks"
    chunks_dir.mkdir(parents=True, exist_ok=True)
    job_file = chunks_dir / _JOB_FILE
    previous = None
    if job_file.exists():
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
) -> ScheduleResult:
    """Run ``fn`` on every unfinished chunk and write its table; see the module docstring."""
    s = settings or ScheduleSettings()
    if not isinstance(s.retries, int) or s.retries < 0:
        raise ClusterError(f"schedule: retries must be a non-negative integer, got {s.retries!r}")
    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    chunks_dir = prepare_chunks_dir(Path(out_dir), job_key)
    todo = [c for c in chunks if not chunk_path(chunks_dir, c).exists()]
    n_skipped = len(chunks) - len(todo)
    if n_skipped:
        say(f"resuming: {n_skipped} of {len(chunks)} chunks already finished")
    bar = tqdm(total=len(chunks), initial=n_skipped, unit="chunk", disable=not s.progress,
               file=sys.stderr, dynamic_ncols=True)
    try:
        if s.scheduler is None and s.n_workers == 0:
            where, dashboard = "in-process", None
            _run_in_process(fn, todo, chunks_dir, s.retries, bar)
            stats = {"in-process": compile_stats()}
        else:
            where, dashboard, stats = _run_distributed(fn, todo, chunks_dir, job_key, s, bar, say)
    finally:
        bar.close()
    return ScheduleResult(
        n_chunks=len(chunks), n_computed=len(todo), n_skipped=n_skipped,
        seconds=time.perf_counter() - start, where=where, dashboard=dashboard,
        paths=tuple(chunk_path(chunks_dir, c) for c in chunks), compile_stats=stats,
    )


def _run_in_process(fn: ChunkFn, todo: Sequence[Chunk], chunks_dir: Path, retries: int, bar: tqdm) -> None:
    for chunk in todo:
        for attempt in range(retries + 1):
            try:
                table = fn(chunk)
                break
            except Exception as exc:  # a task failure of any kind is retried like dask does
                if attempt == retries:
                    raise ClusterError(
                        f"schedule: chunk {chunk.index} [{chunk.t0_us}, {chunk.t1_us}) us failed after "
                        f"{retries + 1} tries: {type(exc).__name__}: {exc}"
                    ) from exc
        write_table(chunk_path(chunks_dir, chunk), table)
        bar.update(1)


def _run_distributed(fn, todo, chunks_dir, job_key, s: ScheduleSettings, bar, say):
    check_start_method()
    cluster = None
    if s.scheduler is None:
        n = s.n_workers if s.n_workers is not None else (os.cpu_count() or 1)
        if not isinstance(n, int) or n < 0:
            raise ClusterError(f"schedule: n_workers must be a non-negative integer, got {n!r}")
        with dask.config.set(dask_config(s.worker)):
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host=s.host,
                dashboard_address=f"{s.host}:{s.dashboard_port}",
                env=worker_environment(s.worker), silence_logs=40,
            )
        where = f"local:{n} workers"
    else:
        where = s.scheduler
    try:
        try:
            client = Client(cluster if cluster is not None else s.scheduler, timeout=s.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"schedule: cannot reach scheduler {s.scheduler}: {exc}") from exc
        with client:
            if cluster is not None and s.worker.pin_cpus and hasattr(os, "sched_getaffinity"):
                client.register_plugin(PinCpus(s.worker.threads, sorted(os.sched_getaffinity(0))))
            # Every worker, local or not, gets the environment a local worker starts with (as far
            # as a running process can), the compilation cache and its hit counter included.
            client.register_plugin(WorkerEnvironment(s.worker))
            for addr, notes in client.run(environment_notes).items():
                for note in notes:
                    say(f"dask worker {addr}: {note}")
            dashboard = _dashboard(client)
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


def _dashboard(client: Client) -> str | None:
    try:
        return client.dashboard_link if "dashboard" in client.scheduler_info().get("services", {}) else None
    except (KeyError, AttributeError):
        return None


def _submit_and_collect(client, fn, todo, chunks_dir, job_key, s: ScheduleSettings, bar) -> None:
    tag = job_key[:16]
    futures = {
        client.submit(fn, c, key=f"evproc-chunk-{tag}-{c.index:06d}", retries=s.retries, pure=False): c
        for c in todo
    }
    for fut in as_completed(futures):
        chunk = futures[fut]
        if fut.status != "finished":
            exc = fut.exception()
            for other in futures:
                other.cancel()
            raise ClusterError(
                f"schedule: chunk {chunk.index} [{chunk.t0_us}, {chunk.t1_us}) us failed after "
                f"{s.retries + 1} tries: {type(exc).__name__}: {exc}"
            ) from exc
        write_table(chunk_path(chunks_dir, chunk), fut.result())
        fut.release()
        bar.update(1)
