"""Ground-truth format detection from content: every real file, and the header spellings of evo's,
rpg_trajectory_evaluation's and EuRoC's files (copied exactly from those repositories' test sets)."""

import numpy as np
import pytest

from evproc.errors import GroundTruthError
from evproc.evaluate import load_trajectory
from evproc.gt.detect import guess_gt_format
from gt_realdata import GT_DIR, real_gt

REAL = {"gpsd_nmea-rtk.log": "nmea", "gpsd_ublox-zed-f9p_hpg1.11.log": "nmea",
        "tum_freiburg1_xyz-groundtruth.txt": "tum", "evo_V102_estimate.tum": "tum"}


def test_every_real_file_is_known_here():
    if not GT_DIR.is_dir():
        pytest.skip(f"{GT_DIR} is absent")
    assert sorted(p.name for p in GT_DIR.iterdir() if p.is_file()) == sorted(REAL)


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_files_are_detected_and_read(name):
    path = real_gt(name)
    assert guess_gt_format(path) == REAL[name]
    assert len(load_trajectory(path, REAL[name])) >= 18  # the RTK log has 18 RTK-fixed fixes


_POSE = "1.403715278862139940e+09 3.595999999999999804e-03 1.406199999999999985e-02 9.410999999999999921e-02 " \
        "8.089129999999999932e-01 -8.635999999999999580e-03 5.878640000000000532e-01 1.103999999999999947e-03"
_EUROC_ROW = "1403715273262142976,0.878612,2.142470,0.947262,0.060514,-0.828459,-0.058956,-0.553641"

HEADERS = {
    # evo test/data/freiburg1_xyz-groundtruth.txt (TUM RGB-D benchmark)
    "tum_rgbd": ("# ground truth trajectory\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n"
                 "# timestamp tx ty tz qx qy qz qw\n1305031098.6659 1.3563 0.6305 1.6380 0.6132 0.5962 -0.3311 "
                 "-0.3986\n", "tum"),
    # the spelling that was taken for EuRoC
    "tum_nospace": ("#timestamp tx ty tz qx qy qz qw\n" + _POSE + "\n", "tum"),
    # evo test/data/V101_gt.txt
    "tum_seconds": ("# timestamp(s) tx ty tz qx qy qz qw\n1403715273.26214 0.878895 2.183400 0.948427 -0.824237 "
                    "-0.106942 -0.551702 0.069433\n", "tum"),
    # evo V101_openvins.txt, V102.txt: no header, %.18e
    "tum_bare": (_POSE + "\n" + _POSE.replace("278.86", "278.91") + "\n", "tum"),
    # evo test/data/georeferenced.tum: two comment lines, UTM coordinates, UNIX-epoch stamps
    "tum_georef": ("# Thanks to @frapit for the example data.\n# https://github.com/MichaelGrupp/evo/issues/687\n"
                   "1.706282470098386526e+09 4.580746042933629942e+05 5.429380172093272209e+06 "
                   "1.629059191997378946e+02 -5.040622254719172649e-03 4.055369611218609871e-04 "
                   "-6.410167802405907223e-01 7.675102052201291380e-01\n", "tum"),
    # rpg_trajectory_evaluation results/*/stamped_groundtruth.txt and stamped_traj_estimate.txt
    "rpg": ("# time x y z qx qy qz qw\n" + _POSE + "\n", "tum"),
    # rpg_trajectory_evaluation results/*/stamped_ba_estimate*.txt: no header, plain decimals
    "rpg_ba": ("1403636580.06356 0.0181877944299054 -0.0013734253955102 -0.0534724024379643 -0.0440002755726213 "
               "-0.819195866022838 -0.012211455873595 0.571693090027066\n", "tum"),
    # evproc's own writers (simulator gt_*.tum)
    "tum_evproc": ("# t_s tx ty tz qx qy qz qw\n" + _POSE + "\n", "tum"),
    # EuRoC mav0/vicon0/data.csv and mav0/leica0/data.csv
    "euroc_vicon": ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n"
                    + _EUROC_ROW + "\n", "euroc"),
    "euroc_leica": ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]\n1403715273262142976,4.6,-1.8,0.8\n",
                    "euroc"),
    # EuRoC mav0/state_groundtruth_estimate0/data.csv
    "euroc_state": ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
                    "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                    "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                    "b_a_RS_S_z [m s^-2]\n" + _EUROC_ROW + ",0.1,0.2,0.3,-0.002,0.02,0.07,-0.01,0.1,0.09\n", "euroc"),
    "euroc_bare": (_EUROC_ROW + "\n", "euroc"),
    # the simulator's gnss.csv
    "gnss_csv": ("t_utc_s,lat_deg,lon_deg,h_ellipsoid_m,quality\n1700000000.000000,48.1,11.5,520.1,4\n", "csv"),
}


@pytest.mark.parametrize("name", sorted(HEADERS))
def test_header_spellings(tmp_path, name):
    text, fmt = HEADERS[name]
    path = tmp_path / f"{name}.txt"
    path.write_text("\n" + text)  # a leading blank line too
    assert guess_gt_format(path) == fmt
    assert len(load_trajectory(path, fmt)) >= 1


def test_bags_by_name_folder_and_magic(tmp_path):
    for name in ("tf_example.bag", "nav2_turtlebot.mcap", "tf_example.db3"):
        (tmp_path / name).write_bytes(b"x")
        assert guess_gt_format(tmp_path / name) == "bag"
    (tmp_path / "tf_example").mkdir()
    assert guess_gt_format(tmp_path / "tf_example") == "bag"
    (tmp_path / "renamed").write_bytes(b"\x89MCAP0\r\n" + bytes(64))
    assert guess_gt_format(tmp_path / "renamed") == "bag"


def test_nmea_after_binary_and_comments(tmp_path):
    raw = real_gt("gpsd_ublox-zed-f9p_hpg1.11.log").read_bytes()
    path = tmp_path / "tail.ubx"
    path.write_bytes(raw[len(raw) // 3:])  # starts inside a binary frame
    assert guess_gt_format(path) == "nmea"


@pytest.mark.parametrize("text, what", [
    ("1.0 0 0 0 0 0 0 0 0 1 0 0\n" * 3, "KITTI pose file"),
    ("0.000000e+00\n1.037359e-01\n", "a list of times"),
    ("hello world\n", "no NMEA GGA sentence, no TUM/rpg/EuRoC/GNSS-CSV header"),
])
def test_unknown_text_gets_one_line_naming_what_was_tried(tmp_path, text, what):
    path = tmp_path / "x.txt"
    path.write_text(text)
    with pytest.raises(GroundTruthError, match="cannot tell the ground-truth format") as info:
        guess_gt_format(path)
    assert what in str(info.value) and "--gt-format" in str(info.value) and "\n" not in str(info.value)


def test_binary_without_nmea(tmp_path, rng):
    path = tmp_path / "x.bin"
    path.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes().replace(b"$", b"#"))
    with pytest.raises(GroundTruthError, match="binary bytes and no NMEA GGA sentence with a valid checksum"):
        guess_gt_format(path)
