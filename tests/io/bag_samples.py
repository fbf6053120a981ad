"""Writing small ROS 1 / ROS 2 event bags with rosbags' writers, for the bag reader's tests.

The message types are registered here from their upstream definitions, written out literally
(not from evproc's shipped ``.msg`` files), so a wrong shipped definition shows up as a failed
round trip instead of agreeing with itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REALDATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata"
"""The shared real recordings (absent in a bare clone: tests skip)."""

UPSTREAM = {
    # ros-event-camera/event_camera_msgs msg/EventPacket.msg
    "event_camera_msgs/msg/EventPacket": "std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\n"
                                         "uint64 time_base\nstring encoding\nbool is_bigendian\nuint8[] events\n",
    # uzh-rpg/rpg_dvs_ros dvs_msgs/msg/*.msg
    "dvs_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
    "dvs_msgs/msg/EventArray": "Header header\nuint32 height\nuint32 width\nEvent[] events\n",
    # prophesee-ai/prophesee_ros_wrapper prophesee_event_msgs/msg/*.msg
    "prophesee_event_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
    "prophesee_event_msgs/msg/EventArray": "Header header\nuint32 height\nuint32 width\nEvent[] events\n",
}


def typestore(ros1: bool):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in UPSTREAM.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def _header(ts, stamp_ns: int, frame_id: str = "cam"):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    if "seq" in [name for name, _ in ts.fielddefs["std_msgs/msg/Header"][1]]:
        return ts.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
    return ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def event_packet(ts, stamp_ns: int, payload: bytes, *, encoding: str = "evt3", width: int = 640,
                 height: int = 480, time_base: int = 0, seq: int = 0):
    return ts.types["event_camera_msgs/msg/EventPacket"](
        header=_header(ts, stamp_ns), height=height, width=width, seq=seq, time_base=time_base, encoding=encoding,
        is_bigendian=False, events=np.frombuffer(payload, dtype=np.uint8).copy())


def event_array(ts, msgtype: str, stamp_ns: int, t_ns, x, y, p, *, width: int = 640, height: int = 480):
    event = ts.types[msgtype.replace("EventArray", "Event")]
    time = ts.types["builtin_interfaces/msg/Time"]
    events = [event(x=int(a), y=int(b), ts=time(sec=int(t) // 10**9, nanosec=int(t) % 10**9), polarity=bool(c))
              for t, a, b, c in zip(t_ns, x, y, p)]
    return ts.types[msgtype](header=_header(ts, stamp_ns), height=height, width=width, events=events)


def write_bag(path: Path, kind: str, topics: dict[str, tuple[str, list]]) -> Path:
    """Write ``{topic: (msgtype, [(receive_ns, message), ...])}`` as ``kind`` 'ros1', 'sqlite3' or 'mcap'.

    Returns the bag path (a file for ROS 1, a folder for ROS 2)."""
    ros1 = kind == "ros1"
    ts = typestore(ros1)
    if ros1:
        writer = Writer1(path)
    else:
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
    with writer as w:
        for topic, (msgtype, messages) in topics.items():
            conn = w.add_connection(topic, msgtype, typestore=ts)
            for receive_ns, msg in messages:
                data = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
                w.write(conn, int(receive_ns), data)
    return path


def storage_file(bag: Path) -> Path:
    """The one storage file of a ROS 2 bag folder."""
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    return f


def random_events(rng: np.random.Generator, n: int, t0_ns: int, width: int = 640, height: int = 480):
    """n events with non-decreasing ns times (often several in one us), as (t_ns, x, y, p) arrays."""
    t = t0_ns + np.cumsum(rng.integers(0, 3000, n))
    return (t.astype(np.int64), rng.integers(0, width, n), rng.integers(0, height, n), rng.integers(0, 2, n))
