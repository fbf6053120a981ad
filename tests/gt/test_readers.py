"""TUM, EuRoC, GNSS CSV and ROS 1/2 bag ground-truth readers on files written here and on real benchmark files."""

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from evproc.errors import GroundTruthError
from evproc.gt import euroc
from evproc.gt.euroc import read_euroc, write_euroc
from evproc.gt.gnss_csv import read_gnss_csv, write_gnss_csv
from evproc.gt.rosbag import read_bag
from evproc.gt.trajectory import GeodeticTrack, Trajectory
from evproc.gt.tum import format_tum, read_tum, write_tum
from gt_realdata import real_gt


def _traj(rng, n=50):
    t = 1.7e9 + np.cumsum(rng.uniform(0.004, 0.006, n))
    return Trajectory(t, rng.normal(0, 10, (n, 3)), Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat())


def test_tum_round_trip_and_errors(tmp_path, rng):
    tr = _traj(rng)
    write_tum(tmp_path / "a.tum", tr)
    back = read_tum(tmp_path / "a.tum")
    np.testing.assert_allclose(back.t_s, tr.t_s, atol=2e-7)
    np.testing.assert_allclose(back.positions, tr.positions, atol=1e-8)
    np.testing.assert_allclose(back.quaternions, tr.quaternions, atol=1e-8)
    (tmp_path / "bad.tum").write_text("# t x y z\n1 2 3 4\n")
    with pytest.raises(GroundTruthError, match="columns"):
        read_tum(tmp_path / "bad.tum")
    (tmp_path / "unsorted.tum").write_text("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    with pytest.raises(GroundTruthError, match=r"unsorted.tum: line 2: time 1.0 is earlier than 2.0 on line 1"):
        read_tum(tmp_path / "unsorted.tum")


def test_tum_decimals_and_header_match_a_literal_formatter(tmp_path, rng):
    tr = _traj(rng, 7)
    write_tum(tmp_path / "d.tum", tr, time_decimals=6, position_decimals=4, quaternion_decimals=7, header="t x")
    want = ["# t x"] + [f"{t:.6f} " + " ".join(f"{v:.4f}" for v in p) + " " + " ".join(f"{v:.7f}" for v in q)
                        for t, p, q in zip(tr.t_s, tr.positions, tr.quaternions)]
    assert (tmp_path / "d.tum").read_text() == "\n".join(want) + "\n"
    write_tum(tmp_path / "n.tum", Trajectory(tr.t_s, tr.positions))
    assert (tmp_path / "n.tum").read_text().splitlines()[0].endswith(" 0.000000000 0.000000000 0.000000000 1.000000000")
    with pytest.raises(GroundTruthError, match=r"format_tum: position_decimals -1 must be an int"):
        write_tum(tmp_path / "d.tum", tr, position_decimals=-1)


def test_tum_integer_microseconds_are_written_exactly(rng):
    t_us = np.sort(rng.integers(-2_000_000, 2_000_000_000_000_000, 200))
    t_us[:3] = [-1_500_001, -7, 0]
    text = format_tum(t_us, rng.normal(size=(200, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (200, 1)))
    got = [line.split(" ")[0] for line in text.splitlines()]
    # Literal: the decimal digits of the integer with the point moved six places.
    want = [("-" if v < 0 else "") + str(abs(v)).rjust(7, "0")[:-6] + "." + str(abs(v)).rjust(7, "0")[-6:]
            for v in t_us.tolist()]
    assert got == want and got[:3] == ["-1.500001", "-0.000007", "0.000000"]


def test_euroc_reads_wxyz_and_nanoseconds(tmp_path, rng):
    tr = _traj(rng)
    write_euroc(tmp_path / "data.csv", tr)
    text = (tmp_path / "data.csv").read_text().splitlines()
    assert text[0].startswith("#timestamp [ns]")
    first = text[1].split(",")
    assert int(first[0]) == round(tr.t_s[0] * 1e9)
    assert float(first[4]) == pytest.approx(tr.quaternions[0, 3], abs=1e-8)  # w comes first
    back = read_euroc(tmp_path / "data.csv")
    np.testing.assert_allclose(back.t_s, tr.t_s, atol=1e-6)
    np.testing.assert_allclose(back.quaternions, tr.quaternions, atol=1e-8)


def test_gnss_csv_round_trip_and_quality(tmp_path, rng):
    n = 30
    q = np.where(np.arange(n) % 3 == 0, 5, 4)
    track = GeodeticTrack(1.7e9 + np.arange(n) * 0.1, 48 + rng.normal(0, 1e-4, n), 11 + rng.normal(0, 1e-4, n),
                          rng.normal(500, 1, n), q)
    write_gnss_csv(tmp_path / "gnss.csv", track)
    back = read_gnss_csv(tmp_path / "gnss.csv", qualities=(4, 5))
    np.testing.assert_allclose(back.lat_deg, track.lat_deg, atol=1e-10)
    assert len(read_gnss_csv(tmp_path / "gnss.csv", qualities=(4,))) == int((q == 4).sum())
    # Default: the best quality present (RTK fixed), as for NMEA.
    np.testing.assert_array_equal(read_gnss_csv(tmp_path / "gnss.csv").t_s, track.t_s[q == 4])
    (tmp_path / "x.csv").write_text("time,foo\n1,2\n")
    with pytest.raises(GroundTruthError, match="'lat' column"):
        read_gnss_csv(tmp_path / "x.csv")


def _stamp(ts, t_s):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t_s), nanosec=int(round((t_s % 1) * 1e9)))


