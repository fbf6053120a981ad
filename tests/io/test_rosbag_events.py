"""Event bags written here with rosbags' writers: round trips of every message type and encoding in
ROS 1, ROS 2 sqlite3 and ROS 2 mcap, and hostile bags that must end in one line and no store."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
import zarr
from bag_samples import event_array, event_packet, random_events, storage_file, typestore, write_bag

from evproc.errors import DecodeError
from evproc.events import Events, Triggers
from evproc.io.evt3_writer import Evt3Writer
from evproc.io.raw_header import read_header
from evproc.ingest import ingest

KINDS = ["ros1", "sqlite3", "mcap"]
T0_NS = 1_700_000_000_123_456_789


def _bag_path(tmp_path, kind):
    return tmp_path / ("events.bag" if kind == "ros1" else "events_bag")


def _ingest(bag, tmp_path, **kw):
    out = tmp_path / "s.zarr"
    ingest([bag], out, progress=False, **kw)
    return zarr.open_group(out, mode="r")


def _assert_events(g, t, x, y, p):
    for name, want in zip("txyp", (t, x, y, p)):
        np.testing.assert_array_equal(g[f"events/{name}"][:], np.asarray(want))


def _split(rng, n, parts):
    """Random cut points of range(n) into ``parts`` pieces (some empty)."""
    return np.sort(rng.integers(0, n + 1, parts - 1))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("msgtype", ["dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray"])
def test_event_array_round_trip(tmp_path, rng, kind, msgtype):
    ts = typestore(kind == "ros1")
    t_ns, x, y, p = random_events(rng, 3000, T0_NS)
    cuts = _split(rng, t_ns.size, 7)
    messages = []
    for tc, xc, yc, pc in zip(*(np.split(a, cuts) for a in (t_ns, x, y, p))):
        stamp_ns = int(tc[0]) + 5 if tc.size else T0_NS  # header stamp a little after the first event
        messages.append((stamp_ns, event_array(ts, msgtype, stamp_ns, tc, xc, yc, pc)))
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/dvs/events": (msgtype, messages)})
    g = _ingest(bag, tmp_path)
    assert (g.attrs["width"], g.attrs["height"]) == (640, 480)
    _assert_events(g, t_ns // 1000, x, y, p)  # ROS time as us, floor of the ns
    nonempty = [np.split(t_ns, cuts)[k] for k in range(7) if np.split(t_ns, cuts)[k].size]
    np.testing.assert_array_equal(g["index/bag_t_us"][:], [c[0] // 1000 for c in nonempty])
    np.testing.assert_array_equal(g["index/bag_stamp_ns"][:], [c[0] + 5 for c in nonempty])


def _mono_payload(t_ns, x, y, p, time_base):
    words = (p.astype(np.uint64) << 63) | (y.astype(np.uint64) << 48) | (x.astype(np.uint64) << 32) \
        | (t_ns - time_base).astype(np.uint64)
    return words.astype("<u8").tobytes()


@pytest.mark.parametrize("kind", KINDS)
def test_event_packet_mono_round_trip(tmp_path, rng, kind):
    ts = typestore(kind == "ros1")
    t_ns, x, y, p = random_events(rng, 2000, 5_000_000_123)  # sensor time, ns
    cuts = _split(rng, t_ns.size, 5)
    messages = []
    for k, (tc, xc, yc, pc) in enumerate(zip(*(np.split(a, cuts) for a in (t_ns, x, y, p)))):
        base = int(tc[0]) - 7 if tc.size else 0
        messages.append((T0_NS + k, event_packet(ts, T0_NS + k, _mono_payload(tc, xc, yc, pc, base), encoding="mono",
                                                 time_base=base, seq=k)))
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/event_camera/events": ("event_camera_msgs/msg/EventPacket",
                                                                               messages)})
    g = _ingest(bag, tmp_path)
    assert g.attrs["source_header"]["encoding"] == "mono"
    _assert_events(g, t_ns // 1000, x, y, p)


def _evt3_payload(tmp_path, rng, n=4000):
    """Random events with triggers, EVT 3.0-encoded by evproc's writer; the payload after the header."""
    t = np.sort(rng.integers(3_000_000, 9_000_000, n))
    ev = Events.from_arrays(t, rng.integers(0, 640, n), rng.integers(0, 480, n), rng.integers(0, 2, n))
    tr_t = np.sort(rng.integers(3_000_000, 9_000_000, 40))
    tr = Triggers.from_arrays(tr_t, np.full(40, 6), np.arange(40) % 2)
    raw = tmp_path / "ref.raw"
    with Evt3Writer(raw, width=640, height=480) as w:
        w.write(ev, tr)
    return raw, raw.read_bytes()[read_header(raw).data_offset:]


