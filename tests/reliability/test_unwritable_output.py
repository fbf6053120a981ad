"""Disk full and unwritable outputs: one clear line on stderr, non-zero exit, inputs untouched.

Tests run as root here, so ``chmod`` stops nothing: the cases use a regular file where a directory
is expected, a read-only tmpfs mount, a 1 MiB tmpfs that fills up (ENOSPC), and /proc. The mount
cases are skipped where ``mount`` is not permitted (not root, or no CAP_SYS_ADMIN).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from helpers import cli_run, tree_digest, write_evt3


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("unwritable")
    return write_evt3(root / "rec.raw", 400_000, seed=5)  # ~1.6 MiB: overflows a 1 MiB disk


@pytest.fixture
def mount_tmpfs(tmp_path):
    mounted = []

    def mount(options: str) -> Path:
        where = tmp_path / f"mnt{len(mounted)}"
        where.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounted.append(where)
        return where

    yield mount
    for where in reversed(mounted):
        subprocess.run(["umount", "-l", str(where)], check=False)


def _ingest_fails_cleanly(source: Path, out: Path) -> str:
    before = tree_digest(source.parent)
    done = cli_run("ingest", str(source), "-o", str(out), "--no-progress")
    assert done.returncode != 0
    err = done.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("evproc ingest: error:"), err
    assert "Traceback" not in done.stderr
    assert tree_digest(source.parent) == before  # inputs untouched
    assert not out.exists() or not (out / "zarr.json").exists()
    return err


def test_output_under_a_regular_file(source, tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    err = _ingest_fails_cleanly(source, blocker / "out.zarr")
    assert "not-a-dir" in err
    assert blocker.read_text() == "x"


def test_output_in_proc(source):
    _ingest_fails_cleanly(source, Path("/proc/evproc-out.zarr"))


def test_read_only_filesystem(source, mount_tmpfs):
    ro = mount_tmpfs("size=1m,ro")
    err = _ingest_fails_cleanly(source, ro / "out.zarr")
    assert "Read-only" in err or "read-only" in err


def test_disk_full_leaves_nothing_behind(source, mount_tmpfs):
    full = mount_tmpfs("size=1m")
    err = _ingest_fails_cleanly(source, full / "out.zarr")
    assert "space" in err.lower(), err
    assert list(full.iterdir()) == []  # the partial store was removed, freeing the disk


def test_run_output_unwritable(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    config = tmp_path / "run.yaml"
    config.write_text("recording: rec.zarr\ncamera: cam.yaml\nmarker: marker.yaml\npipeline: constellation\n"
                      f"output: {blocker / 'out'}\n")
    done = cli_run("run", str(config))
    assert done.returncode != 0
    err = done.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("evproc run: error:"), err
    assert blocker.read_text() == "x"
