"""Merged LED blobs of a kept run against the simulator's truth (issue 17, bench/RESULTS.md).

For a flight simulated and run by ``bench/batch.py --out DIR`` (its ``*-sim`` and ``*-run`` folders,
chunks kept): each identified blob's centroid against its LED's true image (gt_camera.tum, the
marker, the camera model) and the LEDs visible in its window (visibility.csv, any sample within
it). "Truly merged": a blob within 3 px of its LED's image whose LED has a visible neighbour
within 6 px without a blob of its own; its true share is the centroid's shift along the
separation over the separation. Prints how many there are, how many the estimator's second pass
explains as a pair (partner, share from the tone coherence: pipelines/batch_merged.py), the share's error,
and the blobs it pairs that are not truly merged.

Usage: python bench/batch_merged.py --out DIR [--lens fisheye] [--seed 7] [--range 18] [--duration 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from evproc.cluster.schedule import ScheduleSettings, merge_tables
from evproc.config import RunConfig
from evproc.estimate import solve_flight
from evproc.kernels.camera import project
from evproc.pipelines import batch, batch_merged
from evproc.pipelines.windows import split_table
from evproc.run import build_task


def _visible(sim: Path, led_ids: list[int], t0_us: np.ndarray, t1_us: np.ndarray) -> np.ndarray:
    rows = (sim / "visibility.csv").read_text().splitlines()[1:]
    t = np.array([float(r.split(",", 1)[0]) for r in rows])
    vis = np.zeros((len(t), len(led_ids)), bool)
    for k, r in enumerate(rows):
        for s in r.split(",", 1)[1].strip('"').split(","):
            if s:
                vis[k, led_ids.index(int(s))] = True
    out = np.zeros((len(t0_us), len(led_ids)), bool)
    for k, (a, b) in enumerate(zip(t0_us * 1e-6, t1_us * 1e-6)):
        s = (t >= a - 1e-9) & (t <= b + 1e-9)
        out[k] = vis[s].any(axis=0) if s.any() else vis[np.argmin(np.abs(t - 0.5 * (a + b)))]
    return out


def kept_run_parser(description: str) -> argparse.ArgumentParser:
    """The command line that names a kept ``bench/batch.py`` run (:func:`kept_run`)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--out", type=Path, required=True, help="bench/batch.py's work folder")
    ap.add_argument("--lens", default="fisheye")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--range", type=float, default=18.0)
    ap.add_argument("--duration", type=float, default=5.0)
    return ap


def kept_run(args: argparse.Namespace) -> SimpleNamespace:
    """A kept ``bench/batch.py`` run (``--out``, ``--lens``, ``--seed``, ``--range``, ``--duration``):
    its name, model, batch settings, step, poses and blobs tables, the estimator's problem, every
    LED's true image per window (N, L, 2) and the LEDs visible in each window (N, L)."""
    name = f"{args.lens}-s{args.seed}-r{args.range:g}-d{args.duration:g}"
    sim, out = args.out / f"{name}-sim", args.out / f"{name}-run"
    config = RunConfig(output=out, camera=sim / "camchain.yaml", pipeline="constellation",
                       recording=sim / "recording.zarr", marker=sim / "marker.yaml",
                       schedule=ScheduleSettings(n_workers=0, progress=False))
    task, _, step_us, _ = build_task(config)
    model, st = task.kwargs["model"], config.batch
    poses, blobs = split_table(merge_tables(sorted((out / "chunks").glob("chunk-*.npz"))))
    prob = batch.build_problem(poses, blobs, model.led_ids, model.led_freqs_hz, st, model=model,
                               pose=config.constellation.pose)
    gt = np.loadtxt(sim / "gt_camera.tum")
    ts = prob.t_us * 1e-6
    pos = np.stack([np.interp(ts, gt[:, 0], gt[:, a]) for a in (1, 2, 3)], axis=1)
    R = Slerp(gt[:, 0], Rotation.from_quat(gt[:, 4:8]))(ts).as_matrix()
    true_uv = np.asarray(project(model.camera, jnp.asarray(
        np.einsum("nij,lj->nli", R, np.asarray(model.led_positions_m)) + pos[:, None]))[0])
    vis = _visible(sim, [int(i) for i in model.led_ids], np.asarray(poses["window_t0_us"]),
                   np.asarray(poses["window_t1_us"]))
    return SimpleNamespace(name=name, model=model, st=st, step_us=step_us, poses=poses, blobs=blobs, prob=prob,
                           true_uv=true_uv, vis=vis)


def main() -> None:
    ap = kept_run_parser(__doc__.splitlines()[0])
    args = ap.parse_args()
    run = kept_run(args)
    name, model, st, step_us, poses, blobs, prob, true_uv, vis = (
        run.name, run.model, run.st, run.step_us, run.poses, run.blobs, run.prob, run.true_uv, run.vis)
    sol, _ = solve_flight(prob, camera=model.camera, points_m=model.led_positions_m, step_us=step_us, settings=st)
    pred = batch_merged.predicted_images(model.camera, model.led_positions_m, sol)
    again = batch_merged.with_merged_blobs(prob, poses, blobs, model.led_ids, model.led_freqs_hz, pred, st)
    n, n_led = prob.mask.shape
    truth = np.full((n, n_led), -1)
    share = np.full((n, n_led), np.nan)
    for k, j in zip(*np.nonzero(prob.mask)):
        if np.linalg.norm(prob.uv[k, j] - true_uv[k, j]) > 3:
            continue
        for i in range(n_led):
            d = true_uv[k, i] - true_uv[k, j]
            if i != j and not prob.mask[k, i] and vis[k, i] and np.linalg.norm(d) < 6:
                truth[k, j], share[k, j] = i, (prob.uv[k, j] - true_uv[k, j]) @ d / (d @ d)
    merged = truth >= 0
    print(f"{name}: {prob.mask.sum()} identified blobs, {merged.sum()} truly merged")
    if again is None:
        print("  no blob explained as a pair (one solve)")
        return
    pair = again.partner != np.arange(n_led)[None, :]
    both = pair & merged
    print(f"  explained as a pair: {pair.sum()}; truly merged among them {both.sum()} "
          f"(right partner {(both & (again.partner == truth)).sum()}); truly merged left single {(merged & ~pair).sum()}")
    if both.any():
        err = again.share[both] - share[both]
        print(f"  share: estimated median {np.median(again.share[both]):.3f}, true {np.median(share[both]):.3f}, "
              f"rms error {np.sqrt(np.mean(err**2)):.3f}")
    other = pair & ~merged
    if other.any():
        print(f"  paired, not truly merged: {other.sum()}, share median {np.median(again.share[other]):.3f}")


if __name__ == "__main__":
    main()
