"""The ring's image motion within a window (pipelines/ring_motion.py) and the pose corrections that use
the moved image: tip curvature in the dot radius, the papers' centre on the camera ray, the conic's
scale from the tips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from evproc.kernels.camera import Camera, project
from evproc.pipelines import ring as ring_pipe
from evproc.pipelines.ring import RingDetection, RingModel
from evproc.pipelines.ring_motion import burst_velocity, compensated_image
from evproc.pipelines.ring_pose import (conic_pose, conic_scale_for, papers_pose, ring_pose, tip_dot_radius,
                                        tip_radius)
from evproc.pipelines.settings import RingSettings

from simdata import gt_positions, simulated

CAMERA = Camera("pinhole-radtan", 768, 640, np.array([600.0, 600.0, 383.5, 319.5, 0, 0, 0, 0, 0]))
D = 0.61


def _blinking_ring_events(rng, velocity_px_us, freq_hz=40.0, window_us=80_000):
    """Events of a 60 x 12 px elliptical ring moving at velocity_px_us, one burst per blink edge (each
    over ~1.5 ms, a few events per pixel), and its true extreme x at the window's mid time."""
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    shape = np.stack([60 * np.cos(a), 12 * np.sin(a)], axis=1)
    t, x, y = [], [], []
    for edge_us in np.arange(3_000.0, window_us, 0.5e6 / freq_hz):
        dt = edge_us + rng.exponential(400.0, (shape.shape[0], 4))
        pos = np.array([300.0, 300.0]) + shape[:, None, :] + velocity_px_us * dt[..., None]
        t.append(dt.ravel())
        x.append(np.rint(pos[..., 0]).ravel())
        y.append(np.rint(pos[..., 1]).ravel())
    t, x, y = (np.concatenate(v) for v in (t, x, y))
    order = np.argsort(t)
    mid_x = 300.0 + velocity_px_us[0] * window_us / 2 + np.array([-60.0, 60.0])
    return t[order], x[order], y[order], mid_x


@pytest.mark.parametrize("velocity", [(-2.5e-4, 0.5e-4), (1.0e-4, -1.5e-4)])
def test_burst_velocity_and_moved_image(rng, velocity):
    v = np.array(velocity)  # px/us: 20 px and 8-12 px over an 80 ms window
    t, x, y, mid_x = _blinking_ring_events(rng, v)
    est = burst_velocity(t, x, y, 40.0)
    np.testing.assert_allclose(est, v, atol=0.05 * np.linalg.norm(v))
    moved, counts = compensated_image(t, x, y, est, 40_000.0, 768, 640, min_events=2)
    # The union of the window's positions is |v_x| W wider than the ring; the moved image is the ring.
    assert np.ptp(x) > 120 + 0.8 * abs(v[0]) * 80_000
    np.testing.assert_allclose([moved[:, 0].min(), moved[:, 0].max()], mid_x, atol=1.5)
    assert counts.min() >= 2


def test_burst_velocity_needs_three_bursts():
    t = np.array([0.0] * 10 + [12_500.0] * 10)
    assert burst_velocity(t, np.zeros(20), np.zeros(20), 40.0) is None


def _model():
    return RingModel(camera=CAMERA, diameter_m=D, freq_hz=40.0, normal_body=np.array([0, 0, 1.0]),
                     center_body_m=np.zeros(3))


def _dotted_band(centre, elevation_rad, dot_px, n_leds=96, roll_rad=0.0):
    """Pixels and event counts of a level ring of LED dots (radius dot_px): a pixel's count falls off
    as dot_px^2 - d^2 with its distance d to the nearest LED (log intensity of a Gaussian dot);
    ``roll_rad`` turns the ring about the optical axis."""
    a = np.linspace(0, 2 * np.pi, n_leds, endpoint=False)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    e1, e2 = roll @ np.array([1.0, 0, 0]), roll @ np.array([0.0, np.sin(elevation_rad), np.cos(elevation_rad)])
    leds = centre + 0.5 * D * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    uv = np.asarray(project(CAMERA, leds)[0])
    lo, hi = np.floor(uv.min(0) - dot_px - 1), np.ceil(uv.max(0) + dot_px + 1)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    d2 = np.min(np.sum((grid[:, None, :] - uv[None]) ** 2, axis=2), axis=1)
    near = d2 <= dot_px**2
    return grid[near], 1.0 + dot_px**2 - d2[near], uv


def _det(xy, counts):
    x, y = xy[:, 0], xy[:, 1]
    pick = lambda keys: xy[np.lexsort(keys)[0]]  # noqa: E731 (ring.py's tie-break)
    return RingDetection(xy, pick((y, x)), pick((y, -x)), pick((x, y)), pick((x, -y)), xy.mean(axis=0), len(xy),
                         len(xy), 40.0, pixel_events=counts)


