"""SIGKILL ``evproc run`` half-way and kill a dask worker mid-run: outputs byte-identical to a clean run.

``evproc run`` writes one atomic file per finished chunk under OUT/chunks/ and the final outputs
only at the end (cluster/schedule.py, evproc/outputs.py). Killing the whole run once some chunks
are done must leave no final output behind, and the rerun must resume those chunks and produce
the uninterrupted run's bytes. Killing one worker process of a real LocalCluster must be survived
by the scheduler (the nanny restarts the worker, the task is retried) with the same bytes.
Slow (several whole pipeline runs): ``pytest -m slow tests/reliability/test_kill_run.py``.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import psutil
import pytest

import evproc

from helpers import cli, cli_run, tree_digest

sys.path.insert(0, str(Path(evproc.__file__).resolve().parent.parent / "tests" / "pipelines"))

pytestmark = pytest.mark.slow

FINAL = ("poses.parquet", "poses.tum", "run.json")


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    from simdata import simulated

    return simulated(tmp_path_factory.mktemp("sim"), "uvdar", 1.2)


def _config(scene: Path, root: Path, name: str, workers: int) -> Path:
    path = root / f"{name}.yaml"
    path.write_text(f"recording: {scene / 'recording.zarr'}\ncamera: {scene / 'camchain.yaml'}\n"
                    f"marker: {scene / 'marker.yaml'}\npipeline: constellation\noutput: {root / name}\n"
                    f"schedule: {{n_workers: {workers}, progress: false}}\npartition: {{n_chunks: 6}}\n")
    return path


def _outputs(out: Path) -> dict[str, object]:
    """Every output file's digest; run.json as data without the schedule it ran under."""
    digests = tree_digest(out)
    summary = json.loads((out / "run.json").read_text())
    summary["config"].pop("schedule", None)
    summary["config"].pop("output", None)
    summary.pop("jax_compilation_cache", None)  # how this run compiled, like the schedule
    digests["run.json"] = summary
    return digests


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory) -> dict[str, object]:
    root = tmp_path_factory.mktemp("ref")
    done = cli_run("run", str(_config(scene, root, "ref", 0)), timeout_s=900)
    assert done.returncode == 0, done.stderr
    return _outputs(root / "ref")


def _wait_for_chunks(out: Path, n: int, proc, timeout_s: float = 600) -> None:
    deadline = time.monotonic() + timeout_s
    while len(list((out / "chunks").glob("chunk-*.npz"))) < n:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.05)


def test_sigkill_run_half_way_then_resume(scene, reference, tmp_path):
    config = _config(scene, tmp_path, "out", 0)
    out = tmp_path / "out"
    proc = cli("run", str(config))
    _wait_for_chunks(out, 3, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert not any((out / name).exists() for name in FINAL), "a killed run left final outputs"
    done = cli_run("run", str(config), timeout_s=900)
    assert done.returncode == 0, done.stderr
    assert " 0 resumed" not in done.stdout, done.stdout
    assert _outputs(out) == reference


def test_killed_dask_worker_is_survived(scene, reference, tmp_path):
    config = _config(scene, tmp_path, "out", 2)
    out = tmp_path / "out"
    proc = cli("run", str(config))
    _wait_for_chunks(out, 1, proc)
    # Workers are forked from the fork server (the same command line as it), or spawned.
    started = [p for p in psutil.Process(proc.pid).children(recursive=True)
               if any(k in " ".join(p.cmdline()) for k in ("spawn_main", "forkserver"))]
    servers = {p.pid for p in started if p.ppid() == proc.pid and "forkserver" in " ".join(p.cmdline())}
    workers = [p for p in started if "resource_tracker" not in " ".join(p.cmdline()) and p.pid not in servers]
    assert workers, "no worker processes found"
    victim = max(workers, key=lambda p: p.memory_info().rss)  # a worker that has loaded the pipeline
    victim.send_signal(signal.SIGKILL)
    assert len(list((out / "chunks").glob("chunk-*.npz"))) < 6 and proc.poll() is None, "killed too late"
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr
    assert _outputs(out) == reference
