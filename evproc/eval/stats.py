"""Accuracy statistics of estimated positions against ground truth, as the papers report them.

- ATE (evo's APE on the translation part): per-pose ``||p_gt - p_est||`` and its RMSE, mean,
  median, std (population, as numpy/evo), min, max, SSE.
- Relative error per axis in percent (ring papers, Sec. V "Experimental setup and results":
  the estimate subtracted from the benchmark, divided by the benchmark), and relative error
  over radial distance ``||e|| / rho``.
- Range (distance) MAE, its std and the relative range error (thesis, Sec. 4.3: distance as the
  norm of the UAV positions, compared with the GNSS distance).
- Error binned by range and the empirical CDF (maritime paper, Fig. 16).
- Detection rate: windows with a pose over windows where the marker was visible (on the pose
  windows' grid; visible instants covered by a pose window when the poses carry no windows).
- Attitude: rotation-angle error and roll/pitch error (ZYX Euler of R_ref_body) in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from evproc.errors import EvaluationError
from evproc.kernels import so3


@dataclass(frozen=True)
class StatsSettings:
    """Thresholds and bins of the statistics."""

    min_axis_abs_m: float = 0.1
    """Per-axis relative error skips samples whose ground-truth coordinate is nearer zero, m."""
    range_bin_m: float = 5.0
    """Width of the range bins of error-vs-range, m."""
    min_bin_count: int = 1
    """Bins with fewer samples are omitted from error-vs-range."""
    percentiles: tuple[float, ...] = (50.0, 90.0, 95.0, 99.0)
    """Error percentiles reported with the CDF, %."""


def error_stats(errors: np.ndarray) -> dict[str, float]:
    """evo-style summary of non-negative errors ``(N,)``: rmse, mean, median, std, min, max, sse, n."""
    e = np.asarray(errors, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        raise EvaluationError("error_stats: no finite errors (no pose matched the ground truth)")
    sse = float(np.sum(e * e))
    return {"rmse": float(np.sqrt(sse / e.size)), "mean": float(np.mean(e)), "median": float(np.median(e)),
            "std": float(np.std(e)), "min": float(np.min(e)), "max": float(np.max(e)), "sse": sse,
            "n": int(e.size)}


def position_errors(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Euclidean errors, m, of positions ``(N, 3)``."""
    return np.linalg.norm(np.asarray(est) - np.asarray(gt), axis=-1)


def relative_axis_errors_pct(est: np.ndarray, gt: np.ndarray, *, min_abs_m: float) -> dict[str, dict]:
    """Per-axis ``|est - gt| / |gt| * 100`` over samples with ``|gt| >= min_abs_m`` on that axis."""
    out = {}
    for k, axis in enumerate("xyz"):
        g, e = gt[:, k], est[:, k]
        use = np.isfinite(g) & np.isfinite(e) & (np.abs(g) >= min_abs_m)
        rel = np.abs(e[use] - g[use]) / np.abs(g[use]) * 100.0
        out[axis] = ({"mean_pct": float(rel.mean()), "median_pct": float(np.median(rel)),
                      "max_pct": float(rel.max()), "n": int(rel.size), "n_skipped": int((~use).sum())}
                     if rel.size else {"mean_pct": float("nan"), "median_pct": float("nan"),
                                       "max_pct": float("nan"), "n": 0, "n_skipped": int((~use).sum())})
    return out


