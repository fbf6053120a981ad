"""Ring shape measures against a numpy brute force (dense perimeter sampling, explicit sectors)."""

import jax.numpy as jnp
import numpy as np
import pytest

from evproc.kernels.ring_score import inner_coverage, ring_shape, sampson_distance


def _ellipse(rng):
    a, b = np.sort(rng.uniform(8, 60, 2))[::-1]
    return a, b, rng.uniform(0, np.pi), rng.uniform(100, 300, 2)


def _conic(a, b, th, c):
    """[A..F] of the ellipse with semi-axes a >= b, major axis at angle th, centre c (independent algebra)."""
    ct, st = np.cos(th), np.sin(th)
    R = np.array([[ct, -st], [st, ct]])
    M = R @ np.diag([1 / a**2, 1 / b**2]) @ R.T
    Q = np.zeros((3, 3))
    Q[:2, :2] = M
    Q[:2, 2] = Q[2, :2] = -M @ c
    Q[2, 2] = c @ M @ c - 1
    return np.array([Q[0, 0], 2 * Q[0, 1], Q[1, 1], 2 * Q[0, 2], 2 * Q[1, 2], Q[2, 2]])


def _perimeter(a, b, th, c, n=20000):
    s = np.linspace(0, 2 * np.pi, n, endpoint=False)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return c + np.stack([a * np.cos(s), b * np.sin(s)], 1) @ R.T


@pytest.mark.parametrize("trial", range(4))
def test_sampson_distance_is_the_geometric_distance_near_the_ellipse(rng, trial):
    a, b, th, c = _ellipse(rng)
    per = _perimeter(a, b, th, c)
    pts = per[rng.integers(0, len(per), 200)] + rng.normal(scale=0.02 * b, size=(200, 2))
    d_true = np.min(np.linalg.norm(pts[:, None] - per[None], axis=2), axis=1)
    d = np.asarray(sampson_distance(pts, _conic(a, b, th, c)))
    # First order in the distance: equal to ~a few % of the distance itself this close.
    np.testing.assert_allclose(d, d_true, rtol=0.1, atol=0.02)


@pytest.mark.parametrize("trial", range(4))
def test_ring_shape_matches_brute_force(rng, trial):
    a, b, th, c = _ellipse(rng)
    per = _perimeter(a, b, th, c)
    # An arc of random extent with radial scatter, padded with masked junk.
    keep = per[: rng.integers(len(per) // 3, len(per))][::37]
    pts = keep + rng.normal(scale=1.0, size=keep.shape)
    n_pad = 50
    padded = np.concatenate([pts, rng.uniform(0, 500, (n_pad, 2))])
    mask = np.arange(len(padded)) < len(pts)
    conic = _conic(a, b, th, c)
    sh = ring_shape(padded, mask, conic, n_sectors=16)
    d_true = np.min(np.linalg.norm(pts[:, None] - per[None], axis=2), axis=1)
    assert float(sh.residual) == pytest.approx(np.sqrt(np.mean(d_true**2)) / a, rel=0.1)
    assert float(sh.major_px) == pytest.approx(a) and float(sh.minor_px) == pytest.approx(b)
    np.testing.assert_allclose(np.asarray(sh.centre), c, atol=1e-9)
    # Sectors by the eccentric angle of each point, one at a time.
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    filled = set()
    for p in pts:
        u, v = R.T @ (p - c)
        filled.add(int(np.floor((np.arctan2(v / b, u / a) + np.pi) / (2 * np.pi) * 16)) % 16)
    assert float(sh.fill) == pytest.approx(len(filled) / 16)


def test_inner_coverage_of_disc_and_annulus(rng):
    a, b, th, c = 30.0, 18.0, 0.4, np.array([100.0, 90.0])
    conic = _conic(a, b, th, c)
    gy, gx = np.mgrid[40:140, 40:160]
    grid = np.stack([gx.ravel(), gy.ravel()], 1).astype(float)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    uv = (grid - c) @ R
    r = np.hypot(uv[:, 0] / a, uv[:, 1] / b)
    valid = np.ones(len(grid), bool)
    annulus = (r > 0.8) & (r < 1.2)
    disc = r < 1.2
    noisy = annulus | (rng.uniform(size=len(grid)) < 0.1)
    assert float(inner_coverage(grid, annulus, valid, conic, 0.4)) == 0.0
    assert float(inner_coverage(grid, disc, valid, conic, 0.4)) == 1.0
    inside = r < 0.4
    assert float(inner_coverage(grid, noisy, valid, conic, 0.4)) == pytest.approx(noisy[inside].mean())
    assert np.isnan(float(inner_coverage(grid, disc, np.zeros(len(grid), bool), conic, 0.4)))


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("angle", [0.0, 0.3, -1.2, np.pi / 2])
def test_ellipse_parameters_axis_angle_also_axis_aligned(sign, angle):
    """The major axis's angle (mod pi) of conics of either overall sign; an exactly axis-aligned
    ellipse (B = 0, major along x: the fit to a symmetric pixel set) gave +-pi/2, the minor axis, and
    the hollow test then looked along the band instead of across the hole."""
    from evproc.kernels.ring_conic import ellipse_parameters

    a, b, centre = 36.0, 8.0, np.array([160.0, 120.0])
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    m = rot @ np.diag([1 / a**2, 1 / b**2]) @ rot.T
    lin = -2 * m @ centre
    conic = sign * np.array([m[0, 0], 2 * m[0, 1], m[1, 1], lin[0], lin[1], centre @ m @ centre - 1])
    got_centre, axes, got = (np.asarray(v) for v in ellipse_parameters(jnp.asarray(conic / np.linalg.norm(conic))))
    np.testing.assert_allclose(got_centre, centre, atol=1e-6)
    np.testing.assert_allclose(axes, [a, b], rtol=1e-6)
    assert abs(np.sin(got - angle)) < 1e-6
