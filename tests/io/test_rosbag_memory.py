"""Peak memory of a whole bag ingest does not grow with the bag's size (slow: writes ~250 MB)."""

from __future__ import annotations

import numpy as np
import pytest
from bag_samples import event_packet, typestore
from ingest_peak import ingest_peak_mib
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

from evproc.events import Events
from evproc.io.evt3_writer import Evt3Writer
from evproc.io.raw_header import read_header

PACKET_BYTES = 64 * 1024
WRAP_US = 1 << 24


def _bag(tmp_path, rng, repeats: int):
    """A mcap bag of ``repeats`` 24-bit periods of the same EVT 3.0 events, cut into 64 KiB packets."""
    one = tmp_path / "one.raw"
    if not one.exists():
        t = np.sort(rng.integers(0, WRAP_US - 4096, 1 << 22))
        with Evt3Writer(one, width=1280, height=720) as w:
            w.write(Events.from_arrays(t, rng.integers(0, 1280, t.size), rng.integers(0, 720, t.size),
                                       rng.integers(0, 2, t.size)))
    payload = one.read_bytes()[read_header(one).data_offset:]
    ts = typestore(False)
    path = tmp_path / f"bag{repeats}"
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/cam/events", "event_camera_msgs/msg/EventPacket", typestore=ts)
        k = 0
        for _ in range(repeats):
            for a in range(0, len(payload), PACKET_BYTES):
                msg = event_packet(ts, 10**18 + k * 10**6, payload[a : a + PACKET_BYTES], width=1280, height=720)
                w.write(conn, 10**18 + k * 10**6, ts.serialize_cdr(msg, "event_camera_msgs/msg/EventPacket"))
                k += 1
    return path


@pytest.mark.slow
def test_bag_ingest_peak_memory_independent_of_bag_size(tmp_path, rng):
    small, big = _bag(tmp_path, rng, 2), _bag(tmp_path, rng, 12)
    peak_small, n_small = ingest_peak_mib(small, tmp_path / "small.zarr")
    peak_big, n_big = ingest_peak_mib(big, tmp_path / "big.zarr")
    assert int(n_big) == 6 * int(n_small) == 12 * (1 << 22)
    # Measured: 441 MiB peak for the 46 MiB bag and for the 277 MiB bag.
    assert peak_big < peak_small + 48, (peak_small, peak_big)