@pytest.mark.parametrize("kind", KINDS)
def test_event_packet_evt3_cut_anywhere_decodes_as_the_raw_file(tmp_path, rng, kind):
    """Packets cut at random bytes (inside vector groups, inside words): the decoder state carries."""
    raw, payload = _evt3_payload(tmp_path, rng)
    cuts = np.concatenate([[0], np.sort(rng.integers(0, len(payload), 30)), [len(payload)]])
    ts = typestore(kind == "ros1")
    messages = [(T0_NS + k * 1000, event_packet(ts, T0_NS + k * 1000, payload[a:b], seq=k))
                for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:]))]
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/cam/events": ("event_camera_msgs/msg/EventPacket", messages)})
    g = _ingest(bag, tmp_path)
    ref = zarr.open_group(ingest([raw], tmp_path / "ref.zarr", progress=False).path, mode="r")
    for name in ("events/t", "events/x", "events/y", "events/p", "triggers/t", "triggers/id", "triggers/value"):
        np.testing.assert_array_equal(g[name][:], ref[name][:])
    assert g.attrs["n_triggers"] == 40


def _evt3_words(*words):
    return np.array(words, dtype="<u2").tobytes()


def _two_second_packets(ts, order):
    """Three evt3 packets at sensor times ~1 s, ~3 s, ~5 s (TIME_HIGH 244, 732, 1220), in ``order``."""
    def packet(high):
        return _evt3_words(0x8000 | high, 0x6000 | 5, 0x0000 | 10, 0x2000 | 20, 0x2800 | 21)
    highs = [244, 732, 1220]
    return [(T0_NS + k, event_packet(ts, T0_NS + k, packet(highs[i]), seq=k)) for k, i in enumerate(order)]


@pytest.mark.parametrize("kind", KINDS)
def test_packets_out_of_order_end_in_one_line_and_no_store(tmp_path, kind):
    ts = typestore(kind == "ros1")
    bag = write_bag(_bag_path(tmp_path, kind), kind,
                    {"/cam/events": ("event_camera_msgs/msg/EventPacket", _two_second_packets(ts, [0, 2, 1]))})
    with pytest.raises(DecodeError, match=r"topic /cam/events message 2 .*time jumps \d+ us back") as info:
        ingest([bag], tmp_path / "s.zarr", progress=False)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "s.zarr").exists() and not list(tmp_path.glob(".s.zarr*"))


def test_event_arrays_out_of_order_end_in_one_line(tmp_path, rng):
    ts = typestore(False)
    msgtype = "dvs_msgs/msg/EventArray"
    t_ns, x, y, p = random_events(rng, 100, T0_NS)
    first = event_array(ts, msgtype, T0_NS, t_ns[50:], x[50:], y[50:], p[50:])
    second = event_array(ts, msgtype, T0_NS + 1, t_ns[:50], x[:50], y[:50], p[:50])
    bag = write_bag(tmp_path / "b", "mcap", {"/dvs/events": (msgtype, [(T0_NS, first), (T0_NS + 1, second)])})
    with pytest.raises(DecodeError, match="message 1 .*time goes back.*out of order"):
        ingest([bag], tmp_path / "s.zarr", progress=False)
    assert not (tmp_path / "s.zarr").exists()
    g = _ingest(bag, tmp_path, on_corrupt="skip")  # skip keeps what goes forward and counts the rest
    assert g.attrs["n_events"] == 50 and g.attrs["skipped"] == 50


