"""Ring band mid-line: the ellipse fitted to it matches the band's true centre line (analytic reference)."""

import numpy as np
import pytest

from evproc.pipelines.ring_pose import band_midline, ellipse_conic


def _axes(q):
    """Centre (2,) and sorted full axes (2,) of a 3x3 ellipse conic."""
    a = q[:2, :2]
    c = np.linalg.solve(a, -q[:2, 2])
    return c, np.sort(2 / np.sqrt(np.linalg.eigvalsh(a / (c @ a @ c - q[2, 2]))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_midline_fit_recovers_centre_line_of_thick_band(seed):
    rng = np.random.default_rng(seed)
    semi = np.sort(rng.uniform(20, 80, 2))[::-1]  # px, an elongated ring image
    centre = rng.uniform(100, 200, 2)
    tilt = rng.uniform(0, np.pi)
    width_px = 8.0
    # Pixels of a band of constant width about the ellipse: offset along the outward normal.
    s = rng.uniform(0, 2 * np.pi, 20_000)
    on = np.stack([semi[0] * np.cos(s), semi[1] * np.sin(s)], 1)
    normal = np.stack([semi[1] * np.cos(s), semi[0] * np.sin(s)], 1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    pts = on + normal * rng.uniform(-width_px / 2, width_px / 2, (len(s), 1))
    rot = np.array([[np.cos(tilt), -np.sin(tilt)], [np.sin(tilt), np.cos(tilt)]])
    pts = np.round(pts @ rot.T + centre)  # integer pixels, like an event image
    c_mid, ax_mid = _axes(ellipse_conic(band_midline(pts, 64)))
    _, ax_all = _axes(ellipse_conic(pts))
    truth = 2 * semi[::-1]
    assert np.allclose(c_mid, centre, atol=0.5)
    assert np.allclose(ax_mid, truth, rtol=0.01)
    # The plain fit is biased (too round); the mid-line fit is closer on the minor axis.
    assert abs(ax_mid[0] - truth[0]) < abs(ax_all[0] - truth[0])


def test_midline_without_ellipse_returns_points():
    line = np.stack([np.arange(10.0), np.arange(10.0)], 1)
    assert np.array_equal(band_midline(line, 64), line)
