"""Damaged stores through the real CLI (docs/reliability.md, rows S1-S5): every case ends in one
line naming the file and a non-zero exit, where it used to read zeros or garbage with exit code 0.

One short simulated uvdar flight, re-chunked into 7 chunks per column so that single chunks can be
deleted or damaged as in the issue's 21-chunk store; each case works on its own copy.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import evproc
from evproc.store import StoreSettings, StoreWriter, open_store

from helpers import cli_run

sys.path.insert(0, str(Path(evproc.__file__).resolve().parent.parent / "tests" / "pipelines"))

CHUNK_EVENTS = 2**18


def _rechunk(src: Path, dst: Path, *, checksums: bool) -> Path:
    s = open_store(src)
    with StoreWriter.create(dst, width=s.width, height=s.height, source_name="sim", source_format="simulated",
                            settings=StoreSettings(chunk_events=CHUNK_EVENTS, checksums=checksums)) as w:
        for i0 in range(0, s.n_events, CHUNK_EVENTS):
            w.append(s.read_range(i0, i0 + CHUNK_EVENTS))
        w.append_triggers(s.triggers())
    return dst


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> dict[str, Path]:
    from simdata import simulated

    sim = simulated(tmp_path_factory.mktemp("sim"), "uvdar", 0.6)
    root = tmp_path_factory.mktemp("stores")
    return {"sim": sim, "crc": _rechunk(sim / "recording.zarr", root / "crc.zarr", checksums=True),
            "old": _rechunk(sim / "recording.zarr", root / "old.zarr", checksums=False)}


@pytest.fixture
def copy(scene, tmp_path):
    def make(kind: str = "crc") -> Path:
        return Path(shutil.copytree(scene[kind], tmp_path / f"{kind}.zarr"))
    return make


def _one_line_error(done, command: str, *needles: str) -> str:
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    err = done.stderr.strip().splitlines()
    assert len(err) >= 1 and "Traceback" not in done.stderr, done.stderr
    line = err[-1]  # the run prints its progress lines before it
    assert line.startswith(f"evproc {command}: error:"), done.stderr
    for needle in needles:
        assert needle in line, line
    return line


def _run(scene, store: Path, out: Path, *extra: str):
    sim = scene["sim"]
    return cli_run("run", "--recording", str(store), "--camera", str(sim / "camchain.yaml"), "--marker",
                   str(sim / "marker.yaml"), "-o", str(out), "--workers", "0", "--no-progress", *extra,
                   timeout_s=600)


def _flip(path: Path, at: int, n: int = 16) -> None:
    data = bytearray(path.read_bytes())
    data[at : at + n] = bytes(b ^ 0xFF for b in data[at : at + n])
    path.write_bytes(bytes(data))


def test_s1_deleted_event_chunk(scene, copy, tmp_path):
    store = copy()
    victim = store / "events" / "x" / "c" / "3"
    victim.unlink()
    _one_line_error(cli_run("info", str(store)), "info", str(victim), "missing")
    _one_line_error(_run(scene, store, tmp_path / "out"), "run", str(victim), "missing")
    assert not (tmp_path / "out" / "poses.parquet").exists()


def test_s2_flipped_bytes_in_an_event_chunk(scene, copy, tmp_path):
    store = copy()
    victim = store / "events" / "x" / "c" / "2"
    _flip(victim, victim.stat().st_size // 2)
    assert cli_run("info", str(store)).returncode == 0  # plain info reads no event chunk
    _one_line_error(cli_run("info", "--verify", str(store)), "info", str(victim), "crc32c checksum mismatch")
    _one_line_error(_run(scene, store, tmp_path / "out"), "run", str(victim), "crc32c checksum mismatch")
    assert not (tmp_path / "out" / "poses.parquet").exists()


def test_s3_deleted_index_chunk(scene, copy, tmp_path):
    store = copy()
    victim = store / "index" / "ms_to_idx" / "c" / "0"
    victim.unlink()
    _one_line_error(cli_run("info", str(store)), "info", str(victim), "missing")
    _one_line_error(_run(scene, store, tmp_path / "out"), "run", str(victim), "missing")


@pytest.mark.parametrize("kind", ["crc", "old"])
def test_s4_flipped_blosc_header_partial_read_is_not_retried(scene, copy, tmp_path, kind):
    """Chunk windows read parts of chunks; the error is the store's, once, not 'failed after 3 tries'."""
    store = copy(kind)
    victim = store / "events" / "t" / "c" / "1"
    _flip(victim, 4, 12)
    want = "crc32c checksum mismatch" if kind == "crc" else "corrupt chunk of events/t (blosc header says"
    line = _one_line_error(_run(scene, store, tmp_path / "out", "--chunk-s", "0.2"), "run", str(victim), want)
    assert "tries" not in line and "SystemError" not in line


def test_s5_store_without_checksums_still_runs_and_says_unverified(scene, copy, tmp_path):
    store = copy("old")
    done = cli_run("info", "--verify", str(store))
    assert done.returncode == 0, done.stderr
    assert "UNVERIFIED" in done.stdout
    victim = store / "events" / "y" / "c" / "4"
    victim.unlink()
    _one_line_error(cli_run("info", str(store)), "info", str(victim), "missing")


def test_damage_in_range_of_an_old_store_is_what_checksums_add(scene, copy):
    """Documented limit: without crc32c, a decodable frame of wrong in-range values reads."""
    from numcodecs import Blosc

    store = copy("old")
    victim = store / "events" / "x" / "c" / "1"
    s = open_store(store)
    x = s.read_range(CHUNK_EVENTS, 2 * CHUNK_EVENTS).x.copy()
    x[:100] = 7
    victim.write_bytes(Blosc(cname="lz4", clevel=5, shuffle=Blosc.BITSHUFFLE, typesize=2).encode(x))
    assert np.all(open_store(store).read_range(CHUNK_EVENTS, CHUNK_EVENTS + 100).x == 7)