def test_two_event_topics_need_topic(tmp_path, rng):
    ts = typestore(True)
    msgtype = "dvs_msgs/msg/EventArray"
    t_ns, x, y, p = random_events(rng, 200, T0_NS)
    left = [(T0_NS, event_array(ts, msgtype, T0_NS, t_ns, x, y, p))]
    right = [(T0_NS, event_array(ts, msgtype, T0_NS, t_ns[:20], x[:20], y[:20], p[:20]))]
    bag = write_bag(tmp_path / "stereo.bag", "ros1", {"/davis/left/events": (msgtype, left),
                                                     "/davis/right/events": (msgtype, right)})
    with pytest.raises(DecodeError, match="2 event topics.*--topic.*/davis/left/events.*/davis/right/events"):
        ingest([bag], tmp_path / "s.zarr", progress=False)
    assert _ingest(bag, tmp_path, topic="/davis/right/events").attrs["n_events"] == 20
    with pytest.raises(DecodeError, match="no topic '/cam'"):
        ingest([bag], tmp_path / "t.zarr", progress=False, topic="/cam")


@pytest.mark.parametrize("kind", KINDS)
def test_wrong_message_type_names_what_was_found(tmp_path, kind):
    ts = typestore(kind == "ros1")
    image = ts.types["std_msgs/msg/String"](data="not events")
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/cam/image": ("std_msgs/msg/String", [(T0_NS, image)])})
    with pytest.raises(DecodeError, match=r"no event topic .*topics: /cam/image \(std_msgs/msg/String, 1 msgs\)"):
        ingest([bag], tmp_path / "s.zarr", progress=False)
    with pytest.raises(DecodeError, match="topic /cam/image is std_msgs/msg/String, not an event message"):
        ingest([bag], tmp_path / "s.zarr", progress=False, topic="/cam/image")
    assert not (tmp_path / "s.zarr").exists()


def test_message_that_is_not_its_type_and_unknown_encoding(tmp_path):
    ts = typestore(False)
    # An EventPacket connection whose payload is a String: the deserialiser fails, in one line.
    bogus = ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String")
    from rosbags.rosbag2 import Writer as Writer2
    with Writer2(tmp_path / "b", version=9) as w:
        conn = w.add_connection("/cam/events", "event_camera_msgs/msg/EventPacket", typestore=ts)
        w.write(conn, T0_NS, bogus)
    with pytest.raises(DecodeError, match="does not deserialise as its type event_camera_msgs/msg/EventPacket") as info:
        ingest([tmp_path / "b"], tmp_path / "s.zarr", progress=False)
    assert "\n" not in str(info.value)
    bag = write_bag(tmp_path / "c", "mcap", {"/cam/events": ("event_camera_msgs/msg/EventPacket", [
        (T0_NS, event_packet(ts, T0_NS, b"\0" * 8, encoding="evt2"))])})
    with pytest.raises(DecodeError, match="encoding 'evt2' is not one evproc decodes"):
        ingest([bag], tmp_path / "s.zarr", progress=False)


@pytest.mark.parametrize("kind", KINDS)
def test_empty_topic(tmp_path, kind):
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/cam/events": ("event_camera_msgs/msg/EventPacket", [])})
    with pytest.raises(DecodeError, match="topic /cam/events .* has no messages"):
        ingest([bag], tmp_path / "s.zarr", progress=False)
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_truncated_bag(tmp_path, rng, kind):
    raw, payload = _evt3_payload(tmp_path, rng, 20000)
    ts = typestore(kind == "ros1")
    messages = [(T0_NS + k, event_packet(ts, T0_NS + k, payload[a : a + 2000], seq=k))
                for k, a in enumerate(range(0, len(payload), 2000))]
    bag = write_bag(_bag_path(tmp_path, kind), kind, {"/cam/events": ("event_camera_msgs/msg/EventPacket", messages)})
    path = bag if kind == "ros1" else storage_file(bag)
    data = path.read_bytes()
    cut = tmp_path / ("cut.bag" if kind == "ros1" else f"cut{path.suffix}")
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(DecodeError) as info:
        ingest([cut], tmp_path / "s.zarr", progress=False)
    msg = str(info.value)
    assert "\n" not in msg and str(cut) in msg and len(msg) < 400
    assert not (tmp_path / "s.zarr").exists() and not list(tmp_path.glob(".s.zarr*"))


