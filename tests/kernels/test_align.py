"""Umeyama / Kabsch alignment against evo's implementation and scipy's Kabsch on fresh random points."""

import numpy as np
import pytest
from evo.core.geometry import umeyama_alignment
from scipy.spatial.transform import Rotation

from evproc.kernels.align import umeyama


@pytest.mark.parametrize("with_scale", [False, True])
@pytest.mark.parametrize("n", [3, 4, 50])
def test_matches_evo_on_noisy_points(rng, with_scale, n):
    x = rng.normal(size=(n, 3)) * rng.uniform(0.1, 10)
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    y = rng.uniform(0.5, 2.0) * x @ R.T + rng.normal(size=3) + rng.normal(scale=0.01, size=(n, 3))
    r, t, c, ok = umeyama(x, y, with_scale=with_scale)
    r_e, t_e, c_e = umeyama_alignment(x.T, y.T, with_scale)
    assert ok
    np.testing.assert_allclose(r, r_e, atol=1e-10)
    np.testing.assert_allclose(t, t_e, atol=1e-9)
    assert c == pytest.approx(c_e, rel=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_without_scale_is_scipys_kabsch_and_exact_on_noise_free_points(rng):
    x = rng.normal(size=(6, 3))
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    t_true = rng.normal(size=3)
    y = x @ R.T + t_true
    r, t, c, ok = umeyama(x, y, with_scale=False)
    assert ok and c == 1.0
    np.testing.assert_allclose(r, R, atol=1e-10)
    np.testing.assert_allclose(t, t_true, atol=1e-10)
    ref, _ = Rotation.align_vectors(y - y.mean(0), x - x.mean(0))
    np.testing.assert_allclose(ref.as_matrix(), r, atol=1e-8)


def test_reflected_points_still_give_a_rotation(rng):
    x = rng.normal(size=(8, 3))
    y = x * [1.0, 1.0, -1.0]  # a mirror image: the best proper rotation, never a reflection
    r, _, _, ok = umeyama(x, y, with_scale=False)
    r_e, _, _ = umeyama_alignment(x.T, y.T, False)
    assert ok and np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r, r_e, atol=1e-10)


def test_degenerate_points_are_flagged_and_bad_shapes_raise(rng):
    line = np.outer(rng.normal(size=5), rng.normal(size=3))
    assert not umeyama(line, line + 1.0, with_scale=True)[3]
    assert not umeyama(np.zeros((4, 3)), np.zeros((4, 3)), with_scale=False)[3]
    with pytest.raises(ValueError, match=r"umeyama: x and y must both have shape \(N, 3\)"):
        umeyama(np.zeros((4, 3)), np.zeros((4, 2)), with_scale=False)
    with pytest.raises(ValueError, match="needs >= 3 point pairs, got 2"):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)), with_scale=False)


@pytest.mark.parametrize("n", [4, 30])
def test_reflected_points_with_scale_match_evo(rng, n):
    # Eq. 42's scale is tr(D S) / sigma_x^2: with a mirror image S = diag(1, 1, -1) lowers it by
    # twice the smallest singular value; dropping S overestimates c and t.
    x = rng.normal(size=(n, 3)) * [3.0, 2.0, 1.0]
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    y = rng.uniform(0.5, 2.0) * (x * [1.0, 1.0, -1.0]) @ R.T + rng.normal(size=3) + rng.normal(scale=0.01, size=(n, 3))
    r, t, c, ok = umeyama(x, y, with_scale=True)
    r_e, t_e, c_e = umeyama_alignment(x.T, y.T, True)
    assert ok and np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r, r_e, atol=1e-10)
    np.testing.assert_allclose(t, t_e, atol=1e-9)
    assert c == pytest.approx(c_e, rel=1e-12)