def _navsat(ts, ros1, t_s, lat, lon, alt, status):
    hdr_t = ts.types["std_msgs/msg/Header"]
    hdr = hdr_t(seq=0, stamp=_stamp(ts, t_s), frame_id="gps") if ros1 else hdr_t(stamp=_stamp(ts, t_s), frame_id="gps")
    st = ts.types["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
    return ts.types["sensor_msgs/msg/NavSatFix"](header=hdr, status=st, latitude=lat, longitude=lon, altitude=alt,
                                                  position_covariance=np.zeros(9), position_covariance_type=0)


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_navsatfix_bags(tmp_path, rng, kind):
    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    n = 20
    t = 1.7e9 + np.arange(n) * 0.2 + 0.123
    lat, lon, alt = 59 + rng.normal(0, 1e-4, n), 18 + rng.normal(0, 1e-4, n), rng.normal(40, 1, n)
    status = np.where(np.arange(n) == 7, -1, 2)
    msgtype = "sensor_msgs/msg/NavSatFix"
    path = tmp_path / ("gt.bag" if ros1 else "gt_bag")
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind.endswith("mcap") else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer as w:
        conn = w.add_connection("/fix", msgtype, typestore=ts)
        other = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for k in range(n):
            msg = _navsat(ts, ros1, t[k], lat[k], lon[k], alt[k], int(status[k]))
            data = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            w.write(conn, int(t[k] * 1e9) + 5_000_000, data)  # receive time differs from the stamp
        s = ts.types["std_msgs/msg/String"](data="hi")
        w.write(other, int(t[0] * 1e9), ts.serialize_ros1(s, "std_msgs/msg/String") if ros1
                else ts.serialize_cdr(s, "std_msgs/msg/String"))
    track = read_bag(path)
    keep = status >= 0
    assert isinstance(track, GeodeticTrack) and len(track) == keep.sum()
    np.testing.assert_allclose(track.t_s, t[keep], atol=1e-6)
    np.testing.assert_allclose(track.lat_deg, lat[keep], atol=1e-12)
    np.testing.assert_allclose(track.h_m, alt[keep], atol=1e-12)
    with pytest.raises(GroundTruthError, match="topic"):
        read_bag(path, topic="/nope")



def _navsat_bag(path, stamps):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgtype = "sensor_msgs/msg/NavSatFix"
    with Writer2(path, version=9) as w:
        conn = w.add_connection("/fix", msgtype, typestore=ts)
        for k, t in enumerate(stamps):
            msg = _navsat(ts, False, t, 59 + k * 1e-5, 18.0, 40.0, 2)
            w.write(conn, int(1.7e9 * 1e9) + k * 1_000_000, ts.serialize_cdr(msg, msgtype))


def test_bag_repeated_stamps_keep_the_first_and_decreasing_stamps_are_an_error(tmp_path):
    t = 1.7e9 + np.array([0.0, 0.2, 0.2, 0.4, 0.6, 0.6, 0.8])
    _navsat_bag(tmp_path / "rep", t)
    track = read_bag(tmp_path / "rep")
    assert track.repeated_times == 2 and len(track) == 5
    np.testing.assert_allclose(track.lat_deg, 59 + np.array([0, 1, 3, 4, 6]) * 1e-5, atol=1e-12)
    _navsat_bag(tmp_path / "back", 1.7e9 + np.array([0.0, 0.2, 0.1, 0.4]))
    with pytest.raises(GroundTruthError, match=r"/fix: message 3: time .* is earlier than .* on message 2"):
        read_bag(tmp_path / "back")

def test_pose_and_odometry_bags(tmp_path, rng):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    n = 15
    t = 100 + np.arange(n) * 0.01
    p = rng.normal(0, 3, (n, 3))
    q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    T = ts.types
    for msgtype in ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"):
        path = tmp_path / msgtype.split("/")[-1]
        with Writer2(path, version=9) as w:
            conn = w.add_connection("/gt", msgtype, typestore=ts)
            for k in range(n):
                point = T["geometry_msgs/msg/Point"](x=p[k, 0], y=p[k, 1], z=p[k, 2])
                quat = T["geometry_msgs/msg/Quaternion"](x=q[k, 0], y=q[k, 1], z=q[k, 2], w=q[k, 3])
                pose = T["geometry_msgs/msg/Pose"](position=point, orientation=quat)
                hdr = T["std_msgs/msg/Header"](stamp=_stamp(ts, t[k]), frame_id="mocap")
                if msgtype.endswith("PoseStamped"):
                    msg = T[msgtype](header=hdr, pose=pose)
                else:
                    twist = T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                                           angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0)),
                        covariance=np.zeros(36))
                    msg = T[msgtype](header=hdr, child_frame_id="body",
                                     pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                                     twist=twist)
                w.write(conn, int(t[k] * 1e9), ts.serialize_cdr(msg, msgtype))
        tr = read_bag(path)
        assert isinstance(tr, Trajectory) and tr.frame == "mocap"
        np.testing.assert_allclose(tr.positions, p, atol=1e-12)
        np.testing.assert_allclose(np.abs(np.sum(tr.quaternions * q, axis=1)), 1.0, atol=1e-9)


