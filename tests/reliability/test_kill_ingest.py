"""SIGKILL ``evproc ingest`` at random points: never a complete-looking partial store; reruns identical.

The reference is one uninterrupted ingest. Each attempt is killed after a random delay drawn over
the reference's own wall time (so kills land in start-up, decoding, chunk writing and finalize);
after every kill the output path must either not exist or be a store that ``open_store`` accepts
and that equals the reference file for file. A last uninterrupted rerun must then give the
reference's bytes exactly (zarr chunk files, zarr.json metadata and attributes).
"""

from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from evproc.errors import StoreError
from evproc.store import open_store

from helpers import cli, cli_run, tree_digest, write_evt3

INGEST_FLAGS = ("--no-progress", "--chunk-events", "65536")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, Path, float]:
    root = tmp_path_factory.mktemp("kill-ingest")
    src = write_evt3(root / "rec.raw", 600_000, seed=11)
    ref = root / "ref.zarr"
    start = time.perf_counter()
    done = cli_run("ingest", str(src), "-o", str(ref), *INGEST_FLAGS)
    assert done.returncode == 0, done.stderr
    return src, ref, time.perf_counter() - start


def _check_after_kill(out: Path, ref_digest: dict[str, str]) -> str:
    """What the kill left: 'absent' or 'complete' (then identical to the reference)."""
    if not out.exists():
        return "absent"
    store = open_store(out)  # StoreIncompleteError here would be the bug this test is for
    assert store.attrs["complete"] is True
    assert tree_digest(out) == ref_digest
    return "complete"


def _kill_attempts(src: Path, root: Path, ref_digest, delays_s) -> list[str]:
    """One killed ingest per delay, each into a fresh output path (overwrite is tested below)."""
    outcomes = []
    for k, delay_s in enumerate(delays_s):
        out = root / f"out{k}.zarr"
        proc = cli("ingest", str(src), "-o", str(out), *INGEST_FLAGS)
        time.sleep(delay_s)
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        outcomes.append(_check_after_kill(out, ref_digest))
        # Whatever the killed process left beside the output must not pass for a store either.
        for partial in root.glob(f".{out.name}.partial-*"):
            with pytest.raises(StoreError):
                open_store(partial)
    return outcomes


def _rerun_matches(src: Path, out: Path, ref: Path) -> None:
    done = cli_run("ingest", str(src), "-o", str(out), "--overwrite", *INGEST_FLAGS)
    assert done.returncode == 0, done.stderr
    assert tree_digest(out) == tree_digest(ref)
    a, b = open_store(out), open_store(ref)
    assert a.attrs == b.attrs
    ea, eb = a.read_range(0, a.n_events), b.read_range(0, b.n_events)
    for name in ("t", "x", "y", "p"):
        np.testing.assert_array_equal(getattr(ea, name), getattr(eb, name))


def test_sigkill_ingest_never_leaves_a_complete_partial_store(recording, tmp_path, rng):
    src, ref, wall_s = recording
    outcomes = _kill_attempts(src, tmp_path, tree_digest(ref), rng.uniform(0.4, 0.95, 2) * wall_s)
    assert set(outcomes) <= {"absent", "complete"}
    _rerun_matches(src, tmp_path / "out0.zarr", ref)


@pytest.mark.slow
def test_sigkill_ingest_many_times(recording, tmp_path, rng):
    src, ref, wall_s = recording
    outcomes = _kill_attempts(src, tmp_path, tree_digest(ref), rng.uniform(0.05, 1.1, 10) * wall_s)
    assert set(outcomes) <= {"absent", "complete"}
    for k in range(len(outcomes)):
        _rerun_matches(src, tmp_path / f"out{k}.zarr", ref)


class _Killed(BaseException):
    """Stands for the SIGKILL that stops a process inside shutil.rmtree."""


def test_overwrite_killed_while_deleting_the_old_store(recording, tmp_path, monkeypatch):
    import evproc.ingest

    src, ref, _ = recording
    out = tmp_path / "out.zarr"
    assert cli_run("ingest", str(src), "-o", str(out), *INGEST_FLAGS).returncode == 0
    real_rmtree = shutil.rmtree

    def rmtree_killed_half_way(path, *args, **kwargs):
        # The old store is deleted either in place or after being moved aside (".out.zarr.trash-PID").
        if Path(path) != out and not Path(path).name.startswith(".out.zarr.trash-"):
            return real_rmtree(path, *args, **kwargs)
        # rmtree visits entries in directory order; here events/t/c/ (the chunks) come first.
        real_rmtree(Path(path) / "events" / "t" / "c")
        raise _Killed

    monkeypatch.setattr(evproc.ingest.shutil, "rmtree", rmtree_killed_half_way)
    with pytest.raises(_Killed):
        evproc.ingest.ingest([src], out, overwrite=True, progress=False)
    monkeypatch.undo()
    try:
        store = open_store(out)
    except StoreError:
        return  # refusing the half-deleted store is right
    events = store.read_range(0, store.n_events)
    np.testing.assert_array_equal(events.t, open_store(ref).read_range(0, store.n_events).t)


def test_killed_ingest_leaves_no_stale_partial_directory(recording, tmp_path):
    src, ref, wall_s = recording
    out = tmp_path / "out.zarr"
    proc = cli("ingest", str(src), "-o", str(out), *INGEST_FLAGS)
    deadline = time.monotonic() + 2 * wall_s + 10
    while not list(tmp_path.glob(".out.zarr.partial-*")) and time.monotonic() < deadline:
        time.sleep(0.05)  # kill only once the partial store exists
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    done = cli_run("ingest", str(src), "-o", str(out), "--overwrite", *INGEST_FLAGS)
    assert done.returncode == 0, done.stderr
    assert list(tmp_path.glob(".out.zarr.partial-*")) == []
