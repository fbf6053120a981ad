"""Initial trajectory of the batch estimator: one pose hypothesis per window, chosen by dynamic programming.

A window that sees exactly 3 LEDs has up to four P3P poses (Ding et al. 2023), and all of them
reproject the three LEDs exactly: the per-window solver keeps the one whose LEDs face the camera
most squarely, which need not be the true one (a flat marker seen from 6-9 m leaves two plausible
roots, the truth and its attitude flipped about the line of sight about 0.35 m farther; both move
continuously, so the per-window poses follow whichever was ranked first). The extra LED of a
4+-LED window decides among the roots, so such a window has one hypothesis. The trajectory is the
path through the windows' hypotheses, one per window or none (a dropped window), of least cost
(Viterbi over windows x hypotheses, with a skip):

- moving from hypothesis p_j (window j) to p_i (the next kept window, dt later) costs
  (|p_i - p_j| / r)^2 with the reach r = ``init_max_speed_mps`` dt + max(``init_min_jump_m``,
  ``init_tolerance`` |p_i|) (a bounded speed plus the per-window poses' own error); a move beyond
  the reach is not allowed;
- dropping a window that has a hypothesis costs 1, as much as a move of the full reach;
- keeping a root other than the per-window solver's pick (the one whose LEDs face the camera most
  squarely) costs ``init_alternative_cost`` per window: two root tracks often both move
  continuously (a flat marker's), and then only the LEDs' facing tells them apart (by continuity
  alone the path took the wrong one on two 4 m flights without 4-LED windows, MAE 1.5 -> 32 mm,
  bench/RESULTS.md, issue 17).

So a run of wrong roots costs the moves into and out of it, the run of true roots beside it only
its own small moves, and the path keeps the root that joins the windows that decide (4+ LEDs, or
the end of the ambiguity); an isolated implausible pose is dropped. Where every hypothesis of a
stretch is wrong (an identity on a reflection: no P3P root is near the truth) the path can only
drop the stretch, which it does when the stretch holds fewer windows with hypotheses than those it
would have to drop to follow it (bench/RESULTS.md, issue 17: the 20 s fisheye flight's 74-window
stretch does not). A path may skip at most ``_LOOKBACK_S`` in one go. The cost depends on the
hypotheses, not their order (they are sorted before the search), so the path does not depend on
which root P3P lists first. Windows without a kept hypothesis (2-LED, 1-LED ones, dropped ones) are
interpolated in time between the kept poses (linear positions, slerp attitudes) and held at the ends.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from evproc.kernels.batch_pose import State
from evproc.kernels.camera import Camera
from evproc.pipelines.pose import p3p_roots
from evproc.pipelines.settings import PoseSettings

if TYPE_CHECKING:
    from evproc.pipelines.batch import BatchEstimatorSettings

_LOOKBACK_S = 2.0  # a kept window may follow directly any kept one up to this much earlier, s


def best_path(ts: np.ndarray, xyz: np.ndarray, ok: np.ndarray, settings: "BatchEstimatorSettings",
              node_cost: np.ndarray | None = None) -> np.ndarray:
    """(N,) index of the kept hypothesis of each of N windows (-1: none) on the least-cost path
    (module docstring) through ``xyz`` (N, K, 3) positions, m, at times ``ts`` (N,) s, of which
    ``ok`` (N, K) are hypotheses; keeping hypothesis k of window i costs ``node_cost`` (N, K) (None: 0)."""
    n, k_max = ok.shape
    pick = np.full(n, -1)
    idx = np.flatnonzero(ok.any(axis=1))
    if idx.size == 0:
        return pick
    # Canonical order of each window's hypotheses (by distance, then x, y, z): ties go the same way
    # whatever order they came in.
    p = np.where(ok[idx, :, None], xyz[idx], np.inf)
    order = np.lexsort((p[..., 2], p[..., 1], p[..., 0], np.linalg.norm(p, axis=2)), axis=1)
    p = np.take_along_axis(p, order[..., None], axis=1)
    good = np.take_along_axis(ok[idx], order, axis=1)
    node = np.zeros(good.shape) if node_cost is None else np.take_along_axis(node_cost[idx], order, axis=1)
    t = ts[idx]
    m = idx.size
    dist = np.linalg.norm(np.where(good[..., None], p, 0), axis=2)
    tol = np.maximum(settings.init_min_jump_m, settings.init_tolerance * dist)
    cost = np.full((m, k_max), np.inf)
    back = np.full((m, k_max, 2), -1)
    for i in range(m):
        start = float(i)  # the path begins here: every earlier window dropped
        cost[i] = np.where(good[i], start + node[i], np.inf)
        lo = int(np.searchsorted(t, t[i] - _LOOKBACK_S))
        if i == lo:
            continue
        j = np.arange(lo, i)
        reach = settings.init_max_speed_mps * (t[i] - t[j])[:, None, None] + tol[i][None, None, :]  # (J, 1, K)
        with np.errstate(invalid="ignore"):
            d = np.linalg.norm(p[j][:, :, None, :] - p[i][None, None, :, :], axis=3)  # (J, K_j, K_i)
            move = np.where(d <= reach, (d / reach) ** 2, np.inf)
        total = cost[j][:, :, None] + move + (i - 1 - j)[:, None, None] + node[i][None, None, :]
        total = np.where(good[j][:, :, None] & good[i][None, None, :], total, np.inf).reshape(-1, k_max)
        best = np.argmin(total, axis=0)
        better = total[best, np.arange(k_max)] < cost[i]
        cost[i] = np.where(better, total[best, np.arange(k_max)], cost[i])
        back[i] = np.where(better[:, None], np.stack([lo + best // k_max, best % k_max], axis=1), -1)
    final = cost + (m - 1 - np.arange(m))[:, None]  # every later window dropped
    i, a = np.unravel_index(int(np.argmin(final)), final.shape)
    while i >= 0:
        pick[idx[i]] = order[i, a]
        i, a = back[i, a]
    return pick


def initial_states(t_us: np.ndarray, poses: dict[str, np.ndarray], settings: "BatchEstimatorSettings",
                   roots: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None) -> State | None:
    """Per-window initial states (None when no window has a pose) from the per-window poses, or
    from ``roots`` (R (N, K, 3, 3), t (N, K, 3), ok (N, K), other (N, K)): each window's pose
    hypotheses (:func:`hypotheses`; ``other``: not the per-window pose), along the least-cost path."""
    ts = t_us.astype(np.float64) * 1e-6
    node = None
    if roots is None:
        xyz = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)[:, None]
        ok = (np.asarray(poses["valid"], bool) & np.all(np.isfinite(xyz[:, 0]), axis=1))[:, None]
        quat = np.stack([poses[c] for c in ("qx", "qy", "qz", "qw")], axis=1)[:, None]
    else:
        R, xyz, ok, other = roots
        ok = ok & np.all(np.isfinite(xyz), axis=2)
        node = np.where(other, settings.init_alternative_cost, 0.0)
        quat = np.zeros(ok.shape + (4,))
        quat[ok] = Rotation.from_matrix(R[ok]).as_quat()
    pick = best_path(ts, xyz, ok, settings, node)
    idx = np.flatnonzero(pick >= 0)
    if idx.size == 0:
        return None
    p, q = xyz[idx, pick[idx]], quat[idx, pick[idx]]
    t = np.stack([np.interp(ts, ts[idx], p[:, a]) for a in range(3)], axis=1)
    if idx.size == 1:
        R = np.repeat(Rotation.from_quat(q).as_matrix(), len(ts), axis=0)
    else:
        R = Slerp(ts[idx], Rotation.from_quat(q))(np.clip(ts, ts[idx[0]], ts[idx[-1]])).as_matrix()
    v = np.gradient(t, ts, axis=0) if len(ts) > 1 else np.zeros_like(t)
    zero = np.zeros_like(t)
    return State(t, R, v, zero, zero, zero)


def hypotheses(poses: dict[str, np.ndarray], uv: np.ndarray, mask: np.ndarray, camera: Camera,
               points_m: np.ndarray, normals: np.ndarray, settings: PoseSettings
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R (N, 5, 3, 3), t (N, 5, 3), ok (N, 5), other (N, 5)): the pose hypotheses of N windows from
    their LED centroids ``uv`` (N, L, 2) px, identified where ``mask`` (N, L): the per-window pose
    (``poses``' rows) in slot 0, and where it is a P3P pose (exactly 3 LEDs) every other plausible P3P
    root (:func:`evproc.pipelines.pose.p3p_roots`; the per-window pose is one of them, the same to
    round-off), ``other`` True."""
    n = mask.shape[0]
    R, t, ok = np.tile(np.eye(3), (n, 5, 1, 1)), np.zeros((n, 5, 3)), np.zeros((n, 5), bool)
    own = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    valid = np.asarray(poses["valid"], bool) & np.all(np.isfinite(own), axis=1)
    t[valid, 0] = own[valid]
    quat = np.stack([poses[c][valid] for c in ("qx", "qy", "qz", "qw")], axis=1)
    if valid.any():
        R[valid, 0] = Rotation.from_quat(quat).as_matrix()
    ok[:, 0] = valid
    three = np.flatnonzero(mask.sum(axis=1) == 3)
    if three.size:
        Rr, tr, okr = p3p_roots(camera, uv[three], mask[three], points_m, normals, settings)
        far = np.linalg.norm(tr - own[three, None], axis=2) > 1e-6 * np.linalg.norm(own[three], axis=1)[:, None]
        okr &= valid[three, None] & far  # a window without a per-window pose has no plausible root
        R[three, 1:], t[three, 1:], ok[three, 1:] = Rr, tr, okr
    return R, t, ok, ok & (np.arange(5) > 0)[None]