# --- real benchmark files, repeated and decreasing times (against evo's file_interface) -------------

@pytest.mark.parametrize("name, repeated", [("tum_freiburg1_xyz-groundtruth.txt", 0), ("evo_V102_estimate.tum", 4)])
def test_real_tum_files_match_evo(name, repeated):
    from evo.tools import file_interface

    path = real_gt(name)
    ref = file_interface.read_tum_trajectory_file(str(path))
    tr = read_tum(path)
    # evo reads every line; evproc keeps the first row of each repeated time.
    first = np.concatenate([[True], np.diff(ref.timestamps) > 0])
    assert tr.repeated_times == repeated == int((~first).sum()) and len(tr) == int(first.sum())
    np.testing.assert_allclose(tr.t_s, ref.timestamps[first], atol=1e-9, rtol=0)
    np.testing.assert_allclose(tr.positions, ref.positions_xyz[first], atol=1e-9, rtol=0)
    q_wxyz = ref.orientations_quat_wxyz[first]
    q_wxyz = q_wxyz / np.linalg.norm(q_wxyz, axis=1, keepdims=True)  # evproc stores unit quaternions
    np.testing.assert_allclose(tr.quaternions, q_wxyz[:, [1, 2, 3, 0]], atol=1e-9, rtol=0)


