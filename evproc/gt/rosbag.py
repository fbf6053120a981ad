"""Ground truth from ROS 1 ``.bag`` and ROS 2 (sqlite3 / mcap) bags, via ``rosbags``.

Bags open through :func:`evproc.io.bag.open_bag`: a ROS 2 folder with an empty or missing
``storage_identifier``, or a bare ``.mcap`` / ``.db3`` file, is read by its files' magic bytes,
and a bag that cannot be read gives one line naming its topics and their types.

Supported messages: ``sensor_msgs/msg/NavSatFix`` (-> :class:`GeodeticTrack`; status -1 = no fix
is dropped and counted), ``geometry_msgs/msg/PoseStamped`` and ``nav_msgs/msg/Odometry``
(-> :class:`Trajectory`). Times are the message header stamps (s), not the bag receive times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.textrows import first_of_repeats
from evproc.gt.trajectory import GeodeticTrack, Trajectory
from evproc.io.bag import open_bag

NAVSATFIX = "sensor_msgs/msg/NavSatFix"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def read_bag(path: str | Path, *, topic: str | None = None, frame: str = "") -> GeodeticTrack | Trajectory:
    """Read one topic (default: the only NavSatFix/pose topic) of a ROS 1 or ROS 2 bag."""
    path = Path(path)
    with open_bag(path, error=GroundTruthError) as reader:
        usable = [c for c in reader.connections if c.msgtype in (NAVSATFIX, *POSE_TYPES)]
        if topic is not None:
            usable = [c for c in usable if c.topic == topic]
        topics = sorted({c.topic for c in usable})
        if len(topics) != 1:
            want = f"topic {topic!r}" if topic else "exactly one NavSatFix/PoseStamped/Odometry topic"
            raise GroundTruthError(f"{path}: expected {want}, found {topics or 'none'} "
                                   f"(all topics: {reader.describe()})")
        msgtype = usable[0].msgtype
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=usable)]
    if not msgs:
        raise GroundTruthError(f"{path}: topic {topics[0]} has no messages")
    t = np.array([_stamp_s(m) for m in msgs])
    # Header stamps in bag order: a repeated stamp keeps its first message (counted), a stamp going
    # back names both messages (1-based, in the topic's bag order), as the text readers do.
    msg_no = np.arange(1, t.size + 1)
    if msgtype == NAVSATFIX:
        status = np.array([m.status.status for m in msgs], dtype=np.int16)
        fix = status >= 0
        vals = np.array([(m.latitude, m.longitude, m.altitude) for m in msgs]).reshape(-1, 3)
        t, vals, status, msg_no = t[fix], vals[fix], status[fix], msg_no[fix]
        if t.size == 0:
            raise GroundTruthError(f"{path}: topic {topics[0]} has no NavSatFix with a fix")
        idx, repeated = first_of_repeats(t, msg_no, f"{path} {topics[0]}", row="message")
        # NavSatFix altitude is above the WGS84 ellipsoid (REP 145); status is 0 fix, 1 SBAS, 2 GBAS.
        return GeodeticTrack(t[idx], vals[idx, 0], vals[idx, 1], vals[idx, 2], status[idx], repeated_times=repeated)
    poses = [m.pose.pose if hasattr(m.pose, "pose") else m.pose for m in msgs]
    vals = np.array([(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                      p.orientation.z, p.orientation.w) for p in poses]).reshape(-1, 7)
    idx, repeated = first_of_repeats(t, msg_no, f"{path} {topics[0]}", row="message")
    return Trajectory(t[idx], vals[idx, :3], vals[idx, 3:], frame=frame or msgs[0].header.frame_id,
                      repeated_times=repeated)
