"""The bag payload decoders on fresh random input against independent references: the EventArray
byte layout against rosbags' own deserialiser, the libcaer_cmp kernel against the literal decoder,
mono against the bit layout of event_camera_msgs' README; and the ground-truth bag reader on a ROS 2
bag whose metadata names no storage plugin."""

from __future__ import annotations

import libcaer_cmp_reference
import numpy as np
import pytest
import yaml
from bag_samples import event_array, typestore, write_bag

from evproc.errors import GroundTruthError
from evproc.gt.rosbag import read_bag
from evproc.io import bag_codecs
from evproc.io.bag import open_bag


@pytest.mark.parametrize("ros1", [True, False])
@pytest.mark.parametrize("n", [0, 1, 2, 3, 17, 1000])
def test_event_array_layout_matches_rosbags(rng, ros1, n):
    ts = typestore(ros1)
    msgtype = "dvs_msgs/msg/EventArray"
    t_ns = rng.integers(0, 2**31, n) * 10**9 + rng.integers(0, 10**9, n)
    x, y, p = rng.integers(0, 2**16, n), rng.integers(0, 2**16, n), rng.integers(0, 2, n)
    for frame_id in ("", "c", "cam0", "camera_link"):  # string lengths that shift the CDR alignment
        msg = event_array(ts, msgtype, 1_234_567_891_234, t_ns, x, y, p, width=346, height=260)
        msg.header.frame_id = frame_id
        raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
        back = ts.deserialize_ros1(raw, msgtype) if ros1 else ts.deserialize_cdr(raw, msgtype)
        stamp_ns, width, height, t_us, xs, ys, ps = bag_codecs.parse_event_array(bytes(raw), 1 if ros1 else 2)
        assert (stamp_ns, width, height) == (1_234_567_891_234, 346, 260)
        want_t = [e.ts.sec * 1_000_000 + e.ts.nanosec // 1000 for e in back.events]
        np.testing.assert_array_equal(t_us, np.array(want_t, dtype=np.int64))
        np.testing.assert_array_equal(xs, [e.x for e in back.events])
        np.testing.assert_array_equal(ys, [e.y for e in back.events])
        np.testing.assert_array_equal(ps, [int(e.polarity) for e in back.events])
        with pytest.raises(bag_codecs.ArrayLayoutError):
            bag_codecs.parse_event_array(bytes(raw)[: len(raw) - 1 - (0 if n else 4)], 1 if ros1 else 2)


def _random_cmp_packets(rng, n_packets, width, height):
    """Valid libcaer_cmp packets: columns with ADDR_Y events and VECT_BASE_Y/VECT_8 runs, time rising."""
    packets = []
    base_ns = 1_700_000_000_000_000_000
    for _ in range(n_packets):
        words, rel_us = [], 0
        base_ns += int(rng.integers(1, 20_000)) * 1000
        for _ in range(int(rng.integers(0, 60))):
            rel_us += int(rng.integers(0, 3000))
            words += [rel_us >> 12, 0x1000 | (rel_us & 0xFFF), 0x2000 | int(rng.integers(0, width))]
            for _ in range(int(rng.integers(0, 5))):
                if rng.random() < 0.5:
                    words.append(0x3000 | int(rng.integers(0, 2)) << 11 | int(rng.integers(0, height)))
                else:
                    words.append(0x4000 | int(rng.integers(0, 2)) << 11 | int(rng.integers(0, height - 8)))
                    words.append(0x5000 | int(rng.integers(0, 256)))
        packets.append((base_ns, np.array(words, dtype="<u2").tobytes()))
    return packets


def _kernel_decode(packets, width, height, capacity):
    state = bag_codecs.new_cmp_state()
    counters = np.zeros(3, dtype=np.int64)
    out = []
    for time_base_ns, payload in packets:
        words = np.frombuffer(payload, dtype="<u2")
        state[bag_codecs.CMP_HIGH] = state[bag_codecs.CMP_LOW] = 0
        pos = 0
        while pos < words.size:
            t, x, y, p = (np.empty(capacity, d) for d in ("<i8", "<u2", "<u2", "u1"))
            pos, n, err = bag_codecs.decode_libcaer_cmp(words, pos, state, time_base_ns // 1000, width, height,
                                                        False, t, x, y, p, counters)
            assert err == 0
            out += list(zip(t[:n].tolist(), x[:n].tolist(), y[:n].tolist(), p[:n].tolist()))
    return out


@pytest.mark.parametrize("capacity", [9, 16, 4096])  # outputs that fill up mid-packet and resume
def test_libcaer_cmp_kernel_matches_the_literal_decoder(rng, capacity):
    packets = _random_cmp_packets(rng, 30, 346, 260)
    ref = libcaer_cmp_reference.decode(packets, 346, 260)
    assert len(ref) > 500
    assert _kernel_decode(packets, 346, 260, capacity) == ref


def test_libcaer_cmp_outside_geometry_and_unknown_words():
    counters = np.zeros(3, dtype=np.int64)
    out = [np.empty(64, d) for d in ("<i8", "<u2", "<u2", "u1")]
    for words, err in (([0x2000 | 400, 0x3000 | 5], bag_codecs.ERR_X_OUTSIDE),
                       ([0x2000 | 4, 0x3000 | 300], bag_codecs.ERR_Y_OUTSIDE),
                       ([0x2000 | 4, 0x4000 | 255, 0x5080], bag_codecs.ERR_Y_OUTSIDE),
                       ([0x2000 | 4, 0x6000], bag_codecs.ERR_UNKNOWN_TYPE)):
        pos, n, e = bag_codecs.decode_libcaer_cmp(np.array(words, "<u2"), 0, bag_codecs.new_cmp_state(), 0,
                                                  346, 260, False, *out, counters)
        assert (pos, n, e) == (len(words) - 1, 0, err)


def test_mono_words(rng):
    n = 500
    x, y, p = rng.integers(0, 2**16, n), rng.integers(0, 2**15, n), rng.integers(0, 2, n)
    dt = rng.integers(0, 2**32, n)
    base = int(rng.integers(0, 2**50))
    raw = b"".join(int((int(c) << 63) | (int(b) << 48) | (int(a) << 32) | int(d)).to_bytes(8, "little")
                   for a, b, c, d in zip(x, y, p, dt))
    t, xs, ys, ps = bag_codecs.decode_mono(np.frombuffer(raw, np.uint8), base, False)
    np.testing.assert_array_equal(t, [(base + int(d)) // 1000 for d in dt])
    np.testing.assert_array_equal(xs, x)
    np.testing.assert_array_equal(ys, y)
    np.testing.assert_array_equal(ps, p)


def _navsat_bag(tmp_path, kind):
    ts = typestore(kind == "ros1")
    T = ts.types
    msgs = []
    for k in range(5):
        stamp = T["builtin_interfaces/msg/Time"](sec=1_700_000_000 + k, nanosec=0)
        hdr = T["std_msgs/msg/Header"](stamp=stamp, frame_id="gps")
        fix = T["sensor_msgs/msg/NavSatFix"](header=hdr, status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                                            latitude=59.0 + k * 1e-5, longitude=18.0, altitude=30.0,
                                            position_covariance=np.zeros(9), position_covariance_type=0)
        msgs.append((1_700_000_000_000_000_000 + k * 10**9, fix))
    return write_bag(tmp_path / "gt", kind, {"/fix": ("sensor_msgs/msg/NavSatFix", msgs)})


@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_ground_truth_bag_without_storage_identifier(tmp_path, kind):
    bag = _navsat_bag(tmp_path, kind)
    meta = bag / "metadata.yaml"
    info = yaml.safe_load(meta.read_text())
    info["rosbag2_bagfile_information"]["storage_identifier"] = ""
    meta.write_text(yaml.safe_dump(info))
    track = read_bag(bag)
    np.testing.assert_allclose(track.lat_deg, 59.0 + np.arange(5) * 1e-5, atol=1e-12)
    (storage,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    assert len(read_bag(storage)) == 5  # the bare storage file
    meta.unlink()
    assert len(read_bag(bag)) == 5  # a folder without metadata.yaml
    with pytest.raises(GroundTruthError, match=r"/fix \(sensor_msgs/msg/NavSatFix, 5 msgs\)"):
        read_bag(bag, topic="/gnss")


def test_open_bag_refuses_what_is_not_a_bag(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(GroundTruthError, match="not a ROS bag"):
        open_bag(junk, error=GroundTruthError)
    with pytest.raises(GroundTruthError, match="no such file"):
        open_bag(tmp_path / "nope.bag", error=GroundTruthError)


def test_shipped_definitions_match_the_upstream_digests():
    """The ROS 1 md5 of rpg_dvs_ros's dvs_msgs/EventArray (as rosbag info prints it) and of
    event_camera_msgs/EventPacket (the real test_events_1.bag's connection header)."""
    from evproc.io.bag import _typestore

    ts = _typestore(1)
    assert ts.generate_msgdef("dvs_msgs/msg/EventArray")[1] == "5e8beee5a6c107e504c2e78903c224b8"
    assert ts.generate_msgdef("event_camera_msgs/msg/EventPacket")[1] == "8a6101b351a64529ac77bd8b71074e52"
