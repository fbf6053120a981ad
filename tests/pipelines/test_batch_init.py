"""The batch estimator's initial trajectory: the least-cost path through every P3P root of the 3-LED windows."""

import numpy as np
from scipy.spatial.transform import Rotation

from evproc.kernels.camera import project
from evproc.pipelines import batch
from evproc.pipelines.batch_init import best_path, hypotheses
from evproc.pipelines.pose import p3p_roots
from evproc.pipelines.settings import PoseSettings

from tests.pipelines.test_batch import LEDS, SETTINGS, _flight


def _roots_and_rows(rng, n, wrong):
    """A flight seen by 3 LEDs (exact images) between 10 windows at each end that see 4, its P3P
    roots, and per-window rows that hold the true root except in ``wrong`` (N,) bool, where they
    hold the other plausible root (the truth where 4 LEDs are seen)."""
    t, R, rows, _, model, _ = _flight(rng, n)
    uv = np.asarray(project(model.camera, np.einsum("nij,lj->nli", R, LEDS) + t[:, None])[0])
    used = np.tile([True, True, True, False], (n, 1))
    Rr, tr, ok = p3p_roots(model.camera, uv, used, LEDS, LEDS, PoseSettings())
    err = np.where(ok, np.linalg.norm(tr - t[:, None], axis=2), np.inf)
    # The coplanar square leaves two plausible roots in every window: the truth and one about
    # 0.35 m farther (the attitude flipped about the line of sight).
    assert np.all(ok.sum(axis=1) == 2) and np.all(np.sort(err, axis=1)[:, 1] > 0.2)
    assert np.all(err.min(axis=1) < 1e-6)
    k = np.arange(n)
    four = (k < 10) | (k >= n - 10)
    used[four] = True
    pick = np.where(wrong & ~four, np.argsort(err, axis=1)[:, 1], np.argmin(err, axis=1))
    rows["valid"][:] = True
    rows["x_m"][:], rows["y_m"][:], rows["z_m"][:] = tr[k, pick].T
    rows["qx"][:], rows["qy"][:], rows["qz"][:], rows["qw"][:] = Rotation.from_matrix(Rr[k, pick]).as_quat().T
    roots = hypotheses(rows, uv, used, model.camera, LEDS, LEDS, PoseSettings())
    return t, rows, roots, (Rr, tr, ok)


def test_short_runs_of_wrong_roots_ranked_first_are_left_for_the_continuous_path(rng):
    """Two 2-window runs whose per-window pose is P3P's other plausible root (the per-window
    solver's pick where it ranks that root first): the per-window poses' chain follows them (the
    jump is within the plausible reach), the path through all the roots does not (two moves of
    0.35 m cost more than two windows' other root)."""
    n = 120
    k = np.arange(n)
    wrong = ((k >= 40) & (k < 42)) | ((k >= 80) & (k < 82))
    t, rows, roots, _ = _roots_and_rows(rng, n, wrong)
    old = batch.initial_states(rows["t_us"], rows, SETTINGS)
    assert np.all(np.linalg.norm(old.t - t, axis=1)[wrong] > 0.2)
    new = batch.initial_states(rows["t_us"], rows, SETTINGS, roots)
    np.testing.assert_allclose(new.t, t, atol=1e-6)


def test_the_path_does_not_depend_on_the_order_of_the_roots(rng):
    n = 120
    wrong = (np.arange(n) >= 40) & (np.arange(n) < 80)
    t, rows, _, (Rr, tr, ok) = _roots_and_rows(rng, n, wrong)
    ts = rows["t_us"] * 1e-6
    pick = best_path(ts, tr, ok, SETTINGS)
    perm = np.stack([rng.permutation(4) for _ in range(n)])
    take = np.take_along_axis
    pick_p = best_path(ts, take(tr, perm[..., None], axis=1), take(ok, perm, axis=1), SETTINGS)
    np.testing.assert_array_equal(perm[np.arange(n), pick_p], pick)


def test_an_isolated_implausible_pose_is_dropped_and_interpolated(rng):
    """One window's only hypothesis 3 m off: dropped (cost 1), not followed (beyond its reach)."""
    n = 60
    t, rows, _, (Rr, tr, ok) = _roots_and_rows(rng, n, np.zeros(n, bool))
    near = np.argmin(np.where(ok, np.linalg.norm(tr - t[:, None], axis=2), np.inf), axis=1)
    ok1 = np.zeros_like(ok)
    ok1[np.arange(n), near] = True
    tr = tr.copy()
    tr[30, near[30]] += [3.0, 0, 0]
    pick = best_path(rows["t_us"] * 1e-6, tr, ok1, SETTINGS)
    assert pick[30] == -1 and np.all(np.delete(pick, 30) == np.delete(near, 30))
