"""Clock offset from the full 3-D residual, its uncertainty, and refusal of an ill-determined offset.

The range cross-correlation (:func:`evproc.gt.timealign.estimate_offset_xcorr`) compares one
scalar per pose. When the UAV moves sideways its range barely changes, and a sharp, confident
peak can sit hundreds of milliseconds from the truth (an independently simulated fisheye flight:
r = 0.999, 202 ms off, ATE 0.155 -> 0.586 m). The residual used here compares the whole positions:

    J(d) = sum_i rho(|| A(p_i) - g(t_i + d) ||)                                   (1)

``p_i`` the estimated camera-frame positions at camera times ``t_i``, ``g`` the ground truth
(camera frame, its own clock) interpolated at ``t_i + d``, ``A`` the alignment the evaluation
applies (identity, or Umeyama SE(3)/Sim(3) solved at each ``d``), ``rho`` the squared distance on
the coarse grid (as its median, robust to outlier poses) and a Huber loss for the refinement.

1. Coarse: J on a ``grid_step_s`` grid (coarser for hours of log: at most ``max_coarse_lags``
   lags, ``max_coarse_poses`` poses) over every lag where the ground truth covers at least
   ``min_overlap`` of the poses; the global minimum wins (not the cross-correlation's peak).
2. Refine: the Huber cost of every pose re-gridded about it, then bounded Brent minimisation
   within one grid step, to ``refine_tol_s``.
3. Uncertainty, Gauss-Newton on the inliers of (1) with the matched set fixed:
   sigma_d^2 = s^2 / sum_i ||dr_i/dd||^2, s^2 = sum_i ||r_i||^2 / (k n - 1) the residual variance
   per component (k = 3, or 1 for ranges), dr/dd by central differences (the ground truth is
   piecewise linear, so a second difference of J would straddle its kinks).
4. Plausibility: the fit's correlation r_3d = sqrt(1 - J(d*) / SS_gt) (SS_gt the ground truth's
   scatter about its mean, as Pearson's r in 3-D), the contrast of the best other local minimum
   more than ``exclusion_s`` away (J_runner_up / J_best), and sigma_d. A weak fit, an ambiguous
   minimum or a sigma above ``max_sigma_s`` is refused with one line naming ``--clock-offset``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize_scalar

from evproc.errors import EvaluationError
from evproc.gt.timealign import OffsetEstimate, _brackets
from evproc.gt.trajectory import Trajectory


@dataclass(frozen=True)
class OffsetCheckSettings:
    """The 3-D residual search and the thresholds beyond which an estimated offset is refused."""

    grid_step_s: float = 0.02
    """Step of the coarse residual grid, s."""
    min_overlap: float = 0.8
    """Fewest poses with ground truth at a lag, as a fraction of the poses."""
    max_coarse_lags: int = 20_000
    """The coarse grid's step grows past grid_step_s to keep at most this many lags (hours of GNSS log)."""
    max_coarse_poses: int = 2_000
    """The coarse grid scores at most this many poses, evenly spread over the flight."""
    refine_tol_s: float = 1e-4
    """Tolerance of the refined offset, s."""
    jacobian_step_s: float = 0.005
    """Central-difference step of the residuals' derivative in the offset (for its sigma), s."""
    exclusion_s: float = 1.0
    """Local minima nearer the best than this are not runner-up candidates, s."""
    huber_k: float = 3.0
    """Huber threshold in units of the coarse best's median pose error (1.4826 * median)."""
    min_fit_corr: float = 0.5
    """Refuse when the 3-D fit explains less of the ground truth's scatter than r_3d = this."""
    min_contrast: float = 1.5
    """Refuse when another local minimum's residual is within this factor of the best's."""
    max_sigma_s: float = 0.05
    """Refuse offsets whose 1-sigma uncertainty exceeds this, s."""