def test_decreasing_time_names_the_line(tmp_path):
    (tmp_path / "a.tum").write_text("# t x y z qx qy qz qw\n\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n# note\n"
                                    "1.5 0 0 0 0 0 0 1\n")
    with pytest.raises(GroundTruthError, match=r"a.tum: line 6: time 1.5 is earlier than 2.0 on line 4"):
        read_tum(tmp_path / "a.tum")
    (tmp_path / "b.csv").write_text(euroc.HEADER + "\n10,0,0,0,1,0,0,0\n9,0,0,0,1,0,0,0\n")
    with pytest.raises(GroundTruthError, match=r"b.csv: line 3: time 9 is earlier than 10 on line 2"):
        read_euroc(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("t_utc_s,lat_deg,lon_deg,h_ellipsoid_m\n5,48,11,500\n4,48,11,500\n")
    with pytest.raises(GroundTruthError, match=r"c.csv: line 3: time 4.0 is earlier than 5.0 on line 2"):
        read_gnss_csv(tmp_path / "c.csv")
    (tmp_path / "d.tum").write_text("1 0 0 0 0 0 0 1\n2 0 0 zero 0 0 0 1\n")
    with pytest.raises(GroundTruthError, match=r"d.tum: line 2: column 4 'zero' is not a number"):
        read_tum(tmp_path / "d.tum")


def test_repeated_times_keep_the_first_row_in_every_reader(tmp_path, rng):
    tr = _traj(rng, 30)
    rep = np.sort(np.concatenate([np.arange(30), [4, 4, 17]]))  # rows 4 (three times) and 17 (twice)
    pos = tr.positions[rep] + np.where(np.diff(np.concatenate([[-1], rep]))[:, None] == 0, 1.0, 0.0)
    q = tr.quaternions[rep]
    (tmp_path / "r.tum").write_text(format_tum(tr.t_s[rep], pos, q))
    got = read_tum(tmp_path / "r.tum")
    assert got.repeated_times == 3
    np.testing.assert_allclose(got.positions, tr.positions, atol=1e-8)  # the first of each, not the +1 m copies
    rows = [f"{int(round(t * 1e9))}," + ",".join(f"{v:.9f}" for v in (*p, qq[3], *qq[:3]))
            for t, p, qq in zip(tr.t_s[rep], pos, q)]
    (tmp_path / "r.csv").write_text(euroc.HEADER + "\n" + "\n".join(rows) + "\n")
    got = read_euroc(tmp_path / "r.csv")
    assert got.repeated_times == 3
    np.testing.assert_allclose(got.positions, tr.positions, atol=1e-8)
    (tmp_path / "g.csv").write_text("t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality\n" + "".join(
        f"{t!r},{48 + p[0] * 1e-5!r},{11 + p[1] * 1e-5!r},{p[2]!r},4\n"
        for t, p in zip(tr.t_s[rep].tolist(), pos.tolist())))
    got = read_gnss_csv(tmp_path / "g.csv")
    assert got.repeated_times == 3 and len(got) == 30
    np.testing.assert_allclose(got.h_m, tr.positions[:, 2], atol=1e-12)


def test_euroc_headers_match_evo(tmp_path, rng):
    from evo.tools import file_interface

    tr = _traj(rng, 40)
    t_ns = np.round(tr.t_s * 1e9).astype(np.int64)
    wxyz = tr.quaternions[:, [3, 0, 1, 2]]
    extra = rng.normal(size=(40, 9))
    state = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
             "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
             "b_a_RS_S_z [m s^-2]")
    for name, header, cols in (("vicon.csv", euroc.HEADER, []), ("state.csv", state, [extra])):
        vals = np.column_stack([tr.positions, wxyz, *cols])
        (tmp_path / name).write_text(header + "\n" + "".join(
            f"{t}," + ",".join(repr(float(v)) for v in row) + "\n" for t, row in zip(t_ns, vals)))
        ref = file_interface.read_euroc_csv_trajectory(str(tmp_path / name))
        got = read_euroc(tmp_path / name)
        np.testing.assert_allclose(got.t_s, ref.timestamps, atol=1e-9, rtol=0)
        np.testing.assert_allclose(got.positions, ref.positions_xyz, atol=1e-9, rtol=0)
        np.testing.assert_allclose(got.quaternions, ref.orientations_quat_wxyz[:, [1, 2, 3, 0]], atol=1e-9, rtol=0)
    leica = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]\n" + "".join(
        f"{t},{p[0]!r},{p[1]!r},{p[2]!r}\n" for t, p in zip(t_ns, tr.positions.tolist()))
    (tmp_path / "leica.csv").write_text(leica)
    got = read_euroc(tmp_path / "leica.csv")
    assert got.quaternions is None
    np.testing.assert_array_equal(got.positions, tr.positions)


def test_messages_print_numbers_plainly(tmp_path):
    with pytest.raises(GroundTruthError, match=r"index 1 \(t=1\.5 s\)") as info:
        Trajectory(np.array([1.5, 1.5]), np.zeros((2, 3)))
    assert "np." not in str(info.value)
    (tmp_path / "a.tum").write_text("1.25 0 0 0 0 0 0 1\n1.125 0 0 0 0 0 0 1\n")
    with pytest.raises(GroundTruthError) as info:
        read_tum(tmp_path / "a.tum")
    assert "time 1.125 is earlier than 1.25" in str(info.value) and "np." not in str(info.value)
