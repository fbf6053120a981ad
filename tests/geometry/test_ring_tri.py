"""Ring-marker methods on exact synthetic projections; triangulation against OpenCV; so3 against scipy."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.kernels import so3
from evproc.kernels.ring_conic import (
    circle_pose_from_conic,
    ellipse_parameters,
    fit_ellipse,
    roll_pitch_from_normal,
    select_by_prior,
)
from evproc.kernels.ring_papers import KeyPoints, key_points_from_conic, papers_ring_pose
from evproc.kernels.triangulation import (
    reprojection_residual_rad,
    stereo_depth_from_disparity,
    triangulate_dlt,
    triangulate_midpoint,
)


def _ring(centre, normal, radius, n=64):
    normal = normal / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return centre + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


def test_ring_exact_pose_from_conic(rng):
    for _ in range(5):
        centre = np.array([*rng.uniform(-1, 1, 2), rng.uniform(3, 10)])
        normal = rng.normal(size=3)
        normal *= -np.sign(normal @ centre)  # facing the camera
        normal /= np.linalg.norm(normal)
        P = _ring(centre, normal, 0.305)
        xy = P[:, :2] / P[:, 2:]
        conic, valid = fit_ellipse(xy[None], np.ones((1, len(xy)), bool))
        assert bool(valid[0])
        cs, ns, ok = circle_pose_from_conic(conic, 0.305)
        c, n, v, _ = select_by_prior(cs, ns, ok, normal[None])
        np.testing.assert_allclose(np.asarray(c)[0], centre, atol=1e-9)
        np.testing.assert_allclose(np.asarray(n)[0], normal, atol=1e-9)


def test_fit_ellipse_matches_opencv_and_masks(rng):
    t = rng.uniform(0, 2 * np.pi, 200)
    pts = np.stack([300 + 80 * np.cos(t) * np.cos(0.3) - 30 * np.sin(t) * np.sin(0.3),
                    200 + 80 * np.cos(t) * np.sin(0.3) + 30 * np.sin(t) * np.cos(0.3)], -1)
    pts_noisy = pts + rng.normal(scale=0.3, size=pts.shape)
    mask = np.ones(200, bool)
    mask[150:] = False
    pts_noisy[150:] = 1e4  # masked garbage
    conic, valid = fit_ellipse(pts_noisy[None], mask[None])
    (cx, cy), (w, h), ang = cv2.fitEllipse(pts_noisy[:150].astype(np.float32))
    from evproc.kernels.ring_conic import ellipse_parameters

    centre, axes, _ = ellipse_parameters(conic)
    np.testing.assert_allclose(np.asarray(centre)[0], [cx, cy], atol=0.5)
    np.testing.assert_allclose(np.sort(np.asarray(axes)[0]), np.sort([w / 2, h / 2]), atol=0.5)


def _papers_setup(roll_rad, pitch_rad=0.0):
    """A level camera (640x480, 60x45 deg FOV) looking at a ring 8 m ahead and 1 m up."""
    W, H, hfov, vfov = 640, 480, np.radians(60), np.radians(45)
    fx, fy = W / 2 / np.tan(hfov / 2), H / 2 / np.tan(vfov / 2)
    cu, cv = (W - 1) / 2, (H - 1) / 2
    R = so3.from_roll_pitch_yaw(np.array([roll_rad, pitch_rad, 0.0]))
    normal_flu = np.asarray(R) @ np.array([0, 0, 1.0])
    R_cam_flu = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    centre = np.array([0.4, -1.0, 8.0])
    P = _ring(centre, R_cam_flu @ normal_flu, 0.305, 720)
    uv = np.stack([fx * P[:, 0] / P[:, 2] + cu, fy * P[:, 1] / P[:, 2] + cv], -1)
    conic, _ = fit_ellipse(uv[None], np.ones((1, len(uv)), bool))
    return dict(width_px=W, height_px=H, hfov_rad=hfov, vfov_rad=vfov, diameter_m=0.61), conic, centre


def test_papers_method_equations_and_degradation_with_roll():
    geo, conic, centre = _papers_setup(0.0)
    kp = key_points_from_conic(conic)
    out = papers_ring_pose(kp, **geo)
    # Literal eq. (1)-(7) recomputed here.
    X_L, X_R = float(kp.u_left[0]) - 319.5, float(kp.u_right[0]) - 319.5
    X_O = (X_L + X_R) / 2
    tan_phi = 2 * X_O * np.tan(geo["hfov_rad"] / 2) / 640
    rho = np.sqrt((0.305 * X_O / abs(X_O - X_R)) ** 2 * (1 + 1 / tan_phi**2))
    np.testing.assert_allclose(float(out.rho_m[0]), rho, rtol=1e-12)
    assert abs(float(out.rho_m[0]) - np.linalg.norm(centre)) < 0.05 * np.linalg.norm(centre)
    assert abs(float(out.roll_rad[0])) < 0.02  # off-axis perspective tilts the ellipse slightly
    errs = []
    for roll in np.radians([5, 15, 30]):
        geo, conic, _ = _papers_setup(roll)
        est = papers_ring_pose(key_points_from_conic(conic), **geo)
        errs.append(abs(float(est.roll_rad[0]) - roll))
    assert errs[0] < errs[1] < errs[2]  # leftmost/rightmost points drift from the major axis with roll
    with_corr = papers_ring_pose(key_points_from_conic(conic, chord_at_center=True), **geo, roll_correction=True)
    assert np.isfinite(float(with_corr.pitch_rad[0]))


def test_papers_range_from_the_major_axis_terminals_with_roll():
    """``major_axis``: with L, R the major axis's terminals, (7) on their distance (|X_O - X_R| / cos r,
    r of (9)) keeps the range of a rolled ring; their horizontal distance alone (the literal (7)) does not."""
    for roll in np.radians([0.0, 15.0, 30.0]):
        geo, conic, centre = _papers_setup(roll)
        (cx, cy), (major, _), angle = (np.asarray(v)[0] for v in ellipse_parameters(conic))
        d = major * np.array([np.cos(angle), np.sin(angle)])
        d = d if d[0] > 0 else -d
        kp = KeyPoints(cx - d[0], cy - d[1], cx + d[0], cy + d[1], cy - 10.0, cy + 10.0)
        truth = np.linalg.norm(centre)
        with_axis = float(papers_ring_pose(kp, **geo, major_axis=True).rho_m)
        assert abs(with_axis / truth - 1.0) < 0.025  # the perspective of an 8 m ring: 1-2 % short
        if roll > np.radians(20):
            assert abs(float(papers_ring_pose(kp, **geo).rho_m) / truth - 1.0) > 0.1
    np.testing.assert_allclose(float(papers_ring_pose(kp, **geo, major_axis=True).roll_rad),
                               float(papers_ring_pose(kp, **geo).roll_rad))


def test_roll_pitch_from_normal_inverts_rpy(rng):
    rpy = np.array([0.2, -0.3, 0.0])
    R = np.asarray(so3.from_roll_pitch_yaw(rpy))
    n_cam = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]) @ R[:, 2]
    roll, pitch = roll_pitch_from_normal(n_cam)
    np.testing.assert_allclose([float(roll), float(pitch)], rpy[:2], atol=1e-12)


def test_so3_against_scipy(rng):
    rv = Rotation.random(50, random_state=1).as_rotvec()
    R = np.asarray(so3.exp(rv))
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.asarray(so3.log(R)), rv, atol=1e-9)
    q = np.asarray(so3.from_matrix(R))
    ref = Rotation.from_matrix(R).as_quat()
    ref *= np.sign(ref[:, 3:])
    np.testing.assert_allclose(q, ref, atol=1e-12)
    rpy = np.asarray(so3.roll_pitch_yaw(R))
    np.testing.assert_allclose(rpy, Rotation.from_matrix(R).as_euler("ZYX")[:, ::-1], atol=1e-9)


def _look_at_rig(rng, B, K):
    """B random rigs of K cameras, each at a random place 2-8 m from its point X and turned by a
    general rotation (scipy's Rotation.random) that still keeps X within 40 deg of the optical axis."""
    X = rng.uniform(-1, 1, (B, 3))
    centres = X[:, None] + rng.normal(size=(B, K, 3)) * rng.uniform(2, 8, (B, K, 1)) / np.sqrt(3)
    R = np.empty((B, K, 3, 3))
    for i in range(B):
        for k in range(K):
            z = X[i] - centres[i, k]
            z /= np.linalg.norm(z)
            look = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])[0]  # camera z axis -> the point
            turn = Rotation.random(random_state=int(rng.integers(2**31)))  # any rotation about the view ...
            tilt = Rotation.from_rotvec(turn.as_rotvec() / np.pi * np.deg2rad(40))  # ... within 40 deg of it
            R[i, k] = (look * tilt).inv().as_matrix()  # R_cam_world
    t = -np.einsum("bkij,bkj->bki", R, centres)
    return R, t, X


