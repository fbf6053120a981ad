"""The ring pipeline end to end: `evproc simulate ring` then `evproc run --pipeline ring` (chunks, the
tracker within a chunk, the temporal gate), scored against the simulator's truth.

Per path-centre range (``--ranges``; the preset's circle of 2.5 m radius at 1.5 m/s, altitude 4 m, its
lamps, beacon and strobe), it prints over the output windows:
- in view: windows whose centre time has the ring in view (visibility.csv);
- pose %: of those, windows with a pose in poses.parquet (after the temporal gate, whose count is
  printed: run.json's counts.gated);
- wrong: poses farther than 25 % of the range from the truth (on a distractor, or a mis-fitted ring);
- out of view: poses in windows without the ring in view (should be 0);
- median worst-axis |error| / range of the other poses (%), with ring-range bins of 2-6, 6-12, > 12 m.

Usage: python bench/ring_e2e.py [--ranges 4,10,20] [--duration S] [--seed N] [--method conic|papers] [--data DIR]
       [--ring 'motion_compensation: false, papers_bearing: false, conic_scale: plane, papers_key_points: tips'
        --tag=-previous]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def evproc(*args: str) -> float:
    """Run the CLI; its children's CPU seconds."""
    before = os.times()
    subprocess.run([sys.executable, "-m", "evproc", *args], check=True, stdout=subprocess.DEVNULL)
    after = os.times()
    return (after.children_user - before.children_user) + (after.children_system - before.children_system)


def score(sim: Path, out: Path) -> dict:
    """Every output window (run.json's grid; poses.parquet holds the windows with a pose) against the truth."""
    poses = pq.read_table(out / "poses.parquet").to_pydict()
    summary = json.loads((out / "run.json").read_text())
    grid, counts = summary["windows"], summary["counts"]
    t_us = grid["t0_us"] + np.arange(grid["n_windows"]) * grid["step_us"] + grid["window_us"] // 2 \
        if "t0_us" in grid else None
    t_pose = np.asarray(poses["t_us"], np.int64)
    if t_us is None:
        t_us = summary["inputs"]["t_first_us"] + np.arange(grid["n_windows"]) * grid["step_us"] + grid["window_us"] // 2
    est = np.full((len(t_us), 3), np.nan)
    k = np.clip(np.searchsorted(t_us, t_pose), 0, len(t_us) - 1)
    near = np.abs(t_us[k] - t_pose) <= grid["step_us"] // 2
    est[k[near]] = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1).astype(float)[near]
    valid = np.all(np.isfinite(est), axis=1)
    gt = np.loadtxt(sim / "gt_camera.tum")
    truth = np.stack([np.interp(t_us * 1e-6, gt[:, 0], gt[:, k]) for k in (1, 2, 3)], axis=1)
    rows = [line.split(",", 1) for line in (sim / "visibility.csv").read_text().splitlines()[1:]]
    t_vis = np.array([float(r[0]) for r in rows])
    seen_all = np.array([r[1].strip().strip('"') == "ring" for r in rows])
    seen = seen_all[np.clip(np.searchsorted(t_vis, t_us * 1e-6), 0, len(seen_all) - 1)]
    rng = np.linalg.norm(truth, axis=1)
    wrong = valid & (np.linalg.norm(est - truth, axis=1) > 0.25 * rng)
    good = valid & ~wrong & seen
    rel = np.abs(est - truth) / rng[:, None]

    def worst(sel):
        return 100 * float(np.max(np.median(rel[sel], axis=0))) if sel.any() else np.nan

    return {"windows": len(t_us), "in_view": int(seen.sum()), "pose_pct": 100 * float(valid[seen].mean()) if seen.any()
            else np.nan, "wrong": int(wrong.sum()), "out_of_view": int((valid & ~seen).sum()),
            "err_all": worst(good), "err_2_6": worst(good & (rng <= 6)), "err_6_12": worst(good & (rng > 6) & (rng <= 12)),
            "err_12": worst(good & (rng > 12)), "range_min": float(rng[seen].min()) if seen.any() else np.nan,
            "range_max": float(rng[seen].max()) if seen.any() else np.nan, "gated": counts.get("gated", 0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges", default="4,10,20", help="path-centre ranges, m (comma-separated)")
    ap.add_argument("--duration", type=float, default=4.0, help="flight length per range, s")
    ap.add_argument("--seed", type=int, default=3, help="simulation seed")
    ap.add_argument("--method", default="conic", choices=("conic", "papers"))
    ap.add_argument("--data", type=Path, default=None, help="keep simulations and runs here (default: a temp dir)")
    ap.add_argument("--ring", default="", help="more ring settings, YAML flow items (e.g. 'motion_compensation: false')")
    ap.add_argument("--tag", default="", help="suffix of the run folders (runs with other --ring settings)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or Path(tmp)
        print(f"{'range m':>7} {'ring m':>11} {'windows':>7} {'in view':>7} {'pose %':>6} {'wrong':>5} {'off-view':>8} "
              f"{'err %':>6} {'2-6 m':>6} {'6-12 m':>6} {'>12 m':>6} {'gated':>5} {'run CPU-s':>9} {'wall s':>6}")
        for r in (float(v) for v in args.ranges.split(",")):
            sim = data / f"e2e-ring-{r:g}m-{args.duration:g}s-seed{args.seed}"
            if not (sim / "truth.yaml").exists():
                evproc("simulate", "ring", "-o", str(sim), "--duration", str(args.duration), "--seed", str(args.seed),
                       "--range-m", str(r), "--overwrite", "--no-progress")
            out = data / f"{sim.name}-run-{args.method}{args.tag}"
            cfg = out.with_suffix(".yaml")
            cfg.write_text(f"recording: {sim / 'recording.zarr'}\ncamera: {sim / 'camchain.yaml'}\n"
                           f"marker: {sim / 'marker.yaml'}\ncamera_pose: {sim / 'camera_pose.yaml'}\n"
                           f"pipeline: ring\nring: {{method: {args.method}{', ' + args.ring if args.ring else ''}}}\n"
                           f"output: {out}\n")
            started = time.perf_counter()
            cpu = evproc("run", str(cfg), "--overwrite", "--no-progress")
            wall = time.perf_counter() - started
            s = score(sim, out)
            print(f"{r:7g} {s['range_min']:5.1f}-{s['range_max']:<5.1f} {s['windows']:7d} {s['in_view']:7d} "
                  f"{s['pose_pct']:6.1f} {s['wrong']:5d} {s['out_of_view']:8d} {s['err_all']:6.2f} {s['err_2_6']:6.2f} "
                  f"{s['err_6_12']:6.2f} {s['err_12']:6.2f} {s['gated']:5d} {cpu:9.1f} {wall:6.1f}", flush=True)


if __name__ == "__main__":
    main()
