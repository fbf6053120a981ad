"""Shared by the reliability tests: CLI subprocesses, file-tree digests, small recordings."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from evproc.events import Events, Triggers
from evproc.io.evt3_writer import Evt3Writer

WIDTH, HEIGHT = 640, 480


def cli(*args: str, **kwargs) -> subprocess.Popen:
    """``evproc ARGS`` as a child process (stdout/stderr captured)."""
    env = dict(os.environ, PYTHONHASHSEED="0", JAX_PLATFORMS="cpu")
    return subprocess.Popen([sys.executable, "-m", "evproc.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kwargs)


def cli_run(*args: str, timeout_s: float = 120) -> subprocess.CompletedProcess:
    proc = cli(*args)
    out, err = proc.communicate(timeout=timeout_s)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, keyed by relative path (directories implied)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def write_evt3(path: Path, n_events: int, seed: int) -> Path:
    """An EVT 3.0 file of ``n_events`` random events (plus a few triggers), written in batches."""
    rng = np.random.default_rng(seed)
    per_batch = 500_000
    t0 = 0
    with Evt3Writer(path, width=WIDTH, height=HEIGHT) as w:
        for start in range(0, n_events, per_batch):
            n = min(per_batch, n_events - start)
            t = t0 + np.sort(rng.integers(0, n // 20 + 1, n))  # ~20 events/us, like a busy sensor
            t0 = int(t[-1])
            events = Events.from_arrays(t, rng.integers(0, WIDTH, n), rng.integers(0, HEIGHT, n),
                                        rng.integers(0, 2, n))
            w.write(events, Triggers.from_arrays(t[:3], [0, 0, 0], [1, 0, 1]))
    return path
