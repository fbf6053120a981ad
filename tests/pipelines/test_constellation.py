"""Constellation pipeline on synthetic square-wave blobs: identity by frequency, rejection, pose."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.kernels.camera import Camera
from evproc.pipelines.constellation import ConstellationModel, assign_leds, process_chunk
from evproc.pipelines.settings import ConstellationSettings
from evproc.pipelines.windows import split_table

from synth import blinking_blobs

W, H = 640, 480
FREQS = np.array([4000.0, 2000.0, 4000.0 / 3.0, 1000.0])
ARM = 0.25 / np.sqrt(2)
POSITIONS = np.array([[ARM, ARM, -0.02], [ARM, -ARM, -0.02], [-ARM, -ARM, -0.02], [-ARM, ARM, -0.02]])
NORMALS = POSITIONS * [1, 1, 0] / ARM / np.sqrt(2)


def _model(camera):
    return ConstellationModel(camera=camera, led_ids=np.arange(4), led_positions_m=POSITIONS,
                              led_normals=NORMALS, led_freqs_hz=FREQS)


def _true_pose(rng):
    # Seen from the side: body x (forward) = camera +x, body y (left) = camera +z, body z (up) = camera -y.
    base = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    R = Rotation.from_rotvec(rng.normal(scale=0.25, size=3)).as_matrix() @ base
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(2.0, 3.5)])
    return R, t


def _pixels(camera, R, t):
    uv, _ = cv2.projectPoints(POSITIONS, cv2.Rodrigues(R)[0], t, camera.camera_matrix(), np.zeros(5))
    return uv[:, 0, :]


def _separated_pose(rng, camera):
    """A pose whose LED images are >= 8 px apart (edge-on views merge two LEDs into one blob)."""
    while True:
        R, t = _true_pose(rng)
        uv = np.round(_pixels(camera, R, t)).astype(int)
        if min(np.linalg.norm(uv[i] - uv[j]) for i in range(4) for j in range(i)) >= 8:
            return R, t, uv


def _run_window(rng, blobs, settings=ConstellationSettings()):
    ev = blinking_blobs(rng, blobs, t0_us=0, t1_us=settings.window_us, width=W, height=H, noise_per_s=20_000)
    camera = Camera.pinhole_from_fov(W, H, 70.0, 55.0)
    poses, dets = split_table(process_chunk(ev, t0_us=0, n_windows=1, settings=settings, model=_model(camera)))
    return camera, poses, dets


def test_identity_by_frequency_and_rejection_of_unknown_blinkers(rng):
    blobs = [(100, 100, 4000.0), (300, 120, 2000.0), (500, 300, 4000.0 / 3), (200, 400, 1000.0),
             (400, 200, 1500.0), (550, 60, 3000.0)]
    _, _, dets = _run_window(rng, blobs)
    found = {(int(round(x)), int(round(y))): int(i) for x, y, i in zip(dets["x_px"], dets["y_px"], dets["led_id"])}
    assert found == {(100, 100): 0, (300, 120): 1, (500, 300): 2, (200, 400): 3, (400, 200): -1, (550, 60): -1}
    strong = dets["led_id"] >= 0
    np.testing.assert_allclose(dets["freq_hz"][strong], FREQS[dets["led_id"][strong]], rtol=0.02)


def test_two_blobs_claiming_one_led():
    led = np.array([1, 1, 1, 2, -1])
    blobs = {"led_id": led, "xy": np.array([[10.0, 10], [14, 10], [200, 200], [50, 50], [0, 0]]),
             "n_events": np.array([30, 10, 50, 5, 5]), "snr": np.array([9.0, 3, 5, 1, 1])}
    out, centroids, ambiguous = assign_leds(blobs, merge_radius_px=8.0)
    assert ambiguous and out.tolist() == [1, 1, -1, 2, -1]
    np.testing.assert_allclose(centroids, [[11.0, 10.0], [50.0, 50.0]])


@pytest.mark.parametrize("trial", range(4))
def test_pose_with_one_led_occluded_matches_truth(rng, trial):
    camera = Camera.pinhole_from_fov(W, H, 70.0, 55.0)
    R, t, uv = _separated_pose(rng, camera)
    # The LED whose emission axis points most directly away is the one the airframe hides.
    p_cam = POSITIONS @ R.T + t
    hidden = int(np.argmin(np.sum((NORMALS @ R.T) * -p_cam, axis=1)))
    blobs = [(u, v, f) for i, ((u, v), f) in enumerate(zip(uv, FREQS)) if i != hidden]
    _, poses, dets = _run_window(rng, blobs)
    assert poses["valid"][0] and poses["n_leds"][0] == 3
    assert poses["leds_used"][0] == ",".join(str(i) for i in range(4) if i != hidden)
    # Integer-rounded centroids: 0.5 px of noise at f ~ 460 px and 0.35 m baseline, 2-3.5 m away.
    est = np.array([poses["x_m"][0], poses["y_m"][0], poses["z_m"][0]])
    assert np.linalg.norm(est - t) < 0.08 * np.linalg.norm(t)
    # Independent solver on the same centroids: our pose must be one of OpenCV's P3P solutions.
    keep = [i for i in range(4) if i != hidden]
    seen = np.stack([dets["x_px"], dets["y_px"]], axis=1)[np.argsort(dets["led_id"])]
    n, rvecs, tvecs = cv2.solveP3P(POSITIONS[keep], seen, camera.camera_matrix(), np.zeros(5),
                                   flags=cv2.SOLVEPNP_P3P)
    assert min(np.linalg.norm(tv.ravel() - est) for tv in tvecs) < 1e-6 * np.linalg.norm(t) + 1e-9


def test_window_without_blobs_has_no_pose(rng):
    _, poses, dets = _run_window(rng, [(300, 300, 1500.0)])
    assert not poses["valid"][0] and poses["t_us"][0] == 10_000 and dets["led_id"].tolist() == [-1]


def test_refine_pose_converges_to_exact_pose(rng):
    from evproc.pipelines.pose import refine_pose

    R, t = _true_pose(rng)
    pts = POSITIONS + rng.normal(scale=0.02, size=POSITIONS.shape)
    b = pts @ R.T + t
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    R0 = Rotation.from_rotvec(rng.normal(scale=0.03, size=3)).as_matrix() @ R
    R_est, t_est = refine_pose(R0, t + rng.normal(scale=0.05, size=3), b, pts, iterations=15)
    np.testing.assert_allclose(R_est, R, atol=1e-8)
    np.testing.assert_allclose(t_est, t, atol=1e-8)


def test_pose_with_four_leds_matches_opencv_pnp(rng):
    camera = Camera.pinhole_from_fov(W, H, 70.0, 55.0)
    R, t, uv = _separated_pose(rng, camera)
    settings = ConstellationSettings(pose=dataclasses.replace(ConstellationSettings().pose, min_facing_cos=-1.0))
    _, poses, dets = _run_window(rng, [(u, v, f) for (u, v), f in zip(uv, FREQS)], settings)
    assert poses["valid"][0] and poses["n_leds"][0] == 4 and poses["leds_used"][0] == "0,1,2,3"
    seen = np.stack([dets["x_px"], dets["y_px"]], axis=1)[np.argsort(dets["led_id"])]
    ok, rvec, tvec = cv2.solvePnP(POSITIONS, seen, camera.camera_matrix(), np.zeros(5), flags=cv2.SOLVEPNP_SQPNP)
    est = np.array([poses["x_m"][0], poses["y_m"][0], poses["z_m"][0]])
    # Both minimise a reprojection error (ours on the bearing sphere, OpenCV in pixels): near-equal optima.
    assert np.linalg.norm(est - tvec.ravel()) < 2e-3 * np.linalg.norm(t)
    assert poses["residual_px"][0] < 1.0
