"""Flight paths: speeds, attitude consistent with the motion (thrust axis along a + g)."""

import numpy as np
import pytest

from evproc.errors import SimulationError
from evproc.sim.trajectory import GRAVITY_MPS2, TRAJECTORY_KINDS, Trajectory, TrajectorySettings


@pytest.mark.parametrize("kind", TRAJECTORY_KINDS)
def test_attitude_follows_thrust_and_is_a_rotation(rng, kind):
    traj = Trajectory(TrajectorySettings(kind=kind, speed_mps=float(rng.uniform(0.5, 5)), duration_s=4.0,
                                         yaw_rate_dps=20.0))
    t = np.sort(rng.uniform(0, 4.0, 300))
    R = traj.rotation(t)
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # Independent finite difference of the closed-form position with a different step.
    h = 1e-4
    p = traj.position
    acc = (p(t + h) - 2 * p(t) + p(t - h)) / h**2
    thrust = acc + [0, 0, GRAVITY_MPS2]
    np.testing.assert_allclose(R[:, :, 2], thrust / np.linalg.norm(thrust, axis=1, keepdims=True), atol=1e-4)


@pytest.mark.parametrize("kind", ["pass", "circle"])
def test_speed_matches_setting(rng, kind):
    v = float(rng.uniform(0.5, 5.0))
    traj = Trajectory(TrajectorySettings(kind=kind, speed_mps=v, size_m=3.0))
    t = rng.uniform(0, 2, 100)
    h = 1e-5
    vel = (traj.position(t + h) - traj.position(t - h)) / (2 * h)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), v, rtol=1e-6)


def test_circle_heading_is_tangent_and_land_ends_low():
    circle = Trajectory(TrajectorySettings(kind="circle", speed_mps=2.0))
    t = np.linspace(0, 2, 50)
    vel = circle.velocity(t)
    body_x = circle.rotation(t)[:, :, 0]
    horiz = body_x[:, :2] / np.linalg.norm(body_x[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(horiz, vel[:, :2] / np.linalg.norm(vel[:, :2], axis=1, keepdims=True), atol=1e-9)
    land = Trajectory(TrajectorySettings(kind="land", duration_s=10.0, center_enu_m=(0.0, 10.0, 3.0), size_m=4.0))
    start, end = land.position(np.array([0.0, 10.0]))
    assert start[1] == pytest.approx(14.0) and start[2] == pytest.approx(3.0)
    assert end[1] == pytest.approx(6.0) and end[2] == pytest.approx(0.1)


def test_bad_settings():
    with pytest.raises(SimulationError, match="kind"):
        TrajectorySettings(kind="loop")
    with pytest.raises(SimulationError, match="speed"):
        TrajectorySettings(speed_mps=-1.0)
