"""Camera-clock <-> GNSS-clock offset, and ground truth interpolated to pose times.

Convention (docs/architecture.md): ``t_utc_s = t_cam_us * 1e-6 + offset_s``. The offset comes
from PPS trigger edges recorded in the store (rising edges at whole UTC seconds), from the user,
or from cross-correlating a motion signal (range or speed) of both series. Interpolation is
linear in position and slerp in rotation, never extrapolates and never bridges a gap longer
than ``max_gap_s``; such samples become NaN and are counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.trajectory import Trajectory


@dataclass(frozen=True)
class XcorrSettings:
    """Search range and resolution of the cross-correlation offset estimate."""

    step_s: float = 0.02
    """Resampling step of both signals and lag step, s."""
    max_gap_s: float = 0.5
    """Signal gaps longer than this are not interpolated across, s."""
    min_overlap: float = 0.8
    """Fewest overlapping samples at a lag, as a fraction of the camera signal's (GT should cover the flight)."""
    exclusion_s: float = 1.0
    """Local maxima nearer the peak than this are not runner-up candidates, s."""


@dataclass(frozen=True)
class OffsetEstimate:
    """A clock offset with its provenance and confidence."""

    offset_s: float
    """t_utc_s = t_cam_s + offset_s, s."""
    method: str
    """'pps', 'given' or 'xcorr-range' / 'xcorr-speed'."""
    peak_corr: float = float("nan")
    """xcorr: Pearson correlation at the peak (1 = identical shape)."""
    sharpness: float = float("nan")
    """xcorr: peak minus the best other local maximum beyond +-exclusion_s (near 0 ambiguous; peak + 1 if none)."""
    residual_std_s: float = float("nan")
    """pps: standard deviation of per-edge offsets about the estimate, s."""
    drift_ppm: float = float("nan")
    """pps: camera clock rate error from a line fit of the edges, ppm."""
    n_samples: int = 0
    """Samples (xcorr overlap) or PPS edges used."""
    lags_s: np.ndarray | None = None
    """xcorr: lags searched, s (for the report's figure)."""
    corr: np.ndarray | None = None
    """xcorr: correlation at each lag (NaN where the overlap was too small)."""
    refined: str = ""
    """'3d-residual' when the offset was refined on the full 3-D residual (evproc.eval.offset), else ''."""
    sigma_s: float = float("nan")
    """Refined: 1-sigma uncertainty of the offset from the residual's curvature, s."""
    fit_corr: float = float("nan")
    """Refined: r_3d, the 3-D fit's correlation with the ground truth (1 = perfect)."""
    contrast: float = float("nan")
    """Refined: residual of the best other local minimum over the best's (inf if none)."""
    residual_rms_m: float = float("nan")
    """Refined: RMS pose error at the refined offset (after the evaluation's alignment), m."""
    coarse_offset_s: float = float("nan")
    """Refined: the cross-correlation's own offset, s."""

    def describe(self) -> str:
        if self.method == "pps":
            return (f"offset {self.offset_s:.6f} s from {self.n_samples} PPS edges "
                    f"(jitter {self.residual_std_s * 1e6:.1f} us, drift {self.drift_ppm:.2f} ppm)")
        if self.method == "given":
            return f"offset {self.offset_s:.6f} s (given)"
        if self.refined:
            return (f"offset {self.offset_s:.4f} +- {self.sigma_s * 1e3:.2f} ms by {self.method} + {self.refined} "
                    f"(xcorr {self.coarse_offset_s:.4f} s, peak r={self.peak_corr:.3f}; 3-D fit r={self.fit_corr:.3f}, "
                    f"residual {self.residual_rms_m:.3f} m, contrast {self.contrast:.2f}, {self.n_samples} poses)")
        return (f"offset {self.offset_s:.4f} s by {self.method} (peak r={self.peak_corr:.3f}, "
                f"sharpness {self.sharpness:.3f}, {self.n_samples} samples)")


@dataclass(frozen=True)
class Interpolated:
    """Ground truth at query times, shapes ``(M, 3)``, ``(M, 4)`` or None, ``(M,)``."""

    positions: np.ndarray
    """Interpolated positions, m (NaN where not valid)."""
    quaternions: np.ndarray | None
    """Slerped quaternions x y z w (NaN where not valid), or None."""
    valid: np.ndarray
    """True where the query lies inside the ground truth and not in a gap."""
    n_outside: int
    """Queries before the first or after the last ground-truth sample."""
    n_in_gap: int
    """Queries inside a gap longer than max_gap_s."""


