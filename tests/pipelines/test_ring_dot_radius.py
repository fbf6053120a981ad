"""The papers' key points corrected for the LED dots' image radius (ring_dot.tip_dot_radius)."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.kernels.camera import Camera, project
from evproc.pipelines.ring import RingDetection, RingModel
from evproc.pipelines.ring_pose import ring_pose, tip_dot_radius
from evproc.pipelines.settings import RingSettings

D = 1.0


def _dotted_ring(camera, range_m, elevation_rad, n_leds, dot_px):
    """Pixels (x, y) of a level ring of n_leds LED dots of image radius dot_px, seen from above."""
    centre = np.array([0.0, 0.0, range_m])
    a = np.linspace(0, 2 * np.pi, n_leds, endpoint=False)
    # Ring plane: x and the horizontal direction tilted by the elevation (nearly edge-on).
    e2 = np.array([0.0, np.sin(elevation_rad), np.cos(elevation_rad)])
    leds = centre + 0.5 * D * (np.cos(a)[:, None] * np.array([1.0, 0, 0]) + np.sin(a)[:, None] * e2)
    uv = np.asarray(project(camera, leds)[0])
    gx, gy = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float64)
    near = np.zeros(len(grid), bool)
    for p in uv:
        near |= np.sum((grid - p) ** 2, axis=1) <= dot_px**2
    return grid[near], uv, centre


def _det(xy):
    x, y = xy[:, 0], xy[:, 1]
    pick = lambda keys: xy[np.lexsort(keys)[0]]  # noqa: E731 (ring.py's tie-break)
    return RingDetection(xy, pick((y, x)), pick((y, -x)), pick((x, y)), pick((x, -y)), xy.mean(axis=0), len(xy),
                         len(xy), 40.0)


@pytest.mark.parametrize("dot_px", [3.0, 6.0])
def test_dot_radius_corrects_the_papers_range(dot_px):
    camera = Camera("pinhole-radtan", 768, 640, np.array([600.0, 600.0, 383.5, 319.5, 0, 0, 0, 0, 0]))
    model = RingModel(camera=camera, diameter_m=D, freq_hz=40.0, normal_body=np.array([0, 0, 1.0]),
                      center_body_m=np.zeros(3))
    xy, uv, centre = _dotted_ring(camera, 4.0, np.radians(4.0), 96, dot_px)
    det = _det(xy)
    # Each extreme pixel lies about one dot radius beyond the LED circle: the span is too wide ...
    assert det.right[0] - det.left[0] > np.ptp(uv[:, 0]) + 1.5 * dot_px
    # ... the profile at each end gives the radius back: the corrected key points lie on the LED circle's
    # tips (to 1.5 px; tip_dot_radius counts from the extreme pixel's outer edge, half a pixel out) ...
    u_left = det.left[0] + tip_dot_radius(xy, "left") - 0.5
    u_right = det.right[0] - tip_dot_radius(xy, "right") + 0.5
    np.testing.assert_allclose([u_left, u_right], [uv[:, 0].min(), uv[:, 0].max()], atol=1.5)
    # ... and the papers' eq. (7) range from the corrected key points is within 2 % (uncorrected: 3-6 % short).
    row = ring_pose(det, RingSettings(method="papers"), model)
    assert abs(row["distance_m"] / np.linalg.norm(centre) - 1.0) < 0.02
