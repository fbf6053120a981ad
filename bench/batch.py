"""Batch estimator against the per-window solver on short simulated uvdar flights (issue 17's goals).

For each lens (pinhole, fisheye): simulate a flight, ingest it, run the constellation pipeline
once (chunks kept), then derive both estimators' poses from the same merged per-window results:
``window`` (P3P/PnP + temporal stage, as ``evproc run --estimator window``) and ``batch``. Prints
against the simulator's truth (gt_camera.tum, visibility.csv):

- coverage: windows with a pose / windows with >= 2 LEDs visible (goal >= 95 %);
- distance MAE over 1-20 m on those windows (goal <= 0.25 m);
- median position error in 3-LED windows, batch against window (goal: batch no worse);
- fraction of windows whose distance error lies within the reported 1-sigma (goal 60-75 %);
- time: the whole ``evproc run`` of the window estimator (the anchor, same run) and the batch
  estimation on top of it, cold (first call: compilation, unless the jax cache has it) and warm.

Usage: python bench/batch.py [--duration 6] [--seed 3] [--out DIR]   (about 2-3 min on 2 cores)
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from evproc.cluster.schedule import ScheduleSettings, merge_tables
from evproc.config import OutputSettings, RunConfig
from evproc.estimate import estimate_batch
from evproc.gt.tum import read_tum
from evproc.run import _postprocess, build_task, run
from evproc.pipelines.windows import split_table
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
    three = vis_rows == 3
    out = {"coverage": float(np.mean(has[vis >= 2])), "n_2led_windows": int(np.sum(vis == 2)),
           "n_ge2_windows": int(np.sum(vis >= 2)), "mae_m": float(np.mean(np.abs(d_err[band]))),
           "median_3led_m": float(np.median(np.linalg.norm(est - gt, axis=1)[three])) if three.any() else np.nan}
    sig = rows.get("sigma_distance_m")
    if sig is not None and np.isfinite(sig).any():
        out["within_1sigma"] = float(np.mean(np.abs(d_err[band]) <= sig[band]))
    return out


def bench(lens: str, duration_s: float, seed: int, root: Path) -> None:
    base = make_scene("uvdar")
    scene = make_scene("uvdar", duration_s=duration_s, seed=seed, camera=CameraSettings(lens=lens),
                       trajectory=dataclasses.replace(base.trajectory))
    sim, out = root / f"{lens}-sim", root / f"{lens}-run"
    if not (sim / "truth.yaml").exists():
        simulate(scene, sim, raw=False, overwrite=True, progress=False)
    store = sim / "recording.zarr"  # the simulator writes the event store itself
    config = RunConfig(output=out, camera=sim / "camchain.yaml", pipeline="constellation", recording=store,
                       marker=sim / "marker.yaml", overwrite=True, schedule=ScheduleSettings(n_workers=0,
                                                                                               progress=False),
                       outputs=OutputSettings(keep_chunks=True))
    t0 = time.perf_counter()
    ran = run(config=config, log=lambda m: None)
    run_s = time.perf_counter() - t0
    task, _, step_us, _ = build_task(config)
    poses, blobs = split_table(merge_tables(ran.schedule.paths))
    window = _postprocess(dict(poses), config)
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        batch = estimate_batch(dict(poses), blobs, model=task.kwargs["model"], step_us=step_us,
                               settings=config.batch, schedule=config.schedule)
        times.append(time.perf_counter() - t0)
    fw, fb = _figures(window, sim, poses["t_us"]), _figures(batch, sim, poses["t_us"])
    print(f"{lens}: {len(poses['t_us'])} windows, {fb['n_ge2_windows']} with >= 2 LEDs visible "
          f"({fb['n_2led_windows']} with exactly 2)")
    for name, f in (("window", fw), ("batch", fb)):
        print(f"  {name:6s} coverage {100 * f['coverage']:5.1f} %  distance MAE {f['mae_m']:.3f} m  "
              f"3-LED median {f['median_3led_m']:.3f} m" +
              (f"  within 1 sigma {100 * f['within_1sigma']:.1f} %" if "within_1sigma" in f else ""))
    print(f"  time: evproc run (window) {run_s:.2f} s (anchor); batch estimation cold {times[0]:.2f} s "
          f"({100 * times[0] / run_s:.1f} %), warm {times[1]:.2f} s ({100 * times[1] / run_s:.1f} %)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="flight length, s")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--lens", choices=["pinhole", "fisheye", "both"], default="both")
    ap.add_argument("--out", type=Path, help="work folder (default: a temporary one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        for lens in (["pinhole", "fisheye"] if args.lens == "both" else [args.lens]):
            bench(lens, args.duration, args.seed, root)


if __name__ == "__main__":
    main()