def test_tip_curvature_keeps_the_dot_radius_of_a_less_edge_on_ring():
    """Seen 12 deg above its plane at 8 m the ring's own tip is round (radius B^2/A ~ 1 px): the
    half-thickness walk crosses at r + 2 rho, not r; the ridge ellipse's rho takes the excess off."""
    centre = np.array([0.0, 0.0, 8.0])
    xy, counts, uv = _dotted_band(centre, np.radians(12.0), 2.5)
    det = _det(xy, counts)
    rho = tip_radius(det)
    a, b = np.ptp(uv[:, 0]) / 2, np.ptp(uv[:, 1]) / 2
    assert abs(rho - b * b / a) < 0.25
    for side, tip in (("left", uv[:, 0].min()), ("right", uv[:, 0].max())):
        outer = det.left[0] if side == "left" else det.right[0]
        sign = 1.0 if side == "left" else -1.0
        with_rho = outer + sign * (tip_dot_radius(xy, side, rho) - 0.5)
        without = outer + sign * (tip_dot_radius(xy, side) - 0.5)
        assert abs(with_rho - tip) < 0.75
        assert abs(without - tip) > 2.0
    row = ring_pose(det, RingSettings(method="papers"), _model())
    assert abs(row["distance_m"] / np.linalg.norm(centre) - 1.0) < 0.04


def test_papers_centre_lies_on_the_camera_ray():
    """Eq. (8) gives y = rho sin(phi) sin(theta): zero for a ring above the image's vertical centre line."""
    centre = np.array([0.0, -1.2, 6.0])
    xy, counts, _ = _dotted_band(centre, np.radians(10.0), 0.75)  # a 1 px wide band, no dot radius
    det = _det(xy, counts)
    model = _model()
    on_ray = papers_pose(det, model, dot_radius=False)
    eq8 = papers_pose(det, model, dot_radius=False, bearing=False)
    err = lambda row: np.linalg.norm([row["x_m"], row["y_m"], row["z_m"]] - centre)  # noqa: E731
    assert err(on_ray) < 0.02 * np.linalg.norm(centre)
    assert err(eq8) > 0.1 * np.linalg.norm(centre)


def test_conic_scale_from_the_tips_on_a_nearly_edge_on_band():
    """A ring 3 deg from edge-on: the band (dots of 4 px) hides the 3 px minor axis, the plane cut is
    off by > 10 %, the tips' diameter is not."""
    centre = np.array([0.3, 0.0, 4.0])
    xy, counts, _ = _dotted_band(centre, np.radians(3.0), 4.0)
    det = _det(xy, counts)
    model = _model()
    base = RingSettings(prior_normal_cam=(0.0, -1.0, 0.0), max_size_disagreement=0.0)
    tips = conic_pose(det, base, model)
    plane = conic_pose(det, replace(base, conic_scale="plane"), model)
    rel = lambda row: row["distance_m"] / np.linalg.norm(centre) - 1.0  # noqa: E731
    assert abs(rel(tips)) < 0.02
    assert abs(rel(plane)) > 0.05


def test_conic_scale_auto_takes_the_plane_where_the_ring_shows_its_hole():
    """A ring 38 deg from its plane at 5 m (dots of 4.5 px): its own tip radius of curvature (~10 px)
    exceeds the dot, the tip walk leaves r ~ 0 and the tips' scale is ~10 % short; ``auto`` sees
    rho > r and takes the plane cut (within 2 %). 3 deg from edge-on it keeps the tips."""
    model = _model()
    rel = lambda row, c: row["distance_m"] / np.linalg.norm(c) - 1.0  # noqa: E731
    centre = np.array([0.3, 0.5, 5.0])
    el = np.radians(38.0)
    xy, counts, _ = _dotted_band(centre, el, 4.5)
    det = _det(xy, counts)
    base = RingSettings(prior_normal_cam=(0.0, -np.cos(el), np.sin(el)), max_size_disagreement=0.0)
    assert tip_radius(det) > max(tip_dot_radius(xy, side, tip_radius(det)) for side in ("left", "right"))
    assert abs(rel(conic_pose(det, replace(base, conic_scale="tips", dot_radius_band=False), model), centre)) > 0.05
    assert abs(rel(conic_pose(det, base, model), centre)) < 0.02
    # The band's dot radius (its runs where the hole is open are 2 r) restores the tips' scale too.
    assert abs(rel(conic_pose(det, replace(base, conic_scale="tips", dot_radius_band=True), model), centre)) < 0.02
    # The plane cut uses the band-passed pixels before motion compensation where the detection has them.
    assert conic_scale_for(replace(det, band_pixels_xy=xy[::2]), base)[1].shape[0] == xy[::2].shape[0]
    centre = np.array([0.3, 0.0, 4.0])
    xy, counts, _ = _dotted_band(centre, np.radians(3.0), 4.0)
    edge_on = RingSettings(prior_normal_cam=(0.0, -1.0, 0.0), max_size_disagreement=0.0)
    assert conic_scale_for(_det(xy, counts), edge_on)[0] == "tips"