@pytest.mark.parametrize("identifier", ['""', None])
def test_missing_storage_identifier_and_bare_files_under_any_name(tmp_path, rng, identifier):
    ts = typestore(False)
    raw, payload = _evt3_payload(tmp_path, rng, 500)
    bag = write_bag(tmp_path / "b", "mcap", {"/cam/events": ("event_camera_msgs/msg/EventPacket",
                                                             [(T0_NS, event_packet(ts, T0_NS, payload))])})
    meta = bag / "metadata.yaml"
    info = yaml.safe_load(meta.read_text())
    if identifier is None:
        del info["rosbag2_bagfile_information"]["storage_identifier"]
    else:
        info["rosbag2_bagfile_information"]["storage_identifier"] = ""
    meta.write_text(yaml.safe_dump(info))
    assert _ingest(bag, tmp_path).attrs["n_events"] == 500
    renamed = tmp_path / "recording.bin"  # the storage by its magic, not its name
    storage_file(bag).rename(renamed)
    (tmp_path / "bare").mkdir()
    assert _ingest(renamed, tmp_path / "bare").attrs["n_events"] == 500


def test_cli_one_line_and_topic_flag(tmp_path, rng):
    ts = typestore(True)
    t_ns, x, y, p = random_events(rng, 50, T0_NS)
    msgtype = "prophesee_event_msgs/msg/EventArray"
    bag = write_bag(tmp_path / "two.bag", "ros1", {
        "/a/cd_events_buffer": (msgtype, [(T0_NS, event_array(ts, msgtype, T0_NS, t_ns, x, y, p))]),
        "/b/cd_events_buffer": (msgtype, [(T0_NS, event_array(ts, msgtype, T0_NS, t_ns, x, y, p))])})
    cmd = [sys.executable, "-m", "evproc", "ingest", str(bag), "-o", str(tmp_path / "s.zarr"), "--no-progress"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode != 0 and len(out.stderr.strip().splitlines()) == 1
    assert "/a/cd_events_buffer" in out.stderr and "/b/cd_events_buffer" in out.stderr
    out = subprocess.run(cmd + ["--topic", "/b/cd_events_buffer"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert zarr.open_group(tmp_path / "s.zarr", mode="r").attrs["source_header"]["ros_topic"] == "/b/cd_events_buffer"


def test_a_different_layout_under_a_known_name_is_refused(tmp_path, rng):
    """A bag whose dvs_msgs/EventArray has another field order (as some converters write it) has
    another md5 than rpg_dvs_ros's 5e8beee5...: decoding it by rpg's layout would be garbage."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("uint16 x\nuint16 y\ntime ts\nbool polarity\n", "dvs_msgs/msg/Event"))
    ts.register(get_types_from_msg("Header header\nEvent[] events\nuint32 height\nuint32 width\n",
                                   "dvs_msgs/msg/EventArray"))
    other_md5 = ts.generate_msgdef("dvs_msgs/msg/EventArray")[1]
    T = ts.types
    msg = T["dvs_msgs/msg/EventArray"](
        header=T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=""),
        events=[], height=480, width=640)
    from rosbags.rosbag1 import Writer as Writer1
    with Writer1(tmp_path / "other.bag") as w:
        conn = w.add_connection("/dvs/events", "dvs_msgs/msg/EventArray", typestore=ts)
        w.write(conn, 10**9, ts.serialize_ros1(msg, "dvs_msgs/msg/EventArray"))
    with pytest.raises(DecodeError, match=f"topic /dvs/events: the bag's dvs_msgs/msg/EventArray has digest "
                                          f"{other_md5}, .* has 5e8beee5a6c107e504c2e78903c224b8"):
        ingest([tmp_path / "other.bag"], tmp_path / "s.zarr", progress=False)


def test_messages_without_geometry_need_the_flag(tmp_path, rng):
    ts = typestore(False)
    msgtype = "dvs_msgs/msg/EventArray"
    t_ns, x, y, p = random_events(rng, 100, T0_NS, width=300, height=200)
    msg = event_array(ts, msgtype, T0_NS, t_ns, x, y, p, width=0, height=0)
    bag = write_bag(tmp_path / "b", "sqlite3", {"/dvs/events": (msgtype, [(T0_NS, msg)])})
    with pytest.raises(DecodeError, match="does not state the sensor geometry.*--geometry"):
        ingest([bag], tmp_path / "s.zarr", progress=False)
    g = _ingest(bag, tmp_path, geometry=(346, 260))
    assert (g.attrs["width"], g.attrs["height"], g.attrs["n_events"]) == (346, 260, 100)
    with pytest.raises(DecodeError, match="outside the 100x100 px sensor"):
        ingest([bag], tmp_path / "t.zarr", progress=False, geometry=(100, 100))