def _numpy_dlt(b, R, t):
    """Literal H&Z DLT (eq. 12.2 form x P3 - P1, y P3 - P2) on normalized coordinates, one point."""
    A = []
    for bk, Rk, tk in zip(b, R, t):
        P = np.hstack([Rk, tk[:, None]])
        x, y = bk[:2] / bk[2]
        A += [x * P[2] - P[0], y * P[2] - P[1]]
    Xh = np.linalg.svd(np.array(A))[2][-1]
    return Xh[:3] / Xh[3]


@pytest.mark.parametrize("K", [2, 3])
def test_triangulation_of_rotated_rigs_against_references(rng, K):
    # General rigs: every camera rotated (so R and R^T differ), 2-3 views. A ray built with R
    # instead of R^T, or a projection [R^T | t], misses here by metres.
    B = 20
    R, t, X = _look_at_rig(rng, B, K)
    q = np.einsum("bkij,bj->bki", R, X) + t
    assert np.all(q[..., 2] > 0)
    b = q / np.linalg.norm(q, axis=-1, keepdims=True)
    Xd, vd = triangulate_dlt(b, R, t)
    Xm, vm = triangulate_midpoint(b, R, t)
    np.testing.assert_allclose(np.asarray(Xd), X, atol=1e-9)
    np.testing.assert_allclose(np.asarray(Xm), X, atol=1e-9)
    assert np.asarray(vd).all() and np.asarray(vm).all()
    noisy = b + rng.normal(scale=1e-4, size=b.shape)
    Xd, _ = triangulate_dlt(noisy, R, t)
    Xm, _ = triangulate_midpoint(noisy, R, t)
    for i in range(B):
        ref = _numpy_dlt(noisy[i], R[i], t[i])
        if K == 2:  # OpenCV's DLT on the same normalized points and [R | t] projections
            P = [np.hstack([R[i, k], t[i, k][:, None]]) for k in range(2)]
            uv = [noisy[i, k, :2] / noisy[i, k, 2] for k in range(2)]
            h = cv2.triangulatePoints(P[0], P[1], uv[0][:, None], uv[1][:, None])[:, 0]
            np.testing.assert_allclose(ref, h[:3] / h[3], atol=1e-9)
        # evproc's DLT weights each view's rows by |b| x instead of x / z: the same point up to
        # the noise, about 1e-4 rad times the range.
        assert np.linalg.norm(np.asarray(Xd)[i] - ref) < 5e-3
        assert np.linalg.norm(np.asarray(Xm)[i] - ref) < 5e-3
    assert float(reprojection_residual_rad(Xd, noisy, R, t).max()) < 1e-3
    # A missing view (mask) is dropped from the solve: the other views still give X exactly.
    if K > 2:
        mask = np.ones((B, K), bool)
        mask[:, 0] = False
        wrong = b.copy()
        wrong[:, 0] = [0.0, 0.0, 1.0]
        np.testing.assert_allclose(np.asarray(triangulate_dlt(wrong, R, t, mask)[0]), X, atol=1e-9)
        np.testing.assert_allclose(np.asarray(triangulate_midpoint(wrong, R, t, mask)[0]), X, atol=1e-9)


def test_triangulation_of_a_rectified_pair_and_disparity(rng):
    B = 20
    Rs = np.broadcast_to(np.eye(3), (B, 2, 3, 3))
    t = np.zeros((B, 2, 3))
    t[:, 1, 0] = -0.3  # stereo baseline 0.3 m along x
    X = np.c_[rng.uniform(-1, 1, (B, 2)), rng.uniform(2, 10, B)]
    q = np.einsum("bkij,bj->bki", Rs, X) + t
    b = q / np.linalg.norm(q, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(triangulate_dlt(b, Rs, t)[0]), X, atol=1e-9)
    # Disparity formula: Z = f B / d on the same rectified pair (f = 1 in normalized units).
    d = b[:, 0, 0] / b[:, 0, 2] - b[:, 1, 0] / b[:, 1, 2]
    np.testing.assert_allclose(np.asarray(stereo_depth_from_disparity(d, 1.0, 0.3)), X[:, 2], rtol=1e-12)