@pytest.mark.parametrize("roll_deg", [0.0, 20.0])
def test_papers_key_points_auto_from_the_band_ellipse_where_the_ring_shows_its_hole(roll_deg):
    """The same ring 38 deg from its plane at 5 m: the papers' key points from the tip walk (r ~ 0 left,
    the extreme pixels a dot radius outside the LED circle) put it ~10 % short; ``papers_key_points:
    auto`` takes the major-axis terminals of the band's mid-line ellipse and eq. (7) on their distance,
    within 2 % per axis also with the ellipse turned 20 deg in the image (whose extreme points are
    3.5 % closer together than its major axis). 3 deg from edge-on the key points stay the tips'."""
    model = _model()
    centre = np.array([0.3, 0.5, 5.0])
    xy, counts, _ = _dotted_band(centre, np.radians(38.0), 4.5, roll_rad=np.radians(roll_deg))
    det = _det(xy, counts)
    s = RingSettings(method="papers")
    err = lambda row: (np.array([row["x_m"], row["y_m"], row["z_m"]]) - centre) / np.linalg.norm(centre)  # noqa: E731
    assert np.max(np.abs(err(ring_pose(det, s, model)))) < 0.02
    walk_only = replace(s, papers_key_points="tips", dot_radius_band=False)
    assert np.max(np.abs(err(ring_pose(det, walk_only, model)))) > 0.05
    # The band's dot radius (its runs where the hole is open are 2 r) restores the tips' key points too.
    assert np.max(np.abs(err(ring_pose(det, replace(walk_only, dot_radius_band=True), model)))) < 0.02
    xy, counts, _ = _dotted_band(np.array([0.3, 0.0, 4.0]), np.radians(3.0), 4.0)
    edge_on = _det(xy, counts)
    assert ring_pose(edge_on, s, model) == ring_pose(edge_on, replace(s, papers_key_points="tips"), model)


def test_motion_compensation_on_a_simulated_near_window(tmp_path):
    """At 3 m the ring's image moves ~15 px in a window (seed 7, window 2): from the moved image both
    methods' range is within 2.5 % of the truth, from the union of the window's positions 6-10 % short
    with the papers' frame count (``frame_runs: false``; counted as runs of frames, the default, the
    union's band-passed pixels differ and it is 1.1-3.3 % short, the moved image the same)."""
    r = 3.0
    sim = simulated(tmp_path, "ring", 0.3, range_m=r, altitude_m=0.5 + 0.35 * r, seed=7)
    from test_ring_scene_windows import _setup

    settings, model, ev = _setup(sim)
    settings = replace(settings, frame_runs=False)
    window_us, step_us = ring_pipe.window_us_step(settings)
    t0 = 2 * step_us
    w = ev.slice(int(np.searchsorted(ev.t, t0)), int(np.searchsorted(ev.t, t0 + window_us)))
    truth = np.linalg.norm(gt_positions(sim, np.array([t0 + window_us // 2]))[0])
    moved = ring_pipe.find_ring(w, t0, settings, model).ring
    union = ring_pipe.find_ring(w, t0, replace(settings, motion_compensation=False), model).ring
    assert moved.velocity_px_s is not None and np.linalg.norm(moved.velocity_px_s) > 100
    assert union.velocity_px_s is None
    assert moved.band_pixels_xy is not None and union.band_pixels_xy is None
    np.testing.assert_array_equal(np.sort(moved.band_pixels_xy, axis=0), np.sort(union.pixels_xy, axis=0))
    for method in ("papers", "conic"):
        s = replace(settings, method=method)
        assert abs(ring_pose(moved, s, model)["distance_m"] / truth - 1.0) < 0.025, method
        assert abs(ring_pose(union, s, model)["distance_m"] / truth - 1.0) > 0.04, method
    runs = ring_pipe.find_ring(w, t0, replace(settings, frame_runs=True), model).ring
    for method in ("papers", "conic"):
        assert abs(ring_pose(runs, replace(settings, frame_runs=True, method=method), model)["distance_m"]
                   / truth - 1.0) < 0.025, method
