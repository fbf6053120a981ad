"""kernels.so3 against scipy's Rotation on the inputs the ring tests leave out: quaternions in,
unnormalized quaternions, tiny angles (the Taylor branches) and angles near pi (Shepperd's other pivots)."""

import numpy as np
from scipy.spatial.transform import Rotation

from evproc.kernels import so3


def test_quaternion_to_matrix_against_scipy(rng):
    q = Rotation.random(200, random_state=int(rng.integers(2**31))).as_quat()  # [x, y, z, w], as ours
    scaled = q * rng.uniform(0.2, 5.0, (200, 1))  # normalized inside
    np.testing.assert_allclose(np.asarray(so3.to_matrix(scaled)), Rotation.from_quat(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.asarray(so3.quat_to_rotvec(q)), Rotation.from_quat(q).as_rotvec(), atol=1e-9)


def test_tiny_and_near_pi_angles_against_scipy(rng):
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.r_[rng.uniform(1e-9, 1e-7, 20), rng.uniform(np.pi - 1e-3, np.pi, 40)]
    rv = axes * angles[:, None]
    ref = Rotation.from_rotvec(rv)
    R = np.asarray(so3.exp(rv))
    np.testing.assert_allclose(R, ref.as_matrix(), atol=1e-12)
    q = np.asarray(so3.from_matrix(R))
    want = ref.as_quat() * np.sign(ref.as_quat()[:, 3:] + 1e-300)
    np.testing.assert_allclose(q, want, atol=1e-9)
    # Near pi the rotation vector is defined up to its sign; compare as rotations.
    back = Rotation.from_rotvec(np.array(so3.log(R)))
    assert np.all((back.inv() * ref).magnitude() < 1e-7)
    np.testing.assert_allclose(np.asarray(so3.log(R))[:20], rv[:20], atol=1e-14)


def test_from_roll_pitch_yaw_against_scipy(rng):
    rpy = np.c_[rng.uniform(-np.pi, np.pi, 100), rng.uniform(-1.5, 1.5, 100), rng.uniform(-np.pi, np.pi, 100)]
    want = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    np.testing.assert_allclose(np.asarray(so3.from_roll_pitch_yaw(rpy)), want, atol=1e-12)
    np.testing.assert_allclose(np.asarray(so3.roll_pitch_yaw(want)), rpy, atol=1e-9)
