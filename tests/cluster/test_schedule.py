"""Scheduling: a real loopback scheduler with two worker processes, retries, resume after a kill."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

import chunkfns
from loopback import loopback_cluster
from evproc.cluster.partition import PartitionSettings, partition
from evproc.cluster.schedule import ScheduleSettings, merge_tables, run_chunks
from evproc.errors import ClusterError, StoreError

cloudpickle.register_pickle_by_value(chunkfns)

WINDOW_US, STEP_US = 30_000, 10_000


def _job(rng, n_chunks):
    t = chunkfns.synthetic_times(int(rng.integers(2**31)), 0, 2_000_000, 20_000)
    chunks = partition(t_first_us=0, t_last_us=2_000_000, n_events=len(t), window_us=WINDOW_US,
                       step_us=STEP_US, settings=PartitionSettings(n_chunks=n_chunks))
    return t, chunks


@pytest.fixture(scope="module")
def loopback_scheduler():
    """`dask scheduler` + two `dask worker` processes on 127.0.0.1, started like a user would."""
    with loopback_cluster({**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}) as address:
        yield address


def test_two_remote_workers_equal_in_process(rng, tmp_path, loopback_scheduler):
    t, chunks = _job(rng, 6)
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US)
    local = run_chunks(fn, chunks, out_dir=tmp_path / "a", job_key="k",
                       settings=ScheduleSettings(n_workers=0, progress=False), log=lambda m: None)
    remote = run_chunks(fn, chunks, out_dir=tmp_path / "b", job_key="k",
                        settings=ScheduleSettings(scheduler=loopback_scheduler, progress=False),
                        log=lambda m: None)
    assert remote.n_computed == 6 and remote.where == loopback_scheduler
    a, b = merge_tables(local.paths), merge_tables(remote.paths)
    np.testing.assert_array_equal(a["t0_us"], b["t0_us"])
    np.testing.assert_array_equal(a["n"], b["n"])
    assert len(set(b["pid"].tolist()) - {os.getpid()}) >= 1


def test_failed_task_is_retried_on_cluster(rng, tmp_path, loopback_scheduler):
    t, chunks = _job(rng, 3)
    fails = tmp_path / "fails"
    fails.mkdir()
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US,
                           fail_dir=str(fails))
    res = run_chunks(fn, chunks, out_dir=tmp_path / "o", job_key="k",
                     settings=ScheduleSettings(scheduler=loopback_scheduler, retries=1, progress=False),
                     log=lambda m: None)
    assert res.n_computed == 3 and len(list(fails.iterdir())) == 3
    assert all(p.exists() for p in res.paths)


def test_failure_after_retries_is_a_cluster_error(rng, tmp_path):
    t, chunks = _job(rng, 2)
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US,
                           fail_dir=str(tmp_path))
    with pytest.raises(ClusterError, match="chunk 0 .* failed after 1 tries: RuntimeError"):
        run_chunks(fn, chunks, out_dir=tmp_path / "o", job_key="k",
                   settings=ScheduleSettings(n_workers=0, retries=0, progress=False), log=lambda m: None)


def test_local_cluster_default_path(rng, tmp_path):
    t, chunks = _job(rng, 2)
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US)
    messages = []
    res = run_chunks(fn, chunks, out_dir=tmp_path, job_key="k",
                     settings=ScheduleSettings(n_workers=1, progress=False), log=messages.append)
    assert res.where == "local:1 workers" and "dashboard: not served" in messages[0]
    assert res.dashboard is None  # served only when asked (schedule.dashboard)
    assert set(merge_tables(res.paths)["pid"].tolist()) != {os.getpid()}


def test_local_cluster_of_threads_runs_in_this_process(rng, tmp_path):
    """schedule.threads: one dask worker with n threads inside this process, same tables as in-process."""
    import threading

    t, chunks = _job(rng, 4)
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US, delay_s=0.2)
    seen = tmp_path / "threads.txt"

    def traced(chunk):  # dask ships a copy of the function even to threads: record in a file
        with open(seen, "a") as fh:
            fh.write(f"{threading.get_ident()}\n")
        return fn(chunk)

    res = run_chunks(traced, chunks, out_dir=tmp_path / "threads", job_key="k",
                     settings=ScheduleSettings(n_workers=2, threads=True, progress=False), log=lambda m: None)
    ref = run_chunks(fn, chunks, out_dir=tmp_path / "inproc", job_key="k",
                     settings=ScheduleSettings(n_workers=0, progress=False), log=lambda m: None)
    assert res.where == "local:2 threads" and res.dashboard is None
    got, want = merge_tables(res.paths), merge_tables(ref.paths)
    assert set(got["pid"].tolist()) == {os.getpid()}
    for k in ("t0_us", "n"):
        np.testing.assert_array_equal(got[k], want[k])
    idents = set(seen.read_text().split())
    assert str(threading.get_ident()) not in idents and len(idents) == 2  # two worker threads, not the caller's
    assert list(res.compile_stats) == ["worker-0"]


THREADS_AFTER_NUMBA = textwrap.dedent("""
    import functools, os, sys
    import numba
    sys.path.insert(0, {testdir!r})
    import chunkfns
    from evproc.cluster.partition import PartitionSettings, partition
    from evproc.cluster.schedule import ScheduleSettings, run_chunks
    numba.get_num_threads()  # numba's pool started with the machine's default, as a simulator run does
    before = dict(os.environ)
    t = chunkfns.synthetic_times(3, 0, 600_000, 20_000)
    chunks = partition(t_first_us=0, t_last_us=600_000, n_events=len(t), window_us=30_000,
                       step_us=10_000, settings=PartitionSettings(n_chunks=2))
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=30_000, step_us=10_000)
    run_chunks(fn, chunks, out_dir={out!r}, job_key="k",
               settings=ScheduleSettings(n_workers=2, threads=True, progress=False), log=lambda m: None)
    changed = sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k))
    assert not changed, changed
    add_one = numba.njit(lambda x: x + 1)  # a fresh compile re-reads NUMBA_* from the environment
    print(add_one(1))
