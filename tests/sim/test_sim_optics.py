"""LED images: projection against OpenCV, Lambertian lobes, inverse square, airframe occlusion."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.sim.optics import OpticsSettings, emission_factor, emitters_from_marker, led_images
from evproc.sim.scenes import CameraSettings, x500_marker


def _random_poses(rng, n, dist_range):
    """Body poses in front of a camera at the ENU origin looking along +y (OpenCV axes)."""
    R_enu_cam = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    p_enu_cam = np.zeros(3)
    d = rng.uniform(*dist_range, n)
    ang = rng.uniform(-0.5, 0.5, (n, 2))
    p_body = np.stack([d * np.sin(ang[:, 0]), d * np.cos(ang[:, 0]), d * np.sin(ang[:, 1]) * 0.5], axis=1)
    R_body = Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_matrix()
    return R_enu_cam, p_enu_cam, R_body, p_body


@pytest.mark.parametrize("lens", ["pinhole", "fisheye"])
def test_projection_matches_opencv(rng, lens):
    cs = CameraSettings(lens=lens, radtan=(-0.12, 0.03, 0.001, -0.0005) if lens == "pinhole" else (0, 0, 0, 0))
    cam = cs.camera()
    settings = OpticsSettings()
    emitters = emitters_from_marker(x500_marker(), settings)
    R_ec, p_ec, R_b, p_b = _random_poses(rng, 200, (2.0, 15.0))
    idx = rng.integers(0, len(emitters), 200)
    img = led_images(cam, R_ec.T, p_ec, R_b, p_b, emitters, idx, settings)
    led_enu = p_b + np.einsum("nij,nj->ni", R_b, emitters.position_b[idx])
    pts = (led_enu - p_ec) @ R_ec  # camera-frame points (R_cam_enu = R_ec.T)
    par = np.asarray(cam.params)
    K = np.array([[par[0], 0, par[2]], [0, par[1], par[3]], [0, 0, 1]])
    if lens == "pinhole":
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, par[4:9])
    else:
        ref, _ = cv2.fisheye.projectPoints(pts[:, None, :], np.zeros(3), np.zeros(3), K, par[4:8])
    ref = ref.reshape(-1, 2)
    inside = (ref[:, 0] > 0) & (ref[:, 0] < cam.width - 1) & (ref[:, 1] > 0) & (ref[:, 1] < cam.height - 1)
    assert inside.sum() > 100
    np.testing.assert_allclose(img.uv[inside], ref[inside], atol=1e-6)
    assert np.all(img.in_sensor[inside])
    np.testing.assert_allclose(img.distance_m, np.linalg.norm(pts, axis=1), rtol=1e-12)


def test_emission_two_lambertian_lobes(rng):
    normal = np.array([1.0, 0.0, 0.0])
    ang = rng.uniform(-np.pi, np.pi, 500)
    d = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    got = emission_factor(np.tile(normal, (500, 1)), d, np.zeros(500, bool), 45.0)
    # Thesis eq. 4.3 shifted by +-45 deg and summed (Fig. 4.6), normalised to 1 on the axis.
    ref = (np.maximum(np.cos(ang - np.pi / 4), 0) + np.maximum(np.cos(ang + np.pi / 4), 0)) / (2 * np.cos(np.pi / 4))
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert np.all(emission_factor(np.tile(normal, (5, 1)), d[:5], np.ones(5, bool), 45.0) == 1.0)


def test_inverse_square_when_unresolved():
    settings = OpticsSettings(led_size_m=1e-6, reflectance=0.0)
    cam = CameraSettings().camera()
    emitters = emitters_from_marker(x500_marker(), settings)
    R_ec = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    # Body yawed so LED 0 (front-left arm, normal at +45 deg) faces the camera at -y.
    yaw = -np.pi / 2 - np.pi / 4
    R_b = Rotation.from_euler("z", yaw).as_matrix()
    peaks = []
    for d in (4.0, 8.0):
        img = led_images(cam, R_ec.T, np.zeros(3), R_b[None], np.array([[0.0, d, 0.0]]), emitters,
                         np.array([0]), settings)
        peaks.append(img.peak[0])
        assert not img.occluded[0]
    dist_ratio = (8.0 - 0.25) / (4.0 - 0.25)  # the LED sits 0.25 m in front of the body origin
    assert peaks[0] / peaks[1] == pytest.approx(dist_ratio**2, rel=1e-3)


def test_occlusion_matches_brute_force_ray_sampling(rng):
    settings = OpticsSettings(body_radius_m=0.15)
    cam = CameraSettings(lens="fisheye").camera()
    emitters = emitters_from_marker(x500_marker(), settings)
    R_ec, p_ec, R_b, p_b = _random_poses(rng, 400, (1.0, 4.0))
    idx = rng.integers(0, len(emitters), 400)
    img = led_images(cam, R_ec.T, p_ec, R_b, p_b, emitters, idx, settings)
    led = p_b + np.einsum("nij,nj->ni", R_b, emitters.position_b[idx])
    s = np.linspace(0, 1, 4001)[None, :, None]
    ray = led[:, None, :] + s * (p_ec - led)[:, None, :]
    ref = np.min(np.linalg.norm(ray - p_b[:, None, :], axis=2), axis=1) < settings.body_radius_m
    margin = np.abs(np.min(np.linalg.norm(ray - p_b[:, None, :], axis=2), axis=1) - settings.body_radius_m) > 1e-3
    assert ref.sum() > 10 and (~ref).sum() > 10
    assert np.array_equal(img.occluded[margin], ref[margin])
    assert np.all(img.peak[img.occluded] == 0)


def test_reflection_is_mirrored_and_dimmer():
    settings = OpticsSettings(reflectance=0.2, led_size_m=1e-6)
    cam = CameraSettings().camera()
    emitters = emitters_from_marker(x500_marker(), settings)
    R_ec = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    p_cam = np.array([0.0, 0.0, 1.0])
    R_b = Rotation.from_euler("z", -3 * np.pi / 4).as_matrix()[None]
    p_b = np.array([[0.0, 8.0, 1.2]])
    direct = led_images(cam, R_ec.T, p_cam, R_b, p_b, emitters, np.array([0]), settings)
    mirror = led_images(cam, R_ec.T, p_cam, R_b, p_b, emitters, np.array([0]), settings, mirror=True)
    assert mirror.uv[0, 1] > direct.uv[0, 1]  # below the real LED in the image
    assert 0 < mirror.peak[0] < 0.2 * direct.peak[0] * 1.01
