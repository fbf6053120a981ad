"""Shared output folders, stuck resumes and bad arguments of ``evproc run`` (docs/reliability.md,
rows O1-O6 and A1-A5): each ends in one line and a non-zero exit, or recovers and says so."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import evproc
from evproc.errors import OutputError
from evproc.runlock import LOCK_NAME, RunLock

from helpers import cli, cli_run

sys.path.insert(0, str(Path(evproc.__file__).resolve().parent.parent / "tests" / "pipelines"))

FINAL = ("poses.parquet", "poses.tum", "run.json")


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    from simdata import simulated

    return simulated(tmp_path_factory.mktemp("sim"), "uvdar", 0.6)


def _config(sim: Path, out: Path, extra: str = "") -> Path:
    path = out.parent / f"{out.name}.yaml"
    path.write_text(f"recording: {sim / 'recording.zarr'}\ncamera: {sim / 'camchain.yaml'}\n"
                    f"marker: {sim / 'marker.yaml'}\npipeline: constellation\noutput: {out}\n"
                    f"schedule: {{n_workers: 0, progress: false}}\noutputs: {{keep_chunks: true}}\n{extra}")
    return path


def _error_line(done, *needles: str) -> str:
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("evproc run: error:"), done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _poses(out: Path) -> bytes:
    return (out / "poses.tum").read_bytes()


def test_o1_second_run_into_a_busy_folder_refuses_naming_the_holder(sim, tmp_path):
    """Was: the first run exited 0 having merged the other run's chunk files (0-1.1 s of the flight)."""
    out = tmp_path / "out"
    first = cli("run", str(_config(sim, out)), "--chunk-s", "0.2")
    deadline = time.monotonic() + 120
    while not (out / LOCK_NAME).exists():
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.02)
    # The holder is paused while the second run starts: a warm run of this short flight can end
    # before another process has imported evproc, and the lock must be held when it is looked at.
    os.kill(first.pid, signal.SIGSTOP)
    try:
        second = cli_run("run", str(_config(sim, out)), "--chunk-s", "0.1")
    finally:
        os.kill(first.pid, signal.SIGCONT)
    line = _error_line(second, "is in use by evproc run pid", str(first.pid), socket.gethostname())
    assert "--chunk-s" not in line
    stdout, stderr = first.communicate(timeout=600)
    assert first.returncode == 0, stderr
    assert "3 chunks computed, 0 resumed" in stdout
    assert not (out / LOCK_NAME).exists()
    summary = json.loads((out / "run.json").read_text())
    assert summary["windows"]["n_windows"] == 30  # the whole 0.6 s flight at 50 Hz, nothing merged in
    assert len(list((out / "chunks").glob("chunk-*.npz"))) == 3  # this job's three, none of the other's
    last_pose_s = float(_poses(out).decode().strip().splitlines()[-1].split()[0])
    assert last_pose_s > 0.4  # a pose from the last 0.2 s chunk (the yaw swing hides LEDs near its end)


def test_o2_o3_o4_truncated_chunk_leftovers_and_overwrite(sim, tmp_path):
    """Was: a traceback after computing everything, and --overwrite 'resumed 12 of 12' the same way."""
    out = tmp_path / "out"
    config = _config(sim, out)
    done = cli_run("run", str(config), "--chunk-s", "0.2", timeout_s=600)
    assert done.returncode == 0, done.stderr
    reference = _poses(out)
    for name in FINAL:  # as a run killed before its final outputs leaves it
        (out / name).unlink()
    shutil.rmtree(out / "detections.zarr")
    (victim,) = (out / "chunks").glob("chunk-000001-*.npz")
    victim.write_bytes(b"")
    leftovers = [out / ".tmp-poses.parquet-99999", out / "chunks" / ".tmp-chunk-000002.npz-99999"]
    for tmp in leftovers:
        tmp.write_bytes(b"half")
    (out / ".tmp-detections.zarr-99999").mkdir()
    done = cli_run("run", str(config), "--chunk-s", "0.2", timeout_s=600)
    assert done.returncode == 0, done.stderr
    assert f"{victim}: chunk file of an earlier run does not load" in done.stderr and "recomputing" in done.stderr
    assert "1 chunks computed, 2 resumed" in done.stdout
    assert not any(p.exists() for p in leftovers) and not (out / ".tmp-detections.zarr-99999").exists()
    assert f"{out / '.tmp-poses.parquet-99999'}: removed" in done.stderr
    assert _poses(out) == reference
    # --overwrite: nothing is resumed, even with every chunk file intact
    done = cli_run("run", str(config), "--chunk-s", "0.2", "--overwrite", timeout_s=600)
    assert done.returncode == 0, done.stderr
    assert "3 chunks computed, 0 resumed" in done.stdout
    assert _poses(out) == reference


