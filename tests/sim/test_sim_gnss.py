"""NMEA output parses with pynmea2, checksums are right, fields are consistent with the CSV."""

import numpy as np
import pymap3d
import pynmea2

from evproc.sim.gnss import GnssSettings, nmea_checksum, simulate_gnss, write_gnss
from evproc.sim.trajectory import Trajectory, TrajectorySettings


def _log(tmp_path, rng, rate_hz=10.0):
    s = GnssSettings(rate_hz=rate_hz)
    traj = Trajectory(TrajectorySettings(kind="circle", speed_mps=3.0))
    offset = s.utc_start_s + float(rng.uniform(0, 5))
    log = simulate_gnss(traj.position, traj.velocity, 3.0, offset, 7, s)
    write_gnss(log, tmp_path / "gnss.nmea", tmp_path / "gnss.csv", s)
    return s, traj, offset, log


def test_nmea_parses_and_checksums(tmp_path, rng):
    s, traj, offset, log = _log(tmp_path, rng)
    lines = (tmp_path / "gnss.nmea").read_bytes().decode("ascii").split("\r\n")[:-1]
    assert len(lines) == 2 * log.t_utc_s.size
    csv = np.loadtxt(tmp_path / "gnss.csv", delimiter=",", skiprows=1)
    for i, line in enumerate(lines):
        body, cs = line[1:].split("*")
        # Checksum computed here independently: XOR of the ASCII bytes between '$' and '*'.
        x = 0
        for b in body.encode():
            x ^= b
        assert cs == f"{x:02X}" == nmea_checksum(body)
        msg = pynmea2.parse(line, check=True)
        row = csv[i // 2]
        if i % 2 == 0:
            assert msg.sentence_type == "GGA" and int(msg.gps_qual) == 4
            assert abs(msg.latitude - row[1]) < 1e-8 and abs(msg.longitude - row[2]) < 1e-8
            assert abs(float(msg.altitude) + float(msg.geo_sep) - row[3]) < 2e-3
        else:
            assert msg.sentence_type == "RMC" and msg.status == "A"
            speed = np.linalg.norm(log.vel_enu_mps[i // 2, :2])
            assert abs(float(msg.spd_over_grnd) / 1.943844 - speed) < 1e-3
            assert msg.datestamp.year == 2025


def test_fixes_on_utc_grid_and_near_truth(tmp_path, rng):
    s, traj, offset, log = _log(tmp_path, rng, rate_hz=20.0)
    frac = (log.t_utc_s * 20.0) % 1.0
    assert np.all(np.minimum(frac, 1 - frac) < 1e-6)
    assert np.all((log.t_cam_s >= 0) & (log.t_cam_s < 3.0))
    assert np.allclose(np.diff(log.t_utc_s), 0.05)
    e, n, u = pymap3d.geodetic2enu(log.lat_deg, log.lon_deg, log.h_m, s.origin_lat_deg, s.origin_lon_deg, s.origin_h_m)
    err = np.stack([e, n, u], axis=1) - traj.position(log.t_utc_s - offset)
    assert np.all(np.abs(err[:, :2]) < 5 * s.sigma_horizontal_m) and np.all(np.abs(err[:, 2]) < 5 * s.sigma_vertical_m)
    assert 0.5 * s.sigma_horizontal_m < np.std(err[:, 0]) < 2 * s.sigma_horizontal_m
