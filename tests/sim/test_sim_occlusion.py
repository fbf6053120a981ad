"""The uvdar scene hides 1-2 LEDs for long stretches (issue 17): the airframe occluder and the yaw swing."""

import dataclasses

import numpy as np

from evproc.sim.run import camera_sims, visibility
from evproc.sim.scenes import make_scene
from evproc.sim.trajectory import Trajectory


def test_yaw_swing_adds_a_sinusoid_to_the_heading():
    base = make_scene("uvdar").path()
    still = dataclasses.replace(base, yaw_swing_deg=0.0)
    t = np.linspace(0.0, 7.0, 50)
    d = np.unwrap(Trajectory(base).yaw_rad(t)) - np.unwrap(Trajectory(still).yaw_rad(t))
    expect = np.deg2rad(base.yaw_swing_deg) * np.sin(2 * np.pi * t / base.yaw_swing_period_s)
    np.testing.assert_allclose(d - d[0] + expect[0], expect, atol=1e-9)


def test_uvdar_flight_shows_long_two_led_stretches():
    scene = make_scene("uvdar", duration_s=12.0)
    t = np.arange(0.0, 12.0, 0.02)
    n = np.array([len(v.split(",")) if v else 0 for v in visibility(scene, camera_sims(scene)[0], t)])
    assert 0.25 <= np.mean(n == 2) <= 0.6, np.bincount(n)
    # Stretches, not flicker: the longest run of 2-LED windows lasts at least 0.3 s.
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], (n == 2).astype(int), [0]]))))[::2]
    assert runs.max() * 0.02 >= 0.3