def _interp(gt: Trajectory, t_q: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth positions at ``t_q (*, N)`` -> ``(*, N, 3)`` and validity ``(*, N)``, by the same
    brackets as :func:`evproc.gt.timealign.interpolate` (no gaps bridged, no extrapolation)."""
    i, frac, outside, gap = _brackets(gt.t_s, t_q, max_gap_s)
    return gt.positions[i] + frac[..., None] * (gt.positions[i + 1] - gt.positions[i]), ~outside & ~gap


def _aligned(x: np.ndarray, y: np.ndarray, w: np.ndarray, align: str) -> np.ndarray:
    """``x (K, N, 3)`` aligned onto ``y`` by weighted Umeyama (weights ``w (K, N)`` in {0, 1}), per row K.

    The batched form of evproc.kernels.align.umeyama (Umeyama 1991, eqs. 34-43), with each
    row's own matched set as 0/1 weights so that one call covers every candidate lag.
    """
    if align == "none":
        return x
    n = np.maximum(w.sum(axis=1), 1.0)[:, None]
    mu_x = np.einsum("kn,knc->kc", w, x) / n
    mu_y = np.einsum("kn,knc->kc", w, y) / n
    xc, yc = x - mu_x[:, None], y - mu_y[:, None]
    cov = np.einsum("kn,kni,knj->kij", w, yc, xc) / n[..., None]
    u, d, vt = np.linalg.svd(cov)
    s = np.ones((x.shape[0], 3))
    s[:, 2] = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    r = np.einsum("kij,kj,kjl->kil", u, s, vt)
    c = np.ones((x.shape[0], 1))
    if align == "sim3":
        var_x = np.einsum("kn,knc->k", w, xc * xc) / n[:, 0]
        c = (np.sum(d * s, axis=1) / np.maximum(var_x, 1e-300))[:, None]
    return c[..., None] * np.einsum("kij,knj->kni", r, xc) + mu_y[:, None]


@dataclass(frozen=True)
class _Problem:
    t_s: np.ndarray
    positions: np.ndarray
    gt: Trajectory
    align: str
    range_only: bool
    max_gap_s: float

    def residuals(self, lags_s: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Residual vectors ``(K, N, k)`` (m; k = 3, or 1 for ranges) at lags ``(K,)``, matched poses ``(K, N)``."""
        g, valid = _interp(self.gt, self.t_s[None, :] + lags_s[:, None], self.max_gap_s)
        if mask is not None:
            valid = valid & mask[None, :]
        x = np.broadcast_to(self.positions, g.shape)
        g_safe = np.where(valid[..., None], g, 0.0)
        if self.range_only:
            # Observer attitude unknown: the ground truth is (0, 0, distance); compare ranges.
            return np.where(valid, np.linalg.norm(x, axis=-1) - g_safe[..., 2], 0.0)[..., None], valid
        a = _aligned(np.where(valid[..., None], x, 0.0), g_safe, valid.astype(np.float64), self.align)
        return a - g_safe, valid

    def errors(self, lags_s: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Pose errors ``(K, N)`` (m) at each lag ``(K,)`` and which poses are matched ``(K, N)``."""
        r, valid = self.residuals(lags_s, mask)
        return np.linalg.norm(r, axis=-1), valid


def _costs(prob: _Problem, lags: np.ndarray, min_n: int, huber_c: float | None = None) -> np.ndarray:
    """Per lag: the median squared pose error, or with ``huber_c`` the summed Huber cost (NaN where
    fewer than ``min_n`` poses match); in blocks of ~2 M pose-lag pairs."""
    out = np.full(lags.size, np.nan)
    block = max(1, 2_000_000 // max(prob.t_s.size, 1))
    for k0 in range(0, lags.size, block):
        e, valid = prob.errors(lags[k0:k0 + block])
        ok = valid.sum(axis=1) >= min_n
        if not ok.any():
            continue
        if huber_c is None:
            out[k0:k0 + block][ok] = np.nanmedian(np.where(valid, e * e, np.nan)[ok], axis=1)
        else:
            out[k0:k0 + block][ok] = np.sum(np.where(valid, _huber(e, huber_c), 0.0), axis=1)[ok]
    return out


def _huber(e: np.ndarray, c: float) -> np.ndarray:
    return np.where(e <= c, e * e, 2.0 * c * e - c * c)


def refine_offset(coarse: OffsetEstimate, *, t_s: np.ndarray, positions: np.ndarray, gt: Trajectory,
                  align: str = "none", range_only: bool = False, max_gap_s: float = 0.5,
                  settings: OffsetCheckSettings | None = None) -> OffsetEstimate:
    """The offset minimising the 3-D residual (1), with sigma and plausibility; refuses an ill-determined one.

    ``t_s (N,)`` camera-clock pose times, ``positions (N, 3)`` camera-frame estimates, ``gt`` in the
    camera frame on its own clock (``t_gt = t_cam + offset``). ``coarse`` (a cross-correlation
    estimate) is kept for its peak correlation and offset; the search itself spans every lag with
    overlap, so a weak or wrong cross-correlation peak does not decide (r_3d does).
    """
    s = settings or OffsetCheckSettings()
    if not (s.grid_step_s > 0 and s.refine_tol_s > 0 and s.jacobian_step_s > 0):
        raise EvaluationError("OffsetCheckSettings: grid_step_s, refine_tol_s and jacobian_step_s must be > 0")
    t_s = np.asarray(t_s, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    n = t_s.size
    min_n = max(3, int(np.ceil(s.min_overlap * n)))
    if n < 3 or gt.t_s.size < 2:
        raise EvaluationError(f"clock offset: too few poses ({n}) or ground-truth samples ({gt.t_s.size})")
    prob = _Problem(t_s, positions, gt, align, range_only, max_gap_s)
    # Every lag with any overlap: a ground truth that starts after the first pose (or ends before
    # the last) still covers min_overlap of them at the true offset.
    lo, hi = gt.t_s[0] - t_s[-1], gt.t_s[-1] - t_s[0]
    # Coarse: every lag, on at most max_coarse_poses poses and max_coarse_lags lags (an hours-long
    # log against a short flight would otherwise cost poses x lags interpolations).
    step = max(s.grid_step_s, (hi - lo) / s.max_coarse_lags)
    lags = np.arange(lo, hi + 0.5 * step, step)
    sub = np.unique(np.linspace(0, n - 1, min(n, s.max_coarse_poses)).astype(np.int64))
    coarse_prob = _Problem(t_s[sub], positions[sub], gt, align, range_only, max_gap_s)
    cost = _costs(coarse_prob, lags, max(3, int(np.ceil(s.min_overlap * sub.size))))
    if not np.isfinite(cost).any():
        raise EvaluationError(f"clock offset: the ground truth never covers {s.min_overlap:.0%} of the poses "
                              "at any offset; pass --clock-offset SECONDS")
    k = int(np.nanargmin(cost))
    d_grid = float(lags[k])
    e0, valid0 = prob.errors(np.array([d_grid]))
    scale = 1.4826 * float(np.median(e0[valid0]))
    c = max(s.huber_k * scale, 1e-9)

    def j(d: float, mask: np.ndarray | None = None) -> float:
        e, valid = prob.errors(np.array([d]), mask)
        return float(np.sum(_huber(e[valid], c)))

    # The median and the Huber cost can disagree by a few steps: re-grid the Huber cost on every
    # pose at grid_step_s within +-exclusion_s / 2 (or two coarse steps, if wider), then Brent
    # within one step. Brent's tolerance is relative to |x|, so it searches the step about
    # d_local, not the POSIX-sized offset itself.
    half = int(max(0.5 * s.exclusion_s, 2.0 * step) / s.grid_step_s)
    near = d_grid + s.grid_step_s * np.arange(-half, half + 1)
    j_near = _costs(prob, near, min_n, huber_c=c)
    d_local = float(near[int(np.nanargmin(j_near))]) if np.isfinite(j_near).any() else d_grid
    res = minimize_scalar(lambda u: j(d_local + u), bounds=(-s.grid_step_s, s.grid_step_s), method="bounded",
                          options={"xatol": s.refine_tol_s})
    d_best = d_local + float(res.x)
    e_best, valid_best = prob.errors(np.array([d_best]))
    mask = valid_best[0]
    m = int(mask.sum())
    # Gauss-Newton on the inliers (errors under the Huber threshold), matched set fixed; the
    # alignment is re-solved at d +- h, so dr/dd is the variable-projection Jacobian.
    inl = mask & (e_best[0] <= c)
    h = s.jacobian_step_s
    r_pm, _ = prob.residuals(np.array([d_best + h, d_best - h]), inl)
    jac = (r_pm[0] - r_pm[1])[inl] / (2.0 * h)
    r_best = prob.residuals(np.array([d_best]), inl)[0][0][inl]
    var_comp = float(np.sum(r_best ** 2)) / max(r_best.size - 1, 1)
    info = float(np.sum(jac ** 2))
    sigma = float(np.sqrt(var_comp / info)) if info > 0 else float("inf")
    g, _ = _interp(gt, t_s[mask] + d_best, max_gap_s)
    target = g[:, 2] if range_only else g
    ss_gt = float(np.sum((target - target.mean(axis=0)) ** 2))
    fit_corr = float(np.sqrt(max(0.0, 1.0 - float(np.sum(e_best[0][mask] ** 2)) / ss_gt))) if ss_gt > 0 else 0.0
    # Runner-up: the lowest other local minimum of the coarse curve beyond +-exclusion_s.
    cc = np.where(np.isfinite(cost), cost, np.inf)
    local = np.zeros(cc.size, bool)
    local[1:-1] = (cc[1:-1] <= cc[:-2]) & (cc[1:-1] <= cc[2:]) & np.isfinite(cc[1:-1])
    far = local & (np.abs(lags - d_grid) > s.exclusion_s)
    contrast = float(cc[far].min() / max(cost[k], 1e-300)) if far.any() else float("inf")
    out = replace(coarse, offset_s=d_best, refined="3d-residual", sigma_s=sigma, fit_corr=fit_corr,
                  contrast=contrast, residual_rms_m=float(np.sqrt(np.mean(e_best[0][mask] ** 2))),
                  coarse_offset_s=coarse.offset_s, n_samples=m)
    why = []
    if fit_corr < s.min_fit_corr:
        why.append(f"the 3-D fit is weak (r_3d = {fit_corr:.3f} < {s.min_fit_corr})")
    if contrast < s.min_contrast:
        why.append(f"another offset {float(lags[far][np.argmin(cc[far])]) - d_best:+.3f} s away fits almost as well "
                   f"(residual ratio {contrast:.2f} < {s.min_contrast})")
    if not sigma <= s.max_sigma_s:
        why.append(f"its uncertainty is {sigma:.3g} s (> {s.max_sigma_s} s)")
    if why:
        raise EvaluationError(f"clock offset {d_best:.4f} s is ill-determined: {'; '.join(why)}; "
                              "pass --clock-offset SECONDS (or pps with --store)")
    return out
