"""Camera models against OpenCV (radtan, fisheye), a literal OCamCalib world2cam/cam2world, round trips."""

import cv2
import numpy as np
import pytest

from evproc.kernels.camera import OMNI_N_INVPOL, OMNI_N_POL, Camera, project, unproject

RADTAN = np.array([410.0, 405.0, 321.5, 238.2, -0.28, 0.07, 1e-3, -5e-4, -0.008])
EQUI = np.array([300.0, 301.0, 320.0, 240.0, 0.05, -0.01, 0.002, -0.0003])


def _dirs(rng, n, max_deg):
    th = np.radians(rng.uniform(0, max_deg, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    return d * rng.uniform(0.2, 50, (n, 1))


@pytest.mark.parametrize("shape", [(500,), (20, 25)])
def test_radtan_matches_opencv_and_round_trips(rng, shape):
    cam = Camera("pinhole-radtan", 640, 480, RADTAN)
    pts = _dirs(rng, int(np.prod(shape)), 40).reshape(*shape, 3)
    uv, valid = project(cam, pts)
    ref, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.camera_matrix(), RADTAN[4:])
    assert np.asarray(valid).all() and uv.shape == (*shape, 2)
    np.testing.assert_allclose(np.asarray(uv).reshape(-1, 2), ref[:, 0], atol=1e-9)
    bear, bvalid = unproject(cam, uv)
    np.testing.assert_allclose(np.asarray(bear), pts / np.linalg.norm(pts, axis=-1, keepdims=True), atol=1e-9)
    assert np.asarray(bvalid).all()


def test_radtan_invalid_behind_and_beyond_monotonic_radius(rng):
    cam = Camera("pinhole-radtan", 640, 480, RADTAN)
    _, valid = project(cam, np.array([[0.1, 0.0, -1.0], [0.0, 0.0, 0.0], [3.0, 0.0, 1.0]]))
    # k1 = -0.28: r (1 + k1 r^2 + ...) turns over near r ~ 1.2, so r = 3 is outside the model.
    assert not np.asarray(valid).any()


def test_equi_matches_opencv_fisheye_and_round_trips_beyond_90_deg(rng):
    cam = Camera("pinhole-equi", 640, 480, EQUI)
    pts = _dirs(rng, 2000, 93.5)  # the thesis's 187-degree lens
    uv, valid = project(cam, pts)
    assert np.asarray(valid).all()
    front = pts[:, 2] > 0
    ref, _ = cv2.fisheye.projectPoints(pts[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.camera_matrix(), EQUI[4:])
    np.testing.assert_allclose(np.asarray(uv)[front], ref[:, 0], atol=1e-9)
    bear, bvalid = unproject(cam, uv)
    assert np.asarray(bvalid).all()
    np.testing.assert_allclose(np.asarray(bear), pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-9)


def test_float32(rng):
    cam = Camera("pinhole-equi", 640, 480, EQUI.astype(np.float32))
    pts = _dirs(rng, 100, 80).astype(np.float32)
    uv, _ = project(cam, pts)
    assert uv.dtype == np.float32
    ref, _ = project(Camera("pinhole-equi", 640, 480, EQUI), pts.astype(np.float64))
    np.testing.assert_allclose(np.asarray(uv), np.asarray(ref), atol=2e-3)


def _omni_camera(rng):
    """A 190-degree OCamCalib-like model; invpol fitted here like the toolbox does (polyfit of the inverse)."""
    a0, a2, a4 = -250.0, 1.8e-3, -1e-9
    pol = np.zeros(OMNI_N_POL)
    pol[[0, 2, 4]] = a0, a2, a4
    rho = np.linspace(0, 420, 2000)
    theta = np.arctan2(np.polynomial.polynomial.polyval(rho, pol), rho)  # OCamCalib frame: z/norm
    inv = np.polynomial.polynomial.polyfit(theta, rho, 12)
    params = np.concatenate([[241.3, 319.7, 1.0004, 2e-4, -1e-4], pol, np.pad(inv, (0, OMNI_N_INVPOL - inv.size))])
    return Camera("omni", 640, 480, params)


def _ocam_world2cam_literal(params, p_ocam):
    """Scaramuzza's world2cam (ocam_functions.cpp), in OCamCalib's frame and (row, col)."""
    xc, yc, c, d, e = params[:5]
    invpol = params[5 + OMNI_N_POL :]
    out = []
    for X, Y, Z in p_ocam:
        norm = np.hypot(X, Y)
        theta = np.arctan(Z / norm)
        rho = sum(invpol[i] * theta**i for i in range(len(invpol)))
        x, y = X / norm * rho, Y / norm * rho
        out.append((x * c + y * d + xc, x * e + y + yc))
    return np.array(out)


def test_omni_round_trip_and_literal_ocamcalib(rng):
    cam = _omni_camera(rng)
    rows = rng.uniform(0, 479, 300)
    cols = rng.uniform(0, 639, 300)
    corners = np.array([[0.0, 0.0], [639.0, 0.0], [0.0, 479.0], [639.0, 479.0]])  # beyond 90 deg here
    uv = np.concatenate([np.stack([cols, rows], -1), corners])
    bear, valid = unproject(cam, uv)
    assert np.asarray(valid).all()
    uv2, valid2 = project(cam, np.asarray(bear) * rng.uniform(0.5, 20, (304, 1)))
    assert np.asarray(valid2).all()
    np.testing.assert_allclose(np.asarray(uv2), uv, atol=1e-9)
    b = np.asarray(bear)
    p_ocam = np.stack([b[:, 1], b[:, 0], -b[:, 2]], -1)  # OpenCV -> OCamCalib frame
    ref = _ocam_world2cam_literal(np.asarray(cam.params), p_ocam)
    np.testing.assert_allclose(np.asarray(uv2)[:, ::-1], ref, atol=0.05)  # invpol is a fit (here ~1e-3 px)
    assert (b[-4:, 2] < 0).all()


def test_bad_camera_arguments():
    with pytest.raises(ValueError, match="Camera.params"):
        Camera("pinhole-radtan", 640, 480, np.zeros(8))
    with pytest.raises(ValueError, match="Camera.model"):
        Camera("kb", 640, 480, np.zeros(8))
    with pytest.raises(ValueError, match="points_c"):
        project(Camera.pinhole_from_fov(640, 480, 90, 70), np.zeros((4, 2)))


def test_pinhole_from_fov_edges():
    cam = Camera.pinhole_from_fov(640, 480, 90.0, 70.0)
    uv, _ = project(cam, np.array([[1.0, 0, 1.0], [0, np.tan(np.radians(35)), 1.0]]))
    np.testing.assert_allclose(np.asarray(uv), [[639.5, 239.5], [319.5, 479.5]], atol=1e-9)
