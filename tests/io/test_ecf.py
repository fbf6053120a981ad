"""ECF (Prophesee's HDF5 event codec) decoded without the plugin: the numba kernel against the
literal encoder/decoder written from prophesee-ai/hdf5_ecf's ecf_codec.cpp, on fresh random events
in every layout, and Metavision-like HDF5 files whose /CD/events chunks are ECF buffers."""

from __future__ import annotations

import ecf_reference
import h5py
import numpy as np
import pytest

from evproc.errors import DecodeError
from evproc.events import Events, Triggers
from evproc.io import ecf
from evproc.io.hdf5 import ECF_EVENT_DTYPE, ECF_FILTER_ID, PropheseeHdf5Reader

MODES = ["ys_xs_ps", "xs_ps", "masked", "auto"]


def _events(rng, n, width=1280, height=720, burst=False):
    """Events with non-decreasing t: steps from 0 to beyond a nibble and rare long jumps; with
    ``burst`` many share a row and neighbouring columns (what the masked layout packs)."""
    steps = rng.choice([0, 0, 0, 1, 2, 14, 15, 16, 300, 70_000], n, p=[.3, .2, .1, .1, .1, .05, .05, .04, .04, .02])
    t = 1_000_000 + np.cumsum(steps)
    if burst:
        y = np.repeat(rng.integers(0, height, n // 40 + 1), 40)[:n]
        x = (rng.integers(0, width - 100, n // 8 + 1).repeat(8)[:n] + np.tile(np.arange(8), n // 8 + 1)[:n])
    else:
        x, y = rng.integers(0, width, n), rng.integers(0, height, n)
    p = rng.integers(0, 2, n) if not burst else np.repeat(rng.integers(0, 2, n // 200 + 1), 200)[:n]
    return t, x, y, p


def _kernel(buf: bytes):
    t, x, y, p, n, err, _ = ecf.decode_chunk(np.frombuffer(buf, np.uint8))
    assert err == ecf.ERR_NONE
    return t[:n], x[:n], y[:n], p[:n]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n", [1, 3, 4, 5, 31, 32, 200, 4001, 65535])
@pytest.mark.parametrize("burst", [False, True])
def test_kernel_matches_the_literal_codec(rng, mode, n, burst):
    if n == 65535 and not burst and mode != "auto":
        pytest.skip("one full-size buffer per layout is enough")
    t, x, y, p = _events(rng, n, burst=burst)
    buf = ecf_reference.encode(t, x, y, p, mode)
    got = _kernel(buf)
    for a, want in zip(got, (t, x, y, p)):
        np.testing.assert_array_equal(a, want)
    ref = ecf_reference.decode(buf)
    for a, want in zip(got, ref):
        np.testing.assert_array_equal(a, want)


def test_corrupt_buffers_are_errors_not_reads_past_the_end(rng):
    t, x, y, p = _events(rng, 3000, burst=True)
    for mode in ("ys_xs_ps", "xs_ps", "masked"):
        buf = ecf_reference.encode(t, x, y, p, mode)
        for cut in (0, 5, 13, len(buf) // 2, len(buf) - 1):
            *_, n, err, offset = ecf.decode_chunk(np.frombuffer(buf[:cut], np.uint8))
            assert err == ecf.ERR_TRUNCATED and n == 0 and offset <= cut
    too_many = (70_000 << 2).to_bytes(4, "little") + bytes(20)
    assert ecf.decode_chunk(np.frombuffer(too_many, np.uint8))[5] == ecf.ERR_TOO_MANY
    run = (3 << 2).to_bytes(4, "little") + bytes(8) + bytes([0x05])  # a time run of 5 for 3 events
    assert ecf.decode_chunk(np.frombuffer(run, np.uint8))[5] == ecf.ERR_RUN
    for seed in range(200):  # random bytes after a sane header: an error code or events, never a crash
        junk = np.random.default_rng(seed).integers(0, 256, 64, dtype=np.uint8)
        junk[:4] = np.frombuffer((20 << 2).to_bytes(4, "little"), np.uint8)
        ecf.decode_chunk(junk)


def write_ecf_hdf5(path, t, x, y, p, chunk, *, mode="auto", dtype=ECF_EVENT_DTYPE, extra_filter=False,
                   triggers=None):
    """A Metavision-like .hdf5: /CD/events chunked, ECF as its filter, each chunk an ECF buffer."""
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = "1280x720"
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_chunk((chunk,))
        if extra_filter:
            dcpl.set_shuffle()
        dcpl.set_filter(ECF_FILTER_ID, h5py.h5z.FLAG_OPTIONAL)
        space = h5py.h5s.create_simple((len(t),), (h5py.h5s.UNLIMITED,))
        grp = f.create_group("CD")
        dset = h5py.Dataset(h5py.h5d.create(grp.id, b"events", h5py.h5t.py_create(dtype), space, dcpl=dcpl))
        for i0 in range(0, len(t), chunk):
            s = slice(i0, i0 + chunk)
            dset.id.write_direct_chunk((i0,), ecf_reference.encode(t[s], x[s], y[s], p[s], mode), filter_mask=0)
        if triggers is not None:
            tr = np.empty(len(triggers), [("p", "<i2"), ("id", "<i2"), ("t", "<i8")])
            tr["p"], tr["id"], tr["t"] = triggers.value, triggers.id, triggers.t
            f.create_dataset("EXT_TRIGGER/events", data=tr)
    return path


@pytest.mark.parametrize("mode", ["ys_xs_ps", "xs_ps", "masked"])
def test_ecf_hdf5_file_reads_without_the_plugin(tmp_path, rng, mode):
    assert not h5py.h5z.filter_avail(ECF_FILTER_ID)
    t, x, y, p = _events(rng, 10_000, burst=mode == "masked")
    tr = Triggers.from_arrays(np.sort(rng.integers(t[0], t[-1], 7)), np.zeros(7, int), np.arange(7) % 2)
    path = write_ecf_hdf5(tmp_path / "rec.hdf5", t, x, y, p, 4096, mode=mode, triggers=tr)
    with PropheseeHdf5Reader(path) as r:
        assert (r.width, r.height) == (1280, 720)
        parts = list(r.chunks())
    got = Events.concatenate([e for e, _ in parts])
    np.testing.assert_array_equal(got.t, t)
    np.testing.assert_array_equal(got.x, x)
    np.testing.assert_array_equal(got.y, y)
    np.testing.assert_array_equal(got.p, p)
    np.testing.assert_array_equal(Triggers.concatenate([g for _, g in parts]).t, tr.t)


def test_ecf_files_that_cannot_be_read_say_why(tmp_path, rng):
    t, x, y, p = _events(rng, 3000)
    packed = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])  # 14 bytes: not EventCD
    path = write_ecf_hdf5(tmp_path / "packed.hdf5", t, x, y, p, 1024, dtype=packed)
    with pytest.raises(DecodeError, match="ECF-compressed but its record type"):
        PropheseeHdf5Reader(path)
    path = write_ecf_hdf5(tmp_path / "shuffled.hdf5", t, x, y, p, 1024, extra_filter=True)
    with pytest.raises(DecodeError, match=r"shuffled\.hdf5: /CD/events is ECF-compressed: ECF codec not available"):
        PropheseeHdf5Reader(path)
    path = write_ecf_hdf5(tmp_path / "cut.hdf5", t, x, y, p, 1024)
    with h5py.File(path, "r+") as f:
        good = f["CD/events"].id.read_direct_chunk((1024,))[1]
        f["CD/events"].id.write_direct_chunk((1024,), good[: len(good) // 2], filter_mask=0)
    with PropheseeHdf5Reader(path) as r, pytest.raises(DecodeError, match=r"chunk 1 \(events 1024\.\.2047\).*truncated"):
        list(r.chunks())
