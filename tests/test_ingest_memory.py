"""Peak memory of a whole `ingest` process does not grow with the size of the recording."""

from __future__ import annotations

import numpy as np
import pytest
from ingest_peak import ingest_peak_mib

from evproc.events import Events
from evproc.io.evt3_writer import Evt3Writer
from evproc.io.raw_header import read_header

WRAP_US = 1 << 24
BATCH_EVENTS = 1 << 22
MIB = 1 << 20


def _repeated_recording(tmp_path, rng, repeats: int):
    """An EVT 3.0 file of ``repeats`` copies of one 24-bit time period (16.78 s) of random events.

    Each copy starts again at TIME_HIGH 0, which the decoder counts as one wrap, so the file is one
    valid recording with t running on across copies, written in seconds at any size."""
    one = tmp_path / "one.raw"
    t = np.sort(rng.integers(0, WRAP_US - 4096, BATCH_EVENTS))
    with Evt3Writer(one, width=1280, height=720) as w:
        w.write(Events.from_arrays(t, rng.integers(0, 1280, t.size), rng.integers(0, 720, t.size),
                                   rng.integers(0, 2, t.size)))
    raw = one.read_bytes()
    offset = read_header(one).data_offset
    path = tmp_path / f"rec{repeats}.raw"
    with path.open("wb") as fh:
        fh.write(raw[:offset])
        for _ in range(repeats):
            fh.write(raw[offset:])
    return path, int(t[-1]) + (repeats - 1) * WRAP_US



@pytest.mark.slow
def test_ingest_peak_memory_independent_of_file_size(tmp_path, rng):
    from evproc.store import open_store

    small, _ = _repeated_recording(tmp_path, rng, 4)    # 16 Mi events, ~85 MB: more than one 64 MiB read
    big, t_last = _repeated_recording(tmp_path, rng, 16)  # 64 Mi events, ~340 MB
    peak_small, n_small = ingest_peak_mib(small, tmp_path / "small.zarr")
    peak_big, n_big = ingest_peak_mib(big, tmp_path / "big.zarr")
    assert int(n_small) == 4 * BATCH_EVENTS and int(n_big) == 16 * BATCH_EVENTS
    store = open_store(tmp_path / "big.zarr")
    assert store.n_events == 16 * BATCH_EVENTS and store.t_last_us == t_last
    assert peak_big < 1024, f"ingest of a {big.stat().st_size / MIB:.0f} MiB file peaked at {peak_big:.0f} MiB"
    # 4x the file, same memory: only the two read buffers and the in-flight chunks are held.
    assert peak_big < peak_small + 64, f"peak RSS {peak_small:.0f} MiB -> {peak_big:.0f} MiB for 4x the file"
