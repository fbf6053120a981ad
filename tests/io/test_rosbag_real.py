"""The three real event bags of ``../shared/realdata/bags`` (ros-event-camera/event_camera_py's tests).

Each ingests with no flags; counts and summed times equal that repository's own test values, and
the store equals, bit for bit, the bags' packets read by rosbags alone and decoded by the literal
reference decoders (``evt3_reference``, ``libcaer_cmp_reference``).
"""

from __future__ import annotations

import evt3_reference
import libcaer_cmp_reference
import numpy as np
import pytest
import zarr
from bag_samples import REALDATA
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from evproc.errors import GroundTruthError
from evproc.gt.rosbag import read_bag
from evproc.ingest import ingest
from evproc.store import open_store

BAGS = REALDATA / "bags"
pytestmark = pytest.mark.skipif(not BAGS.is_dir(), reason=f"real bags not found at {BAGS} (../shared absent)")

PACKET = "event_camera_msgs/msg/EventPacket"
PACKET_MSG = ("std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\n"
              "string encoding\nbool is_bigendian\nuint8[] events\n")
SUM_TIME_US = 2_885_601_049_874  # event_camera_py tests/test_1.py: all event times plus all trigger times
EVT3_BAGS = ["test_events_1.bag", "test_events_1", "test_events_1/test_events_1.db3"]


def _store(tmp_path, source):
    out = tmp_path / "s.zarr"
    ingest([BAGS / source], out, progress=False)
    return zarr.open_group(out, mode="r")


def _packets_by_rosbags(path):
    """(time_base, events bytes) of every packet, read by rosbags alone (no evproc code)."""
    if path.suffix == ".mcap":  # AnyReader cannot open this bag (empty storage id, unparsable IDL)
        ts = get_typestore(Stores.ROS2_HUMBLE)
        ts.register(get_types_from_msg(PACKET_MSG, PACKET))
        with Reader2(path) as r:
            return [(m.time_base, bytes(m.events)) for m in (ts.deserialize_cdr(raw, PACKET)
                                                              for _, _, raw in r.messages(r.connections))]
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        return [(m.time_base, bytes(m.events)) for m in (r.deserialize(raw, c.msgtype) for c, _, raw in r.messages())]


@pytest.mark.parametrize("source", EVT3_BAGS)
def test_evt3_bags_match_their_authors_values_and_the_reference(tmp_path, source):
    g = _store(tmp_path, source)
    assert (g.attrs["width"], g.attrs["height"]) == (640, 480) and g.attrs["complete"]
    assert g.attrs["source_header"]["encoding"] == "evt3"
    t, p = g["events/t"][:], g["events/p"][:]
    tr_t, tr_v = g["triggers/t"][:], g["triggers/value"][:]
    assert ((p == 0).sum(), (p == 1).sum()) == (218_291, 125_183)
    assert int(t.sum()) + int(tr_t.sum()) == SUM_TIME_US
    # event_camera_py's counter calls value 0 "rising" (README: 2,078 rising edges); EVT 3.0 defines
    # 1 as rising: the bag has 2,078 triggers of value 0 and 2,079 of value 1.
    assert ((tr_v == 0).sum(), (tr_v == 1).sum()) == (2_078, 2_079)
    payload = b"".join(e for _, e in _packets_by_rosbags(BAGS / source))
    ev, trig, skipped, dropped = evt3_reference.decode(payload, 640, 480)
    ev, trig = np.array(ev), np.array(trig)
    assert skipped == dropped == 0
    for k, name in enumerate("txyp"):
        np.testing.assert_array_equal(g[f"events/{name}"][:], ev[:, k])
    for k, name in enumerate(("t", "id", "value")):
        np.testing.assert_array_equal(g[f"triggers/{name}"][:], trig[:, k])


def test_mcap_with_empty_storage_identifier_libcaer_cmp(tmp_path):
    """test_events_2: metadata says storage_identifier "", the packets are libcaer_cmp (DAVIS346)."""
    assert 'storage_identifier: ""' in (BAGS / "test_events_2" / "metadata.yaml").read_text()
    g = _store(tmp_path, "test_events_2")
    assert (g.attrs["width"], g.attrs["height"]) == (346, 260)
    p = g["events/p"][:]
    assert ((p == 0).sum(), (p == 1).sum()) == (360_223, 211_043)  # event_camera_py tests/test_2.py
    assert g.attrs["t_first_us"] == 1_744_227_144_732_712  # test_2.py's find_first_sensor_time, in us
    ref = np.array(libcaer_cmp_reference.decode(_packets_by_rosbags(BAGS / "test_events_2" / "test_events_2_0.mcap"),
                                                346, 260))
    for k, name in enumerate("txyp"):
        np.testing.assert_array_equal(g[f"events/{name}"][:], ref[:, k])


@pytest.mark.parametrize("source", ["test_events_1.bag", "test_events_2"])
def test_bag_stamps_map_sensor_time_to_ros_time(tmp_path, source):
    g = _store(tmp_path, source)
    t_us, stamp_ns = g["index/bag_t_us"][:], g["index/bag_stamp_ns"][:]
    n_packets = {"test_events_1.bag": 517, "test_events_2": 100}[source]
    assert len(t_us) == len(stamp_ns) == n_packets  # every packet holds events
    assert np.all(np.diff(t_us) >= 0) and t_us[0] == g.attrs["t_first_us"]
    # One offset (plus latency jitter of a few ms) maps the sensor clock onto the header stamps.
    offset_ns = stamp_ns - t_us * 1000
    assert np.ptp(offset_ns) < 20_000_000
    store = open_store(tmp_path / "s.zarr")
    assert store.n_events == g.attrs["n_events"]


def test_ground_truth_reader_on_an_event_mcap_names_the_types_in_one_line():
    """Issue 15: the bare mcap used to fail with a 1.5 kB IDL dump."""
    for source in (BAGS / "test_events_2", BAGS / "test_events_2" / "test_events_2_0.mcap"):
        with pytest.raises(GroundTruthError) as info:
            read_bag(source)
        msg = str(info.value)
        assert "\n" not in msg and len(msg) < 400 and "IDL" not in msg and "module" not in msg
        assert "/event_camera/events (event_camera_msgs/msg/EventPacket" in msg


def test_info_reads_a_bag_folder():
    from evproc.info import info

    result = info(BAGS / "test_events_2")
    assert (result.kind, result.n_events, result.width, result.height) == ("rosbag", 571_266, 346, 260)
