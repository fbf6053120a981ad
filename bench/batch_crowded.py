"""Crowded LED images of a kept run against the simulator's truth (issue 17, bench/RESULTS.md).

For a flight simulated and run by ``bench/batch.py --out DIR`` (its ``*-sim`` and ``*-run`` folders,
chunks kept), each identified blob within 3 px of its LED's true image (gt_camera.tum, the marker,
the camera model; the LEDs visible in its window from visibility.csv, any sample within it):

- blobs apart: the nearest visible neighbour has a blob of its own within 1.5 px of its true image
  (or lies beyond 6 px). By the neighbour's true separation: the centroid error along the
  separation (positive: towards the neighbour) and across it, the modelled per-axis sigma
  (:func:`evproc.pipelines.batch.measurements`) and the lag-1 correlation of the errors (a
  neighbour's light tail or a boundary cut would bias it along the separation, persistently);
- merged blobs: a visible neighbour within 6 px without a blob of its own near its true image
  (none, or its identity on a blob more than 3 px off, e.g. the ground reflection); their true
  share (the centroid's shift along the separation over the separation) against the tone
  coherence share with the LED's running median coherence as the reference (as the estimator)
  and with the median of its truly unmerged detections; and the partner the estimator's second
  pass gives the blobs whose neighbour's identity sits on a far blob.

Usage: python bench/batch_crowded.py --out DIR [--lens fisheye] [--seed 7] [--range 18] [--duration 5]
"""

from __future__ import annotations

import argparse

import numpy as np
from batch_merged import kept_run, kept_run_parser

from evproc.estimate import solve_flight
from evproc.pipelines import batch, batch_merged

_BINS_PX = (0.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 15.0, np.inf)


def _lag1(k: np.ndarray, j: np.ndarray, e: np.ndarray) -> float:
    """Correlation of an LED's errors (per axis, pooled) between consecutive windows."""
    a, b = [], []
    for led in np.unique(j):
        at = dict(zip(k[j == led].tolist(), e[j == led]))
        for kk, v in at.items():
            if kk + 1 in at:
                a.append(v)
                b.append(at[kk + 1])
    if len(a) < 3:
        return np.nan
    a, b = np.array(a), np.array(b)
    return float(np.mean([np.corrcoef(a[:, q], b[:, q])[0, 1] for q in range(2)]))