""")


def test_threads_cluster_leaves_the_callers_environment_and_numba_working(tmp_path):
    """A local cluster of threads applies the worker environment to the caller's process for the run
    only; it once left NUMBA_NUM_THREADS=1 behind, and every later numba compile raised."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    out = subprocess.run([sys.executable, "-c", THREADS_AFTER_NUMBA.format(testdir=str(Path(__file__).parent),
                                                                          out=str(tmp_path / "out"))],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "2"


def test_other_job_key_starts_afresh(rng, tmp_path):
    t, chunks = _job(rng, 3)
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=WINDOW_US, step_us=STEP_US)
    quiet = ScheduleSettings(n_workers=0, progress=False)
    assert run_chunks(fn, chunks, out_dir=tmp_path, job_key="a", settings=quiet).n_computed == 3
    assert run_chunks(fn, chunks, out_dir=tmp_path, job_key="a", settings=quiet).n_skipped == 3
    assert run_chunks(fn, chunks, out_dir=tmp_path, job_key="b", settings=quiet).n_computed == 3


KILLED_RUN = textwrap.dedent("""
    import functools, sys
    import numpy as np
    sys.path.insert(0, {testdir!r})
    import chunkfns
    from evproc.cluster.partition import PartitionSettings, partition
    from evproc.cluster.schedule import ScheduleSettings, run_chunks
    t = chunkfns.synthetic_times(7, 0, 2_000_000, 20_000)
    chunks = partition(t_first_us=0, t_last_us=2_000_000, n_events=len(t), window_us=30_000,
                       step_us=10_000, settings=PartitionSettings(n_chunks=8))
    fn = functools.partial(chunkfns.window_counts, t=t, window_us=30_000, step_us=10_000, delay_s={delay})
    r = run_chunks(fn, chunks, out_dir={out!r}, job_key="kill-test",
                   settings=ScheduleSettings(n_workers=0, progress=False))
    print(r.n_computed, r.n_skipped)
""")


def test_killed_run_resumes_and_gives_same_files(tmp_path):
    testdir = str(Path(__file__).parent)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_RUN.format(testdir=testdir, out=str(out), delay=0.4)])
    deadline = time.monotonic() + 60
    while len(list((out / "chunks").glob("chunk-*.npz"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    done = len(list((out / "chunks").glob("chunk-*.npz")))
    assert 3 <= done < 8
    resumed = subprocess.run([sys.executable, "-c", KILLED_RUN.format(testdir=testdir, out=str(out), delay=0)],
                             capture_output=True, text=True, check=True)
    computed, skipped = map(int, resumed.stdout.split())
    assert skipped == done and computed == 8 - done
    fresh = tmp_path / "fresh"
    subprocess.run([sys.executable, "-c", KILLED_RUN.format(testdir=testdir, out=str(fresh), delay=0)],
                   check=True, capture_output=True)
    for i in range(8):
        (a,), (b,) = ((out / "chunks").glob(f"chunk-{i:06d}-*.npz")), ((fresh / "chunks").glob(f"chunk-{i:06d}-*.npz"))
        a, b = np.load(a), np.load(b)
        np.testing.assert_array_equal(a["t0_us"], b["t0_us"])
        np.testing.assert_array_equal(a["n"], b["n"])
    assert not list((out / "chunks").glob(".tmp-*"))


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux-only")
def test_local_workers_are_pinned_to_their_own_cpus(rng, tmp_path):
    """Each local worker runs on its own CPU (JAX sizes its thread pool by the affinity mask)."""
    _, chunks = _job(rng, 6)
    res = run_chunks(chunkfns.affinity, chunks, out_dir=tmp_path, job_key="pin",
                     settings=ScheduleSettings(n_workers=2, progress=False), log=lambda m: None)
    table = merge_tables(res.paths)
    by_pid = dict(zip(table["pid"].tolist(), table["mask"].tolist()))
    cpus = sorted(os.sched_getaffinity(0))
    assert all(bin(m).count("1") == 1 and m.bit_length() - 1 in cpus for m in by_pid.values())
    if len(cpus) >= 2 and len(by_pid) == 2:
        a, b = by_pid.values()
        assert a != b


@pytest.mark.parametrize("workers", [0, 1])
def test_data_error_is_not_retried(rng, tmp_path, workers):
    """An EvprocError (a damaged chunk) fails the same way every time: one try, its own message."""
    _, chunks = _job(rng, 1)
    calls = tmp_path / "calls"
    calls.mkdir()
    fn = functools.partial(chunkfns.damaged_input, call_dir=str(calls))
    with pytest.raises(StoreError, match=r"^/data/rec.zarr/events/t/c/0: crc32c checksum mismatch"):
        run_chunks(fn, chunks, out_dir=tmp_path / "o", job_key="k",
                   settings=ScheduleSettings(n_workers=workers, retries=2, progress=False), log=lambda m: None)
    assert len(list(calls.iterdir())) == 1
