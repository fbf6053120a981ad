"""Ring pose by the exact conic method on exact projections of a circle (pinhole and fisheye)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.kernels.camera import Camera, project
from evproc.pipelines.ring import RingDetection, RingModel
from evproc.pipelines.ring_pose import circle_normals, conic_pose, ellipse_conic, roll_pitch
from evproc.pipelines.settings import RingSettings

D = 0.61


def _camera(kind):
    if kind == "pinhole":
        return Camera("pinhole-radtan", 768, 640, np.array([600.0, 600.0, 383.5, 319.5, -0.1, 0.02, 0.001, -0.001, 0]))
    return Camera("pinhole-equi", 1280, 720, np.array([392.0, 392.0, 639.5, 359.5, 0.01, -0.002, 0.0, 0.0]))


def _scene(rng):
    centre = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(4.0, 12.0)])
    # Level ring (normal up = camera -y) tilted by up to ~25 deg.
    tilt = Rotation.from_rotvec(rng.normal(scale=0.25, size=3)).as_matrix()
    normal = tilt @ np.array([0.0, -1.0, 0.0])
    return centre, normal


def _ring_pixels(camera, centre, normal, n=400):
    e1 = np.cross(normal, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = centre + 0.5 * D * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    uv, ok = project(camera, pts)
    assert np.all(np.asarray(ok))
    return np.asarray(uv)


def _det(xy):
    z = np.zeros(2)
    return RingDetection(xy, z, z, z, z, xy.mean(axis=0), len(xy), len(xy), 40.0)


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
@pytest.mark.parametrize("trial", range(3))
def test_conic_pose_recovers_centre_and_attitude(rng, kind, trial):
    camera = _camera(kind)
    centre, normal = _scene(rng)
    model = RingModel(camera=camera, diameter_m=D, freq_hz=40.0, normal_body=np.array([0, 0, 1.0]),
                      center_body_m=np.zeros(3))
    det = _det(_ring_pixels(camera, centre, normal))
    # The two-fold solution: with the true normal as prior the exact pose comes back (to 1e-4 of the
    # range: grazing views give thin ellipses whose conic is ill-conditioned) ...
    # (The plane's own scale and no cross-check: these detections carry no key points.)
    row = conic_pose(det, RingSettings(prior_normal_cam=tuple(normal), max_size_disagreement=0.0,
                                       conic_scale="plane"), model)
    np.testing.assert_allclose([row["x_m"], row["y_m"], row["z_m"]], centre, atol=1e-4 * centre[2])
    # ... and the default level prior picks one of the two, whose centres differ by millimetres here.
    other = conic_pose(det, RingSettings(max_size_disagreement=0.0, conic_scale="plane"), model)
    assert np.linalg.norm(np.array([other["x_m"], other["y_m"], other["z_m"]]) - centre) < 0.01 * centre[2]
    roll, pitch = roll_pitch(normal)
    assert abs(row["roll_rad"] - roll) < 1e-4 and abs(row["pitch_rad"] - pitch) < 1e-4
    assert row["residual_px"] < 1e-2


def test_both_circle_normals_are_circular_sections(rng):
    camera = Camera("pinhole-radtan", 640, 480, np.array([500.0, 500, 319.5, 239.5, 0, 0, 0, 0, 0]))
    centre, normal = _scene(rng)
    uv = _ring_pixels(camera, centre, normal)
    xy = (uv - [319.5, 239.5]) / 500.0
    q = ellipse_conic(xy)
    h = np.column_stack([xy, np.ones(len(xy))])
    assert np.max(np.abs(np.einsum("ni,ij,nj->n", h, q, h))) < 1e-6
    normals = circle_normals(q)
    assert min(min(np.linalg.norm(normals - normal, axis=1)), min(np.linalg.norm(normals + normal, axis=1))) < 1e-6


def test_roll_and_pitch_signs():
    assert roll_pitch(np.array([0.0, -1.0, 0.0])) == (0.0, 0.0)
    r = np.deg2rad(10)
    roll, pitch = roll_pitch(np.array([np.sin(r), -np.cos(r), 0.0]))
    assert abs(roll - r) < 1e-12 and abs(pitch) < 1e-12
    roll, pitch = roll_pitch(np.array([0.0, np.cos(r), np.sin(r)]))  # same plane, normal flipped
    assert abs(pitch - r) < 1e-12


def test_ellipse_fit_matches_opencv_on_noisy_points(rng):
    import cv2

    a, b, th = rng.uniform(20, 60), rng.uniform(10, 20), rng.uniform(0, np.pi)
    c0 = rng.uniform(100, 400, size=2)
    s = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    pts = c0 + (np.stack([a * np.cos(s), b * np.sin(s)], axis=1) @ rot.T) + rng.normal(scale=0.3, size=(300, 2))
    q = ellipse_conic(pts)
    centre = np.linalg.solve(q[:2, :2], -q[:2, 2])
    (cx, cy), (w, h), _ = cv2.fitEllipse(pts.astype(np.float32))
    np.testing.assert_allclose(centre, [cx, cy], atol=0.1)
    ev = np.linalg.eigvalsh(q[:2, :2] / (centre @ q[:2, :2] @ centre - q[2, 2]))
    # OpenCV's fitEllipse is a different direct fit: on noisy points the two agree to well under 1 %.
    np.testing.assert_allclose(sorted(2 / np.sqrt(ev)), sorted([w, h]), rtol=1e-2)