def range_stats(est: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Distance-from-camera errors (thesis): MAE, std, bias, RMSE, mean relative error (%)."""
    r_est, r_gt = np.linalg.norm(est, axis=1), np.linalg.norm(gt, axis=1)
    d = r_est - r_gt
    ok = np.isfinite(d) & (r_gt > 0)
    if not ok.any():
        raise EvaluationError("range_stats: no finite ranges")
    d, r_gt = d[ok], r_gt[ok]
    ad = np.abs(d)
    return {"mae_m": float(ad.mean()), "std_m": float(ad.std()), "bias_m": float(d.mean()),
            "rmse_m": float(np.sqrt(np.mean(d * d))), "relative_mean_pct": float(np.mean(ad / r_gt) * 100.0),
            "relative_median_pct": float(np.median(ad / r_gt) * 100.0), "n": int(d.size)}


def error_vs_range(errors: np.ndarray, ranges_m: np.ndarray, *, bin_m: float, min_count: int) -> list[dict]:
    """Errors binned by ground-truth range: per bin lo/hi/mean range, n, mean, median, rmse, p90, relative %."""
    if not bin_m > 0:
        raise EvaluationError(f"error_vs_range: bin width {bin_m} m must be > 0")
    ok = np.isfinite(errors) & np.isfinite(ranges_m)
    e, r = errors[ok], ranges_m[ok]
    if e.size == 0:
        return []
    idx = np.floor(r / bin_m).astype(np.int64)
    order = np.argsort(idx, kind="stable")
    idx, e, r = idx[order], e[order], r[order]
    keys, starts, counts = np.unique(idx, return_index=True, return_counts=True)
    rows = []
    for k, s0, n in zip(keys, starts, counts):
        if n < min_count:
            continue
        eb, rb = e[s0:s0 + n], r[s0:s0 + n]
        rows.append({"range_lo_m": float(k * bin_m), "range_hi_m": float((k + 1) * bin_m),
                     "range_mean_m": float(rb.mean()), "n": int(n),
                     "mean_m": float(eb.mean()), "median_m": float(np.median(eb)),
                     "rmse_m": float(np.sqrt(np.mean(eb * eb))), "p90_m": float(np.percentile(eb, 90)),
                     "relative_mean_pct": float(np.mean(eb / np.maximum(rb, 1e-12)) * 100.0)})
    return rows


def cdf(errors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF: sorted errors ``(N,)`` and fractions ``k / N`` at each."""
    e = np.sort(np.asarray(errors)[np.isfinite(errors)])
    return e, np.arange(1, e.size + 1) / max(e.size, 1)


def percentiles(errors: np.ndarray, qs: tuple[float, ...]) -> dict[str, float]:
    e = np.asarray(errors)[np.isfinite(errors)]
    return {f"p{q:g}": float(np.percentile(e, q)) if e.size else float("nan") for q in qs}


def detection_rate(visible_t_s: np.ndarray, visible: np.ndarray, window_t0_s: np.ndarray,
                   window_t1_s: np.ndarray) -> dict[str, float]:
    """Visible instants ``(V,)`` lying in some pose window ``[t0, t1)`` ``(W,)`` over visible instants."""
    t = np.asarray(visible_t_s, dtype=np.float64)[np.asarray(visible, bool)]
    n_vis = int(t.size)
    if n_vis == 0:
        return {"rate": float("nan"), "n_visible": 0, "n_detected": 0}
    order = np.argsort(window_t0_s)
    t0, t1 = np.asarray(window_t0_s, np.float64)[order], np.asarray(window_t1_s, np.float64)[order]
    if t0.size == 0:
        return {"rate": 0.0, "n_visible": n_vis, "n_detected": 0}
    # Windows may overlap: an instant is covered if the latest-ending window starting before it ends after it.
    t1_run = np.maximum.accumulate(t1)
    j = np.searchsorted(t0, t, side="right") - 1
    covered = (j >= 0) & (t < t1_run[np.maximum(j, 0)])
    n_det = int(covered.sum())
    return {"rate": n_det / n_vis, "n_visible": n_vis, "n_detected": n_det}


def detection_rate_windows(visible_t_s: np.ndarray, visible: np.ndarray, window_t0_s: np.ndarray,
                           window_t1_s: np.ndarray) -> dict[str, float]:
    """Windows with a pose over windows where the marker was visible, on the pipeline's window grid.

    The grid is rebuilt from the pose windows ``(W,)``: hop = smallest start difference, length =
    median ``t1 - t0``, phase = first start. A grid window counts as visible if any visible sample
    ``(V,)`` falls in it, as detected if a pose has that window. Also returns the poses found in
    windows where the marker was not visible (false detections).
    """
    t0 = np.unique(np.asarray(window_t0_s, np.float64))
    t = np.asarray(visible_t_s, np.float64)[np.asarray(visible, bool)]
    if t0.size < 2 or t.size == 0:
        return {**detection_rate(visible_t_s, visible, window_t0_s, window_t1_s), "n_not_visible_with_pose": 0}
    hop = float(np.min(np.diff(t0)))
    length = float(np.median(np.asarray(window_t1_s) - np.asarray(window_t0_s)))
    if not (hop > 0 and length > 0):
        raise EvaluationError(f"detection_rate_windows: window hop {hop} s / length {length} s must be > 0")
    # A sample at t lies in windows k with t0 + k hop <= t < t0 + k hop + length.
    per = int(np.ceil(length / hop)) + 1
    k_hi = np.floor((t - t0[0]) / hop + 1e-9).astype(np.int64)
    ks = k_hi[:, None] - np.arange(per)[None, :]
    starts = t0[0] + ks * hop
    inside = (starts <= t[:, None] + 1e-9) & (t[:, None] < starts + length - 1e-9)
    vis_k = np.unique(ks[inside])
    pose_k = np.unique(np.rint((t0 - t0[0]) / hop).astype(np.int64))
    n_det = int(np.isin(vis_k, pose_k).sum())
    return {"rate": n_det / vis_k.size, "n_visible": int(vis_k.size), "n_detected": n_det,
            "n_not_visible_with_pose": int((~np.isin(pose_k, vis_k)).sum()), "window_s": length, "hop_s": hop}


@jax.jit
def _attitude_kernel(q_est, q_gt):
    """(angle (N,) rad of R_gt^T R_est, rpy_est (N, 3), rpy_gt (N, 3)) of quaternions (N, 4) x y z w."""
    re, rg = so3.to_matrix(q_est), so3.to_matrix(q_gt)
    angle = jnp.linalg.norm(so3.log(jnp.swapaxes(rg, -1, -2) @ re), axis=-1)
    return angle, so3.roll_pitch_yaw(re), so3.roll_pitch_yaw(rg)


def _attitude(q_est: np.ndarray, q_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_attitude_kernel` on rows padded with identities to a power of two (few compilations)."""
    n = q_est.shape[0]
    size = max(64, 1 << (n - 1).bit_length())
    pad = np.tile([0.0, 0.0, 0.0, 1.0], (size - n, 1))
    out = _attitude_kernel(np.concatenate([q_est, pad]), np.concatenate([q_gt, pad]))
    return tuple(np.asarray(v)[:n] for v in out)


def attitude_errors_deg(q_est: np.ndarray, q_gt: np.ndarray) -> dict[str, np.ndarray]:
    """Rotation-angle, roll and pitch errors, deg, of quaternions ``(N, 4)`` x y z w (NaN rows skipped).

    Roll and pitch are the x and y angles of the intrinsic ZYX (yaw-pitch-roll) decomposition; the
    rotation angle is ``|log(R_gt^T R_est)|``.
    """
    ok = np.all(np.isfinite(q_est), axis=1) & np.all(np.isfinite(q_gt), axis=1)
    n = q_est.shape[0]
    angle, roll, pitch = (np.full(n, np.nan) for _ in range(3))
    if ok.any():
        a, ee, eg = _attitude(np.asarray(q_est, np.float64)[ok], np.asarray(q_gt, np.float64)[ok])
        angle[ok] = np.degrees(a)
        roll[ok] = np.degrees(wrap_angle(ee[:, 0] - eg[:, 0]))
        pitch[ok] = np.degrees(wrap_angle(ee[:, 1] - eg[:, 1]))
    return {"angle": angle, "roll": roll, "pitch": pitch}


def roll_pitch_rad(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch, rad, of quaternions ``(N, 4)`` (ZYX decomposition; NaN rows stay NaN)."""
    ok = np.all(np.isfinite(q), axis=1)
    roll, pitch = np.full(q.shape[0], np.nan), np.full(q.shape[0], np.nan)
    if ok.any():
        q_ok = np.asarray(q, np.float64)[ok]
        e = _attitude(q_ok, q_ok)[1]
        roll[ok], pitch[ok] = e[:, 0], e[:, 1]
    return roll, pitch


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles, rad, wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def by_leds_seen(n_leds: np.ndarray, errors_m: np.ndarray, range_errors_m: np.ndarray,
                 sigma_distance_m: np.ndarray | None) -> list[dict]:
    """Per number of LEDs seen (N,): poses, position error median, range MAE and, where a 1-sigma
    distance bound exists, the fraction of poses whose range error lies within it (68 % if calibrated)."""
    rows = []
    for k in np.unique(n_leds):
        m = n_leds == k
        row = {"n_leds": int(k), "n": int(m.sum()), "median_m": float(np.median(errors_m[m])),
               "range_mae_m": float(np.mean(np.abs(range_errors_m[m])))}
        if sigma_distance_m is not None and np.isfinite(sigma_distance_m[m]).any():
            ok = m & np.isfinite(sigma_distance_m)
            row["within_1sigma"] = float(np.mean(np.abs(range_errors_m[ok]) <= sigma_distance_m[ok]))
        rows.append(row)
    return rows
