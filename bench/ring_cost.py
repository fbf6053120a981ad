"""Ring pipeline per-window cost: the base commit's detector, today's without the motion compensation
and pose corrections (bench/ring.py's ``PREVIOUS``), today's, and today's with ``frame_runs: true``
("runs"), alternating, in CPU and wall time.

On the scenes of bench/ring.py (simulated into ``--data`` if missing), every window's detection and
conic pose is timed; the detectors run in turn, ``--rounds`` times (after one untimed pass that
compiles each layout), so the machine's load falls on all of them alike. It prints, per round and
detector, the median CPU ms (``time.process_time``, this process) and wall ms per window, then the
medians over the rounds and the ratios to the base.

Usage: python bench/ring_cost.py [--ranges 3,12] [--rounds 3] [--data DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from evproc.calib import load_camchain
from evproc.gt.geodesy import load_camera_pose
from evproc.pipelines import ring as new_ring
from evproc.pipelines.ring_pose import ring_pose
from evproc.pipelines.settings import RingSettings
from evproc.pipelines.windows import iter_window_events
from evproc.sim.marker import load_marker
from evproc.store import open_store

from ring import PREVIOUS, old_ring_module, scene_dir


def windows(sim: Path):
    cam = next(iter(load_camchain(sim / "camchain.yaml").values()))[0]
    up = load_camera_pose(sim / "camera_pose.yaml").rotation_enu_cam().inv().apply([0.0, 0.0, 1.0])
    base = replace(RingSettings(), prior_normal_cam=tuple(float(v) for v in up), method="conic")
    store = open_store(sim / "recording.zarr")
    ev = store.read_range(0, store.n_events)
    window_us, step_us = new_ring.window_us_step(base)
    n = int((int(ev.t[-1]) - window_us) // step_us) + 1
    return cam, load_marker(sim / "marker.yaml"), base, [
        (t0, w) for _, t0, w in iter_window_events(ev, t0_us=0, n_windows=n, window_us=window_us, step_us=step_us)]


def one_pass(mod, settings, model, wins) -> tuple[float, float]:
    cpu, wall = [], []
    for t0, w in wins:
        c0, w0 = time.process_time(), time.perf_counter()
        det = mod.detect_ring(w, t0, settings, model) if len(w) else None
        if det is not None:
            ring_pose(det, settings, model)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges", default="3,12", help="path-centre ranges, m (comma-separated)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating timed rounds")
    ap.add_argument("--data", type=Path, default=None, help="simulations folder (default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or Path(tmp)
        old = old_ring_module(Path(tmp))
        configs = {"base": (old, {"median_px": 3, "max_size_disagreement": 0.0, "dot_radius": False,
                                  "papers_bearing": False, "conic_scale": "plane"}),
                   "previous": (new_ring, PREVIOUS), "new": (new_ring, {}), "runs": (new_ring, {"frame_runs": True})}
        for r in (float(v) for v in args.ranges.split(",")):
            cam, marker, base, wins = windows(scene_dir(data, r, 1.2))
            runs = {name: (mod, replace(base, **kw), mod.model_from_marker(cam, marker))
                    for name, (mod, kw) in configs.items()}
            for mod, s, model in runs.values():
                one_pass(mod, s, model, wins)
            res = {name: [] for name in runs}
            for k in range(args.rounds):
                for name, (mod, s, model) in runs.items():
                    res[name].append(one_pass(mod, s, model, wins))
                    print(f"{r:g} m round {k} {name:8} CPU {res[name][-1][0]:7.1f} ms  wall {res[name][-1][1]:7.1f} ms"
                          f"  load {os.getloadavg()[0]:.1f}", flush=True)
            med = {name: np.median(np.array(v), axis=0) for name, v in res.items()}
            print(f"{r:g} m median over {args.rounds} rounds: " + ", ".join(
                f"{name} {m[0]:.1f} CPU-ms / {m[1]:.1f} ms" for name, m in med.items())
                + f"; new/base CPU {med['new'][0] / med['base'][0]:.2f}, new/previous CPU "
                  f"{med['new'][0] / med['previous'][0]:.2f}, runs/base CPU {med['runs'][0] / med['base'][0]:.2f}")


if __name__ == "__main__":
    main()