def _brackets(t_ref: np.ndarray, t_q: np.ndarray, max_gap_s: float):
    """Left index, fraction and the validity/outside/gap masks of each query."""
    if t_ref.size < 2:
        raise GroundTruthError(f"interpolation needs >= 2 ground-truth samples, got {t_ref.size}")
    i = np.clip(np.searchsorted(t_ref, t_q, side="right") - 1, 0, t_ref.size - 2)
    t0, t1 = t_ref[i], t_ref[i + 1]
    outside = (t_q < t_ref[0]) | (t_q > t_ref[-1]) | ~np.isfinite(t_q)
    gap = ~outside & (t1 - t0 > max_gap_s)
    frac = np.clip((t_q - t0) / (t1 - t0), 0.0, 1.0)
    return i, frac, outside, gap


def slerp(q0: np.ndarray, q1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation of unit quaternions ``(*, 4)`` at fractions ``(*,)``."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * theta) / safe)
    w1 = np.where(small, frac, np.sin(frac * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate(gt: Trajectory, t_query_s: np.ndarray, *, max_gap_s: float) -> Interpolated:
    """Ground truth at ``t_query_s (M,)`` (same clock): linear positions, slerp rotations."""
    if not max_gap_s > 0:
        raise GroundTruthError(f"max_gap_s must be > 0, got {max_gap_s}")
    t_q = np.asarray(t_query_s, dtype=np.float64)
    i, frac, outside, gap = _brackets(gt.t_s, t_q, max_gap_s)
    valid = ~outside & ~gap
    p = gt.positions[i] + frac[:, None] * (gt.positions[i + 1] - gt.positions[i])
    p[~valid] = np.nan
    q = None
    if gt.quaternions is not None:
        q = slerp(gt.quaternions[i], gt.quaternions[i + 1], frac)
        q[~valid] = np.nan
    return Interpolated(p, q, valid, int(outside.sum()), int(gap.sum()))


def resample(t_s: np.ndarray, values: np.ndarray, grid_s: np.ndarray, *, max_gap_s: float) -> np.ndarray:
    """Linear resampling of a scalar signal ``(N,)`` onto ``grid_s (M,)``; NaN outside and in gaps."""
    i, frac, outside, gap = _brackets(t_s, grid_s, max_gap_s)
    out = values[i] + frac * (values[i + 1] - values[i])
    out[outside | gap] = np.nan
    return out


def offset_from_pps(edge_t_us: np.ndarray, *, coarse_offset_s: float) -> OffsetEstimate:
    """Offset from PPS rising edges ``(K,)`` (camera us), each at a whole UTC second.

    A PPS fixes only the sub-second part; the whole seconds come from ``coarse_offset_s``
    (e.g. a cross-correlation estimate), which must be right to within +-0.5 s.
    """
    t_cam = np.asarray(edge_t_us, dtype=np.int64)
    if t_cam.size == 0:
        raise GroundTruthError("offset_from_pps: the store has no rising trigger edges")
    t_cam_s = (t_cam // 1_000_000).astype(np.float64) + (t_cam % 1_000_000) * 1e-6
    utc = np.round(t_cam_s + coarse_offset_s)
    per_edge = utc - t_cam_s
    # Per-edge offsets agree up to jitter; a wrapped edge (jitter near +-0.5 s) would show up here.
    offset = float(np.median(per_edge))
    resid = per_edge - offset
    drift = float(np.polyfit(t_cam_s - t_cam_s[0], utc - utc[0], 1)[0] - 1.0) * 1e6 if t_cam.size > 2 else 0.0
    return OffsetEstimate(offset, "pps", residual_std_s=float(np.std(resid)), drift_ppm=drift,
                          n_samples=int(t_cam.size))


def _masked_corr(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of ``a (N,)`` with every length-N window of ``b (M,)``, NaN = missing.

    All six masked sums (count, sums, squares, cross products) are sliding correlations,
    computed at once by FFT: O((N + M) log(N + M)) instead of O(N M).
    """
    ma, mb = np.isfinite(a).astype(np.float64), np.isfinite(b).astype(np.float64)
    # Centring first keeps the FFT sums free of cancellation.
    a0 = np.where(ma > 0, a - np.nanmean(a), 0.0)
    b0 = np.where(mb > 0, b - np.nanmean(b), 0.0)

    size = 1 << int(np.ceil(np.log2(a.size + b.size)))
    n_out = b.size - a.size + 1

    def xc(u, v):
        # Valid-mode cross-correlation sum_i u[i] v[k + i] via the conjugate product of spectra.
        return np.fft.irfft(np.conj(np.fft.rfft(u, size)) * np.fft.rfft(v, size), size)[:n_out]

    n = np.rint(xc(ma, mb))
    sa, sb = xc(a0, mb), xc(ma, b0)
    saa, sbb, sab = xc(a0 * a0, mb), xc(ma, b0 * b0), xc(a0, b0)
    nn = np.maximum(n, 1.0)
    cov = sab - sa * sb / nn
    var = (saa - sa * sa / nn) * (sbb - sb * sb / nn)
    r = np.where(var > 0, cov / np.sqrt(np.where(var > 0, var, 1.0)), np.nan)
    return np.clip(r, -1.0, 1.0), n


def estimate_offset_xcorr(t_cam_s: np.ndarray, signal_cam: np.ndarray, t_gt_s: np.ndarray,
                          signal_gt: np.ndarray, *, lag_range_s: tuple[float, float] | None = None,
                          name: str = "range", settings: XcorrSettings | None = None) -> OffsetEstimate:
    """Offset maximising the Pearson correlation of ``signal_cam(t)`` and ``signal_gt(t + offset)``.

    The camera signal is resampled on a ``step_s`` grid and the ground truth once on the same
    grid extended by the lag range, so that every lag is an integer shift; each lag in
    ``lag_range_s`` (default: every lag where the series overlap) is scored on the overlap; the
    peak is refined to sub-step precision by a parabola through it and its two neighbours.
    """
    s = settings or XcorrSettings()
    if not s.step_s > 0:
        raise GroundTruthError(f"XcorrSettings: step_s={s.step_s} must be > 0")
    ok_c = np.isfinite(signal_cam) & np.isfinite(t_cam_s)
    ok_g = np.isfinite(signal_gt) & np.isfinite(t_gt_s)
    tc, vc = np.asarray(t_cam_s)[ok_c], np.asarray(signal_cam)[ok_c]
    tg, vg = np.asarray(t_gt_s)[ok_g], np.asarray(signal_gt)[ok_g]
    if tc.size < 3 or tg.size < 3:
        raise GroundTruthError(f"estimate_offset_xcorr: too few samples ({tc.size} camera, {tg.size} ground truth)")
    lo, hi = lag_range_s if lag_range_s is not None else (tg[0] - tc[-1], tg[-1] - tc[0])
    if not hi > lo:
        raise GroundTruthError(f"estimate_offset_xcorr: empty lag range ({lo}, {hi}) s")
    grid = np.arange(tc[0], tc[-1], s.step_s)
    n_lags = int(np.floor((hi - lo) / s.step_s)) + 1
    if n_lags * 8 > 2**31:
        raise GroundTruthError(f"estimate_offset_xcorr: {n_lags} lags; raise step_s or narrow lag_range_s")
    a = resample(tc, vc, grid, max_gap_s=s.max_gap_s)
    b = resample(tg, vg, tc[0] + lo + np.arange(grid.size + n_lags - 1) * s.step_s, max_gap_s=s.max_gap_s)
    lags = lo + np.arange(n_lags) * s.step_s
    corr, n = _masked_corr(a, b)
    corr[n < max(3, int(s.min_overlap * np.isfinite(a).sum()))] = np.nan
    if not np.any(np.isfinite(corr)):
        raise GroundTruthError("estimate_offset_xcorr: the signals never overlap enough within the lag range "
                               f"({lo:.3f} s, {hi:.3f} s)")
    k = int(np.nanargmax(corr))
    offset = float(lags[k])
    if 0 < k < lags.size - 1 and np.all(np.isfinite(corr[k - 1:k + 2])):
        y0, y1, y2 = corr[k - 1:k + 2]
        den = y0 - 2 * y1 + y2
        if den < 0:
            offset += 0.5 * (y0 - y2) / den * s.step_s
    # Runner-up: the best other local maximum away from the peak (not the peak's own flanks).
    c = np.where(np.isfinite(corr), corr, -np.inf)
    local = np.zeros(c.size, bool)
    local[1:-1] = (c[1:-1] >= c[:-2]) & (c[1:-1] >= c[2:]) & np.isfinite(c[:-2]) & np.isfinite(c[2:])
    far = local & (np.abs(lags - lags[k]) > s.exclusion_s)
    runner_up = float(c[far].max()) if far.any() else -1.0
    return OffsetEstimate(float(offset), f"xcorr-{name}", peak_corr=float(corr[k]),
                          sharpness=float(corr[k] - runner_up), n_samples=int(n[k]), lags_s=lags, corr=corr)


def speed(t_s: np.ndarray, positions: np.ndarray, *, span_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed, m/s, from displacements over ``span_s`` (averages position noise down): (t_mid (K,), v (K,)).

    Each sample ``i`` pairs with the first sample at least ``span_s`` later; the speed is placed
    at the midpoint time of the pair.
    """
    if not span_s > 0:
        raise GroundTruthError(f"speed span_s must be > 0, got {span_s}")
    j = np.searchsorted(t_s, t_s + span_s, side="left")
    ok = j < t_s.size
    i, j = np.flatnonzero(ok), j[ok]
    v = np.linalg.norm(positions[j] - positions[i], axis=1) / (t_s[j] - t_s[i])
    return 0.5 * (t_s[i] + t_s[j]), v
