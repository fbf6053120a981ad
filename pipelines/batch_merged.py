"""The merged-LED-blob model of the batch estimator (:mod:`evproc.pipelines.batch`).

Two LEDs whose images lie closer than the blob's extent (a distant drone seen edge-on, a wide
lens) make one connected component, which the frequency decoding gives one LED's identity; the
other LED gets no blob. The component's centroid is then the event-weighted mean of both LEDs'
light, shifted towards the hidden neighbour by its share of the events (bench/RESULTS.md, issue 17:
0.22 of the separation, median, at 18 m with a 392 px lens). The share is read from the blob's
tone coherence |S(f)|^2 / n^2 at its LED's frequency f: the tone power counts only that LED's
events, so a foreign share s lowers the coherence to (1 - s)^2 of the LED's own (its running
median over ``coherence_median_windows`` detections), s = 1 - sqrt(rho) for the ratio rho; its
standard deviation is r / (2 sqrt(rho)), r the spread of the ratios above 1 (1.4826 x their median:
foreign light only lowers the coherence). Against the simulator's truth this share is off by
0.016-0.034 rms on merged blobs. With ``merged_blobs`` the flight is solved twice: the first
solve's poses predict every LED's image, and a blob of LED j whose share exceeds twice its
standard deviation, with a neighbour i that has no blob of its own predicted within the blob's
extent (2 sqrt(A / pi)), is explained as both: its prediction is (1 - s) u_j + s u_i
(:mod:`evproc.kernels.batch_pose`), with the share's standard deviation times u_i - u_j as a
further noise direction. Of several such neighbours, the one whose share-weighted mean lies nearest
the centroid (at the first solve) is taken: a neighbour hidden by the airframe often projects as
near.

The flow (:func:`evproc.estimate.estimate_batch`): :func:`predicted_images` at the first solve's
poses, :func:`with_merged_blobs` for the problem with the merged blobs placed, solved again.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from evproc.kernels.camera import Camera, project
from evproc.pipelines.batch import (BatchEstimatorSettings, FlightProblem, Measurements, _running_median,
                                    measurements)


def predicted_images(camera: Camera, points_m: np.ndarray, sol: dict[str, np.ndarray]) -> np.ndarray:
    """(N, L, 2) every LED's image at the solved poses ``sol`` (t, R), px (NaN outside the lens's domain)."""
    p = np.einsum("nij,lj->nli", sol["R"], np.asarray(points_m, np.float64)) + sol["t"][:, None]
    uv, ok = project(camera, jnp.asarray(p))
    return np.where(np.asarray(ok)[..., None], np.asarray(uv, np.float64), np.nan)


def with_merged_blobs(prob: FlightProblem, poses: dict[str, np.ndarray], blobs: dict[str, np.ndarray],
                      led_ids: np.ndarray, led_freqs_hz: np.ndarray, predicted_uv: np.ndarray,
                      settings: BatchEstimatorSettings) -> FlightProblem | None:
    """The problem again with its merged blobs placed from ``predicted_uv`` (:func:`predicted_images`
    at a first solve's poses); None when no blob is merged (the first solve stands). It keeps the
    first problem's initial states: solved from the first solution instead, the same minimum took
    67-91 iterations rather than 26-34 (bench/RESULTS.md, issue 17)."""
    window_us = np.asarray(poses["window_t1_us"], np.int64) - np.asarray(poses["window_t0_us"], np.int64)
    meas = measurements(prob.t_us, window_us, blobs, np.asarray(led_ids), np.asarray(led_freqs_hz, np.float64),
                        settings)
    pairs = _merged_pairs(meas, predicted_uv, settings)
    if pairs is None:
        return None
    partner, share, merge_px = pairs
    return dataclasses.replace(prob, uv=meas.uv, sigma_px=meas.sigma_px, along_px=meas.along_px, mask=meas.mask,
                               partner=partner, share=share, merge_px=merge_px)


def _merged_pairs(meas: Measurements, predicted_uv: np.ndarray, settings: BatchEstimatorSettings
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(partner (N, L) int, share (N, L), merge_px (N, L, 2) px) of the merged blobs in ``meas``
    (as in :class:`~evproc.pipelines.batch.FlightProblem`), placed from ``predicted_uv`` (N, L, 2),
    px: every LED's image at a solved pose (NaN: none); None when no blob is merged or the
    detections carry no tone coherence."""
    if meas.coherence is None:
        return None
    mask = meas.mask
    n, n_led = mask.shape
    s_all, sd_all, sd_noise = np.zeros((n, n_led)), np.zeros((n, n_led)), np.zeros((n, n_led))
    paired = np.zeros((n, n_led), bool)
    # With ``merged_refined`` two rounds: the LED's own merged blobs, all lower, pull its reference
    # median down, so the second round's leaves out the blobs the first explains as merged.
    for _ in range(2 if settings.merged_refined else 1):
        for col in range(n_led):
            seen = np.flatnonzero(mask[:, col])
            s_all[seen, col], sd_all[seen, col], sd_noise[seen, col] = _merged_share(
                meas.coherence[seen, col], settings.coherence_median_windows, exclude=paired[seen, col])
        # Only a share beyond twice its standard deviation is taken as a merge (a 95 % test).
        partner, sep = _merged_neighbours(meas.uv, meas.area_px, mask, predicted_uv, s_all,
                                          mask & (s_all > 2.0 * sd_all), off_image_free=settings.merged_refined)
        paired = partner != np.arange(n_led)
        if not paired.any():
            return None
    # A neighbour merged into the blob: its share of the events shifts the prediction, and the
    # share's standard deviation times the separation is a further noise direction.
    share = np.where(paired, s_all, 0.0)
    merge_px = np.where(paired, sd_noise, 0.0)[..., None] * sep
    return partner, share, merge_px


def _merged_neighbours(uv: np.ndarray, area: np.ndarray, mask: np.ndarray, predicted_uv: np.ndarray,
                       share: np.ndarray, foreign: np.ndarray, *, off_image_free: bool = False
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(partner (N, L) int, separation (N, L, 2) px) of each identified blob: among the LEDs without
    a blob of their own whose predicted image lies within 2 sqrt(A / pi) of the blob's LED's, the
    one whose share-weighted mean with it, (1 - s) u_j + s u_i, lies nearest the centroid (partner
    j itself and separation 0 where there is none). ``off_image_free``: a neighbour whose blob lies
    farther than that extent from its predicted image counts as without one."""
    n_led = mask.shape[1]
    gap_vec = predicted_uv[:, None, :, :] - predicted_uv[:, :, None, :]  # [k, j, i]: u_i - u_j
    gap = np.linalg.norm(gap_vec, axis=-1)
    extent = 2.0 * np.sqrt(area / np.pi)
    # A neighbour is free when it has no blob of its own at its image: its identity may sit on a
    # blob far from it (its ground reflection, ~105 px below on the held-out fisheye flight: 26 of
    # 121 merged blobs; bench/RESULTS.md, issue 17), which is not its light.
    off = np.linalg.norm(uv - predicted_uv, axis=-1)  # (N, L): LED i's blob from its image
    own = mask[:, None, :] & ((off[:, None, :] <= extent[:, :, None]) | (not off_image_free))  # [k, j, i]
    free = ~own & ~np.eye(n_led, dtype=bool)[None] & np.isfinite(gap)
    near = free & foreign[:, :, None] & (gap < extent[:, :, None])
    miss = predicted_uv[:, :, None, :] + share[:, :, None, None] * gap_vec - uv[:, :, None, :]
    miss = np.where(near, np.linalg.norm(miss, axis=-1), np.inf)
    best = np.argmin(miss, axis=-1)
    hit = np.isfinite(np.take_along_axis(miss, best[..., None], axis=-1)[..., 0])
    partner = np.where(hit, best, np.arange(n_led)[None, :])
    sep = np.where(hit[..., None], np.take_along_axis(gap_vec, best[..., None, None], axis=2)[:, :, 0], 0.0)
    return partner, sep


def _merged_share(coherence: np.ndarray, half: int, exclude: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(share, its standard deviation, the standard deviation the solve takes) of a neighbour's
    events in an LED's blobs of tone coherence ``coherence`` (M,): the LED's tone power counts only
    its own events, |S(f)|^2 ~ (c n_own)^2, so the coherence |S(f)|^2 / n^2 falls to rho = (1 - s)^2
    of the LED's own, s = 1 - sqrt(rho); its standard deviation r / (2 sqrt(rho)), r the relative
    standard deviation of the LED's own coherence (1.4826 MAD of the deviations d = c / c_med - 1
    above its running median c_med over ``half`` detections each side).

    ``exclude`` (M,) bool: blobs a first round found merged. They are left out of the median (an
    LED's own merges, all lower, pull it down: 27 % of LED 1's reference on the held-out fisheye
    flight, its share 0.038 low; bench/RESULTS.md, issue 17). And the share's error is correlated
    from detection to detection: d, whose departure from the LED's own c_med it is, has a lag-1
    autocorrelation of 0.2-0.97 on the simulated flights (the same bench/RESULTS.md section). With
    d modelled as AR(1) of coefficient phi (the lag-1 autocorrelation of the unmerged d), the
    mean of m consecutive shares has f / m times their variance, f = 1 + 2 sum_(k<m) (1 - k/m)
    phi^k (m the run of merged detections a share lies in), not 1 / m: the solve, which takes the
    shares as independent, gets each one's variance times f (the third value), so it weighs the
    run right. The test of a single share against 0 takes the second value, without f.
    """
    c = np.asarray(coherence, np.float64)
    ex = np.zeros(c.size, bool) if exclude is None else np.asarray(exclude, bool)
    with np.errstate(all="ignore"):  # cells without a coherence: NaN, left out of the medians
        ref = _running_median(np.where(ex, np.nan, c), half)
        ratio = c / ref
    d = ratio - 1.0
    good = np.isfinite(d) & ~ex
    # Foreign light only lowers the coherence: the spread from the deviations above the median
    # (the merged blobs below it would widen a two-sided MAD).
    up = d[good & (d > 0)]
    spread = 1.4826 * np.median(up) if up.size else 0.0
    rho = np.clip(np.where(np.isfinite(ratio), ratio, 1.0), 1e-6, 1.0)
    sd = spread / (2.0 * np.sqrt(rho))
    factor = _ar1_run_factor(ex, _lag1(d, np.flatnonzero(good), spread)) if ex.any() else np.ones(c.size)
    return 1.0 - np.sqrt(rho), sd, sd * np.sqrt(factor)


_MAX_PHI = 0.98  # the AR(1) coefficient at most: its effective-sample factor (1 + phi) / (1 - phi) stays under 100


def _lag1(d: np.ndarray, good: np.ndarray, spread: float) -> float:
    """Lag-1 autocorrelation of d (M,) over consecutive detections both in ``good`` (indices),
    clipped to [0, _MAX_PHI]; d winsorised at 3 ``spread`` (an unflagged merge is an outlier)."""
    both = good[:-1][np.diff(good) == 1]
    if both.size < 5 or not spread > 0:
        return 0.0
    x = np.clip(d, -3 * spread, 3 * spread)
    a, b = x[both], x[both + 1]
    den = np.sqrt(np.sum((a - a.mean()) ** 2) * np.sum((b - b.mean()) ** 2))
    return float(np.clip(np.sum((a - a.mean()) * (b - b.mean())) / den, 0.0, _MAX_PHI)) if den > 0 else 0.0


def _ar1_run_factor(run: np.ndarray, phi: float) -> np.ndarray:
    """(M,) f = 1 + 2 sum_(k<m) (1 - k/m) phi^k of the run of consecutive True ``run`` (M,) bool each
    detection lies in (m its length; 1 outside runs): the variance of the mean of m AR(1) samples
    of coefficient phi, relative to m independent ones."""
    f = np.ones(run.size)
    if phi <= 0:
        return f
    edges = np.flatnonzero(np.diff(np.concatenate([[0], run.astype(np.int8), [0]])))
    for lo, hi in zip(edges[::2], edges[1::2]):
        m = hi - lo
        k = np.arange(1, m)
        f[lo:hi] = 1.0 + 2.0 * np.sum((1.0 - k / m) * phi**k)
    return f