def main() -> None:
    ap = kept_run_parser(__doc__.splitlines()[0])
    ap.add_argument("--no-solve", action="store_true", help="skip the estimator's partners (no batch solve)")
    args = ap.parse_args()
    run = kept_run(args)
    name, model, st, step_us, poses, blobs, prob, true_uv, vis = (
        run.name, run.model, run.st, run.step_us, run.poses, run.blobs, run.prob, run.true_uv, run.vis)
    n, n_led = prob.mask.shape
    lid = np.asarray(blobs["led_id"])
    keep = np.isin(lid, model.led_ids)
    cell = np.searchsorted(prob.t_us, blobs["t_us"][keep]) * n_led + np.searchsorted(model.led_ids, lid[keep])
    w = blobs["n_events"][keep].astype(np.float64)
    wsum = np.bincount(cell, w, n * n_led).reshape(n, n_led)
    area = np.bincount(cell, blobs["area_px"][keep].astype(np.float64), n * n_led).reshape(n, n_led)
    coherence = np.bincount(cell, np.asarray(blobs["snr"], np.float64)[keep], n * n_led).reshape(n, n_led) \
        / np.maximum(wsum, 1.0)
    err = prob.uv - true_uv
    off = np.linalg.norm(err, axis=-1)
    sigma = np.sqrt(prob.sigma_px**2 + 0.5 * np.sum(prob.along_px**2, axis=-1))
    apart, merged = [], np.full((n, n_led), -1)
    true_share = np.full((n, n_led), np.nan)
    for k, j in zip(*np.nonzero(prob.mask & (off < 3.0))):
        near = [(np.linalg.norm(true_uv[k, i] - true_uv[k, j]), i) for i in range(n_led) if i != j and vis[k, i]]
        if not near:
            continue
        for sep, i in sorted(near):
            if sep < 6.0 and not (prob.mask[k, i] and off[k, i] < 3.0):
                d = true_uv[k, i] - true_uv[k, j]
                merged[k, j], true_share[k, j] = i, err[k, j] @ d / (d @ d)
                break
        if merged[k, j] >= 0:
            continue
        sep, i = min(near)
        if sep >= 6.0 or (prob.mask[k, i] and off[k, i] < 1.5):
            u = (true_uv[k, i] - true_uv[k, j]) / sep
            apart.append((k, j, sep, err[k, j] @ u, err[k, j, 1] * u[0] - err[k, j, 0] * u[1], sigma[k, j],
                          area[k, j], *err[k, j]))
    a = np.array(apart)
    print(f"{name}: {prob.mask.sum()} identified blobs; apart {len(a)}, merged {int((merged >= 0).sum())}")
    print("  blobs apart, by the nearest visible neighbour's separation:")
    print("  | separation | n | mean along (+: towards) | rms along | rms across | modelled sigma (rms) "
          "| median area | lag-1 corr. |")
    for lo, hi in zip(_BINS_PX[:-1], _BINS_PX[1:]):
        s = (a[:, 2] >= lo) & (a[:, 2] < hi)
        if s.sum() < 5:
            continue
        rms = np.sqrt(np.mean(a[s, 3:6]**2, axis=0))
        print(f"  | {lo:g}-{hi:g} px | {s.sum()} | {a[s, 3].mean():+.4f} px | {rms[0]:.4f} px | {rms[1]:.4f} px | "
              f"{rms[2]:.4f} px | {np.median(a[s, 6]):.0f} px | "
              f"{_lag1(a[s, 0].astype(int), a[s, 1].astype(int), a[s, 7:9]):.2f} |")
    z = np.concatenate([a[:, 3] / a[:, 5], a[:, 4] / a[:, 5]])
    print(f"  all apart: within modelled 1 sigma per axis {100 * np.mean(np.abs(z) <= 1):.1f} %, "
          f"lag-1 corr. {_lag1(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 7:9]):.2f}")
    print("  merged blobs, share of the neighbour: estimator's reference / the LED's unmerged median:")
    for col in range(n_led):
        seen = np.flatnonzero(prob.mask[:, col])
        m = merged[seen, col] >= 0
        if not m.any():
            continue
        s_run, sd = batch_merged._merged_share(coherence[seen, col], st.coherence_median_windows)
        ref = np.median(coherence[seen[~m], col])
        s_own = 1.0 - np.sqrt(np.clip(coherence[seen, col] / ref, 1e-6, 1.0))
        t = true_share[seen, col][m]
        print(f"    LED {col}: {m.sum()} merged, true share mean {t.mean():.3f}; error of the share: running "
              f"reference {np.mean(s_run[m] - t):+.3f} mean / {np.sqrt(np.mean((s_run[m] - t)**2)):.3f} rms, "
              f"unmerged reference {np.mean(s_own[m] - t):+.3f} / {np.sqrt(np.mean((s_own[m] - t)**2)):.3f}; "
              f"its modelled sd "
              f"{np.median(sd[m]):.3f} (median)")
    stolen = (merged >= 0) & np.take_along_axis(prob.mask, np.maximum(merged, 0), axis=1)
    print(f"  merged with the neighbour's identity on a blob > 3 px off its image: {stolen.sum()}")
    if args.no_solve or not stolen.any():
        return
    sol, _ = solve_flight(prob, camera=model.camera, points_m=model.led_positions_m, step_us=step_us, settings=st)
    again = batch_merged.with_merged_blobs(prob, poses, blobs, model.led_ids, model.led_freqs_hz,
                                           batch_merged.predicted_images(model.camera, model.led_positions_m, sol), st)
    if again is None:
        print("    the second pass pairs none of them")
        return
    right = stolen & (again.partner == merged)
    single = stolen & (again.partner == np.arange(n_led)[None, :])
    print(f"    the second pass pairs {right.sum()} with the right neighbour, {(stolen & ~right & ~single).sum()} "
          f"with another (hidden) LED, leaves {single.sum()} single")


if __name__ == "__main__":
    main()