def test_o5_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": pid, "host": socket.gethostname(), "started_utc": "x"}))
    said = []
    with RunLock(tmp_path, said.append) as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert said and f"pid {pid}" in said[0] and "taking over" in said[0]
    assert not (tmp_path / LOCK_NAME).exists()


def test_o6_lock_held_by_a_live_process_or_another_host_is_refused(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from evproc.runlock import RunLock
        lock = RunLock(Path({str(tmp_path)!r}), print)
        print("held", flush=True)
        sys.stdin.read()
        lock.release()
    """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(OutputError, match=rf"is in use by evproc run pid {holder.pid} on host "
                                              rf"{socket.gethostname()}"):
            RunLock(tmp_path, print)
    finally:
        holder.communicate("")
    assert holder.returncode == 0
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 1, "host": "elsewhere.example", "started_utc": "x"}))
    with pytest.raises(OutputError, match=r"locked by evproc run pid 1 on host elsewhere.example.*delete"):
        RunLock(tmp_path, print)


@pytest.mark.parametrize("flags,needle", [
    (("--scheduler", "foo"), "'foo' has no scheme"),
    (("--scheduler", "http://127.0.0.1:8786"), "scheme 'http' is not one of dask's"),
    (("--scheduler", "tcp://127.0.0.1:99999"), "port '99999' is not in 1..65535"),
    (("--chunk-s", "inf"), "chunk_s must be a finite number > 0 s, got inf"),
    (("--chunk-s", "nan"), "chunk_s must be a finite number > 0 s, got nan"),
])
def test_a1_a2_bad_arguments_are_one_line(sim, tmp_path, flags, needle):
    """Was: 43-52-line tracebacks, and 30 s of waiting for port 99999."""
    done = cli_run("run", str(_config(sim, tmp_path / "out")), *flags)
    _error_line(done, needle)
    assert not (tmp_path / "out" / "chunks").exists()


@pytest.mark.parametrize("extra,needle", [
    ("constellation: {window_us: 5000000}\n", "are longer than the 599998 us of recording"),
    ("constellation: {output_hz: 10000.0}\n", "put each event in 200 windows"),
    ("partition: {chunk_s: .inf}\n", "partition.chunk_s must be finite, got inf"),
])
def test_a3_a4_settings_that_would_run_for_hours(sim, tmp_path, extra, needle):
    done = cli_run("run", str(_config(sim, tmp_path / "out", extra)))
    _error_line(done, needle)
    assert not (tmp_path / "out" / "chunks").exists()


def test_a4_output_rate_above_the_event_rate(sim, tmp_path):
    from evproc.store import StoreWriter, open_store

    full = open_store(sim / "recording.zarr")
    sparse = full.read_range(0, full.n_events)
    keep = slice(0, None, 4000)  # ~440 events over the 0.6 s
    store = tmp_path / "sparse.zarr"
    with StoreWriter.create(store, width=full.width, height=full.height, source_name="s",
                            source_format="simulated") as w:
        w.append(type(sparse)(*(getattr(sparse, c)[keep] for c in ("t", "x", "y", "p"))))
    config = _config(sim, tmp_path / "out", "constellation: {output_hz: 1000.0}\n")
    config.write_text(config.read_text().replace(str(sim / "recording.zarr"), str(store)))
    _error_line(cli_run("run", str(config)), "an output rate above the event rate")


def test_a5_output_into_an_event_store_is_refused(sim, tmp_path):
    store = sim / "recording.zarr"
    before = sorted(p.name for p in store.iterdir())
    for out in (store, store / "out"):
        done = cli_run("run", "--recording", str(store), "--camera", str(sim / "camchain.yaml"), "--marker",
                       str(sim / "marker.yaml"), "-o", str(out), "--workers", "0")
        _error_line(done, "the zarr store", str(store))
    assert sorted(p.name for p in store.iterdir()) == before
