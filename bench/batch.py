"""Batch estimator against the per-window solver on simulated uvdar flights (issue 17's goals).

For each lens (pinhole, fisheye): simulate a flight, ingest it, run the constellation pipeline
once (chunks kept), then derive both estimators' poses from the same merged per-window results:
``window`` (P3P/PnP + temporal stage, as ``evproc run --estimator window``) and ``batch``. Prints
against the simulator's truth (gt_camera.tum: the body origin in the camera frame, the quantity
both estimators report; visibility.csv):

- coverage: windows with a pose / windows with >= 2 LEDs visible (goal >= 95 %);
- distance MAE over 1-20 m on those windows (goal <= 0.25 m);
- median position error in windows with 3 LEDs visible, on the windows both estimators have a
  pose (the goal: batch no worse), and each estimator's own median over its own 3-LED windows;
- within 1 sigma: the share of per-axis position errors (camera x, y, z, pooled) within the
  reported per-axis 1-sigma, |e_i| <= sigma_i (68.3 % for calibrated Gaussian errors; goal
  60-75 %), overall and by LEDs seen, with its standard error from the windows' autocorrelation
  (:func:`coverage_spread`); and the share of distance errors within sigma_distance_m;
- time: the whole ``evproc run`` of the window estimator (the anchor, same run) and the batch
  estimation on top of it, on its first call in the process and warm.

``--reuse`` takes the per-window results of an earlier run in ``--out`` (its kept chunks) instead
of running ``evproc run`` again, so an estimator variant costs seconds (no run time then);
``--no-merged-blobs`` solves without the merged-LED-blob pass (``batch.merged_blobs``),
``--no-init-roots`` initialises from the per-window poses only (``batch.init_roots``).

``--cli`` instead times ``evproc run --estimator window`` and ``--estimator batch`` as separate
processes on the same flight (wall and CPU-s of each, alternating, ``--repeat`` times), the cost
goal's measure (at most +25 % on a 20 s flight).

Usage: python bench/batch.py [--duration 5] [--seed 3] [--range 6] [--lens both] [--out DIR] [--reuse]
       python bench/batch.py --cli --duration 20 --lens pinhole --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from evproc.cluster.schedule import ScheduleSettings, merge_tables
from evproc.config import OutputSettings, RunConfig
from evproc.estimate import estimate_batch
from evproc.gt.tum import read_tum
from evproc.pipelines.windows import split_table
from evproc.run import _postprocess, build_task, run
from evproc.sim.run import simulate
from evproc.sim.scenes import CameraSettings, make_scene


def _truth_at(sim: Path, t_us: np.ndarray) -> np.ndarray:
    gt = read_tum(sim / "gt_camera.tum")
    t = t_us * 1e-6
    return np.stack([np.interp(t, gt.t_s, gt.positions[:, a]) for a in range(3)], axis=1)


def _visible(sim: Path, t_us: np.ndarray) -> np.ndarray:
    """LEDs visible at each window centre (nearest visibility.csv sample)."""
    rows = (sim / "visibility.csv").read_text().splitlines()[1:]
    t = np.array([float(r.split(",", 1)[0]) for r in rows])
    n = np.array([len([s for s in r.split(",", 1)[1].strip('"').split(",") if s]) for r in rows])
    return n[np.clip(np.searchsorted(t, t_us * 1e-6), 0, len(t) - 1)]


def _figures(rows: dict, sim: Path, all_t_us: np.ndarray) -> dict:
    vis = _visible(sim, all_t_us)
    has = np.isin(all_t_us, rows["t_us"])
    est = np.stack([rows["x_m"], rows["y_m"], rows["z_m"]], axis=1)
    gt = _truth_at(sim, rows["t_us"])
    d_gt = np.linalg.norm(gt, axis=1)
    d_err = rows["distance_m"] - d_gt
    vis_rows = _visible(sim, rows["t_us"])
    band = (d_gt >= 1) & (d_gt <= 20) & (vis_rows >= 2)
    err = np.linalg.norm(est - gt, axis=1)
    out = {"coverage": float(np.mean(has[vis >= 2])), "n_2led_windows": int(np.sum(vis == 2)),
           "n_ge2_windows": int(np.sum(vis >= 2)), "mae_m": float(np.mean(np.abs(d_err[band]))),
           "t_us": rows["t_us"], "err_m": err, "vis": vis_rows,
           "median_3led_m": float(np.median(err[vis_rows == 3])) if (vis_rows == 3).any() else np.nan}
    sig = rows.get("sigma_x_m")
    if sig is not None and np.isfinite(sig).any():
        s = np.stack([rows["sigma_x_m"], rows["sigma_y_m"], rows["sigma_z_m"]], axis=1)
        inside = np.abs(est - gt) <= s
        out["within_1sigma"] = float(np.mean(inside))
        out["within_1sigma_by_leds"] = {int(k): (int(np.sum(rows["n_leds"] == k)),
                                                 float(np.mean(inside[rows["n_leds"] == k])))
                                        for k in np.unique(rows["n_leds"])}
        out["within_1sigma_distance"] = float(np.mean(np.abs(d_err) <= rows["sigma_distance_m"]))
        out["within_1sigma_se"], out["n_eff"] = coverage_spread(inside)
    return out


def coverage_spread(inside: np.ndarray) -> tuple[float, float]:
    """(standard error of the within-1-sigma share, effective number of windows) of ``inside``
    (N, 3) bool in window order. The share is the mean of y_k (each window's share of its 3 axes);
    neighbouring windows' errors are correlated through the motion prior, so Var(mean) = Var(y) / N
    times 1 + 2 sum_k rho_k (rho_k: y's autocorrelation at lag k, summed up to its first lag <= 0,
    Geyer's initial positive sequence), and N_eff = N / (1 + 2 sum_k rho_k)."""
    y = inside.mean(axis=1)
    n = y.size
    c = y - y.mean()
    var = float(np.mean(c * c))
    if n < 3 or var == 0:
        return 0.0, float(n)
    tau = 1.0
    for k in range(1, n // 2):
        rho = float(np.mean(c[:-k] * c[k:])) / var
        if rho <= 0:
            break
        tau += 2 * rho
    return float(np.sqrt(var * tau / n)), n / tau


def _common_3led_median(fw: dict, fb: dict) -> tuple[float, float, int]:
    """Median 3-LED position errors (window, batch) on the windows where both have a pose."""
    both, iw, ib = np.intersect1d(fw["t_us"], fb["t_us"], return_indices=True)
    three = fw["vis"][iw] == 3
    if not three.any():
        return np.nan, np.nan, 0
    return float(np.median(fw["err_m"][iw][three])), float(np.median(fb["err_m"][ib][three])), int(three.sum())


def _scene(lens: str, duration_s: float, seed: int, range_m: float):
    return make_scene("uvdar", duration_s=duration_s, seed=seed, range_m=range_m, camera=CameraSettings(lens=lens))


def _simulated(lens: str, duration_s: float, seed: int, range_m: float, root: Path) -> Path:
    sim = root / f"{lens}-s{seed}-r{range_m:g}-d{duration_s:g}-sim"
    if not (sim / "truth.yaml").exists():
        simulate(_scene(lens, duration_s, seed, range_m), sim, raw=False, overwrite=True, progress=False)
    return sim


def bench(lens: str, duration_s: float, seed: int, range_m: float, root: Path, *, reuse: bool = False,
          merged_blobs: bool = True, init_roots: bool = True) -> None:
    sim = _simulated(lens, duration_s, seed, range_m, root)
    out = sim.with_name(sim.name[:-4] + "-run")
    config = RunConfig(output=out, camera=sim / "camchain.yaml", pipeline="constellation",
                       recording=sim / "recording.zarr", marker=sim / "marker.yaml", overwrite=True,
                       estimator="window", schedule=ScheduleSettings(n_workers=0, progress=False),
                       outputs=OutputSettings(keep_chunks=True))
    config = dataclasses.replace(config, batch=dataclasses.replace(config.batch, merged_blobs=merged_blobs,
                                                                      init_roots=init_roots))
    chunks = sorted((out / "chunks").glob("chunk-*.npz"))
    if reuse and chunks:
        run_s = float("nan")
    else:
        t0 = time.perf_counter()
        chunks = run(config=config, log=lambda m: None).schedule.paths
        run_s = time.perf_counter() - t0
    task, _, step_us, _ = build_task(config)
    poses, blobs = split_table(merge_tables(chunks))
    window = _postprocess(dict(poses), config)
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        batch = estimate_batch(dict(poses), blobs, model=task.kwargs["model"], step_us=step_us,
                               settings=config.batch, schedule=config.schedule, pose=config.constellation.pose)
        times.append(time.perf_counter() - t0)
    fw, fb = _figures(window, sim, poses["t_us"]), _figures(batch, sim, poses["t_us"])
    mw, mb, n3 = _common_3led_median(fw, fb)
    print(f"{lens} (seed {seed}, range {range_m:g} m, {duration_s:g} s): {len(poses['t_us'])} windows, "
          f"{fb['n_ge2_windows']} with >= 2 LEDs visible ({fb['n_2led_windows']} with exactly 2)")
    for name, f in (("window", fw), ("batch", fb)):
        line = (f"  {name:6s} coverage {100 * f['coverage']:5.1f} %  distance MAE {f['mae_m']:.3f} m  "
                f"3-LED median {f['median_3led_m']:.4f} m")
        if "within_1sigma" in f:
            by = ", ".join(f"{k} LEDs {100 * v:.0f} % of {n}" for k, (n, v) in f["within_1sigma_by_leds"].items())
            line += (f"  within 1 sigma (per axis) {100 * f['within_1sigma']:.1f} +- {100 * f['within_1sigma_se']:.1f} % "
                     f"(N_eff {f['n_eff']:.0f}; {by}); "
                     f"distance {100 * f['within_1sigma_distance']:.1f} %")
        print(line)
    print(f"  3-LED median on the {n3} windows both have: window {mw:.4f} m, batch {mb:.4f} m")
    print(f"  time: evproc run (window) {run_s:.2f} s (anchor); batch estimation first call {times[0]:.2f} s "
          f"({100 * times[0] / run_s:.1f} %), warm {times[1]:.2f} s ({100 * times[1] / run_s:.1f} %)")


def _timed(cmd: list[str]) -> tuple[float, float]:
    """(wall s, CPU-s user+system) of a child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_cost(lens: str, duration_s: float, seed: int, range_m: float, root: Path, repeat: int) -> None:
    sim = _simulated(lens, duration_s, seed, range_m, root)
    evproc = str(Path(sys.executable).with_name("evproc"))
    res: dict[str, list] = {"window": [], "batch": []}
    for _ in range(repeat):
        for est in ("window", "batch"):
            cmd = [evproc, "run", "--recording", str(sim / "recording.zarr"), "--camera", str(sim / "camchain.yaml"),
                   "--marker", str(sim / "marker.yaml"), "--pipeline", "constellation", "--estimator", est,
                   "-o", str(root / f"cli-{lens}-{est}"), "--workers", "0", "--overwrite", "--no-progress"]
            res[est].append(_timed(cmd))
    print(f"{lens} (seed {seed}, range {range_m:g} m, {duration_s:g} s), evproc run, load {os.getloadavg()[0]:.1f}:")
    for est, runs in res.items():
        print(f"  {est:6s} " + "; ".join(f"wall {w:.1f} s, CPU {c:.1f} s" for w, c in runs))
    w = np.array([r[0] for r in res["window"]]), np.array([r[0] for r in res["batch"]])
    c = np.array([r[1] for r in res["window"]]), np.array([r[1] for r in res["batch"]])
    print(f"  batch / window: wall {100 * (np.median(w[1]) / np.median(w[0]) - 1):+.1f} %, "
          f"CPU {100 * (np.median(c[1]) / np.median(c[0]) - 1):+.1f} % (medians)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="flight length, s")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--range", type=float, default=6.0, help="camera to flight centre, m")
    ap.add_argument("--lens", choices=["pinhole", "fisheye", "both"], default="both")
    ap.add_argument("--cli", action="store_true", help="time evproc run with each estimator instead")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each estimator with --cli")
    ap.add_argument("--out", type=Path, help="work folder (default: a temporary one)")
    ap.add_argument("--reuse", action="store_true", help="reuse an earlier run's kept chunks in --out")
    ap.add_argument("--no-merged-blobs", action="store_true", help="solve without the merged-LED-blob pass")
    ap.add_argument("--no-init-roots", action="store_true",
                    help="initialise from the per-window poses, not every P3P root (batch.init_roots)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        for lens in (["pinhole", "fisheye"] if args.lens == "both" else [args.lens]):
            if args.cli:
                cli_cost(lens, args.duration, args.seed, args.range, root, args.repeat)
            else:
                bench(lens, args.duration, args.seed, args.range, root, reuse=args.reuse,
                      merged_blobs=not args.no_merged_blobs, init_roots=not args.no_init_roots)


if __name__ == "__main__":
    main()
