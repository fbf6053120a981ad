"""HDF5 readers (DSEC and Prophesee layouts): conformance, t_offset, missing ECF codec."""

from __future__ import annotations

import h5py
import hdf5plugin
import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events

from evproc.errors import DecodeError
from evproc.events import Events
from evproc.io.hdf5 import ECF_FILTER_ID, DsecHdf5Reader, PropheseeHdf5Reader

CD_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
TRIG_DTYPE = np.dtype([("p", "<i2"), ("id", "<i2"), ("t", "<i8")])


def write_dsec(path, events, t_offset_us: int):
    """A DSEC events.h5 as the DSEC tools write it: blosc-zstd, t relative to t_offset, ms_to_idx."""
    blosc = hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.SHUFFLE)
    rel = events.t - t_offset_us
    with h5py.File(path, "w") as f:
        f.create_dataset("events/t", data=rel.astype(np.uint32), chunks=(min(997, len(events)),), **blosc)
        for k in "xy":
            f.create_dataset(f"events/{k}", data=getattr(events, k), chunks=(min(997, len(events)),), **blosc)
        f.create_dataset("events/p", data=events.p, chunks=(min(997, len(events)),), **blosc)
        ms = np.searchsorted(rel, np.arange(0, rel[-1] // 1000 + 1) * 1000)
        f.create_dataset("ms_to_idx", data=ms.astype(np.uint64))
        f.create_dataset("t_offset", data=np.int64(t_offset_us))
    return path


def write_prophesee(path, events, triggers, width, height, *, ecf_flag=False):
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = f"{width}x{height}"
        f.attrs["format"] = "EVT3"
        cd = np.empty(len(events), CD_DTYPE)
        cd["x"], cd["y"], cd["p"], cd["t"] = events.x, events.y, events.p, events.t
        if ecf_flag:
            # Declare the ECF filter as optional: HDF5 skips it on write, so the file can be made here,
            # but a reader must still refuse it as Metavision files carry ECF-compressed chunks.
            dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            dcpl.set_chunk((1024,))
            dcpl.set_filter(ECF_FILTER_ID, h5py.h5z.FLAG_OPTIONAL)
            space = h5py.h5s.create_simple((len(cd),), (h5py.h5s.UNLIMITED,))
            grp = f.create_group("CD")
            dsid = h5py.h5d.create(grp.id, b"events", h5py.h5t.py_create(CD_DTYPE), space, dcpl=dcpl)
            h5py.Dataset(dsid)[...] = cd
        else:
            f.create_dataset("CD/events", data=cd, chunks=(min(1024, len(cd)),), maxshape=(None,), compression="gzip")
        tr = np.empty(len(triggers), TRIG_DTYPE)
        tr["p"], tr["id"], tr["t"] = triggers.value, triggers.id, triggers.t
        f.create_dataset("EXT_TRIGGER/events", data=tr, chunks=True, maxshape=(None,))
    return path


class TestDsecConformance(ReaderConformance):
    reader_cls = DsecHdf5Reader
    skip_recovers_truncation = False

    def write_file(self, tmp_path, events, triggers, width, height):
        return write_dsec(tmp_path / "events.h5", events, int(events.t[0]) - 7)


class TestPropheseeConformance(ReaderConformance):
    reader_cls = PropheseeHdf5Reader
    skip_recovers_truncation = False

    def write_file(self, tmp_path, events, triggers, width, height):
        return write_prophesee(tmp_path / "rec.hdf5", events, triggers, width, height)


def test_dsec_t_offset_added(tmp_path, rng):
    events = random_events(rng, 2000, 640, 480, t0_us=50_000_000_000)
    path = write_dsec(tmp_path / "e.h5", events, t_offset_us=49_999_000_000)
    with DsecHdf5Reader(path) as r:
        got = Events.concatenate([e for e, _ in r.chunks()])
    np.testing.assert_array_equal(got.t, events.t)
    np.testing.assert_array_equal(canonical(got), canonical(events))


def test_ecf_missing_is_named(tmp_path, rng):
    events = random_events(rng, 3000, 640, 480)
    from evproc.events import Triggers

    path = write_prophesee(tmp_path / "ecf.hdf5", events, Triggers.empty(), 640, 480, ecf_flag=True)
    assert not h5py.h5z.filter_avail(ECF_FILTER_ID)
    # 14-byte packed records cannot be ECF's 16-byte EventCD: named, not misread (readable ECF files,
    # the plugin-missing message for ECF behind other filters: tests/io/test_ecf.py).
    with pytest.raises(DecodeError, match=r"ecf\.hdf5: /CD/events is ECF-compressed but its record type"):
        PropheseeHdf5Reader(path)


def test_not_hdf5_and_missing_fields(tmp_path):
    (tmp_path / "a.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    with pytest.raises(DecodeError, match="not a readable HDF5"):
        DsecHdf5Reader(tmp_path / "a.h5")
    with h5py.File(tmp_path / "b.hdf5", "w") as f:
        f.create_dataset("CD/events", data=np.zeros(3, [("x", "u2"), ("t", "i8")]))
    with pytest.raises(DecodeError, match="expected x, y, p, t"):
        PropheseeHdf5Reader(tmp_path / "b.hdf5")
    assert not DsecHdf5Reader.sniff(tmp_path / "b.hdf5", (tmp_path / "b.hdf5").read_bytes()[:64])
