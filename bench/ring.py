"""Ring pipeline among lamps and beacons: detection rate, wrong poses, accuracy, per-window cost.

Simulates short ``ring`` flights (the preset's distractors: 100/120 Hz mains lamps, a static 43 Hz
beacon, a 33 Hz strobe crossing the view, 96 discrete ring LEDs or ``--leds``) at several ranges,
then runs on every window the detector of the base commit c0ff1eb (``detect_ring``, read with
``git show`` into a temporary module: the anchor, measured in the same run), "previous": today's
without motion compensation, the papers' centre on the camera ray and the conic's scale from the
tips (``PREVIOUS``), and today's, each
followed by both pose methods (the papers' extreme points, the exact conic). Per detector and
method it prints, over the windows with the ring in view (visibility.csv at the window centre):
- pose %: windows that gave a pose;
- wrong: poses farther than 25 % of the range from the truth (the lamp, the beacon, the strobe);
- per-axis relative error: median over poses of |error along x, y, z| / range, the worst axis,
  at 2-6 m and over all ranges (wrong poses excluded, they are counted apart); beside it the
  papers' own definition, |error| / |true coordinate| per axis, only where |true| >= range / 4;
- ms/window: median wall time of detection + conic pose over a second pass of the middle range's
  windows (the first pass compiled their layouts).
No temporal gate is applied: these are the per-window results.

Usage: python bench/ring.py [--duration S] [--ranges 3,5,12,24] [--data DIR] [--leds N] [--seed N]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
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
from evproc.sim.run import simulate
from evproc.sim.scenes import make_scene, ring_leds_marker
from evproc.store import open_store

BASE_COMMIT = "c0ff1eb"
PREVIOUS = {"motion_compensation": False, "papers_bearing": False, "conic_scale": "plane", "papers_key_points": "tips"}
"""Today's settings without the corrections of 2026-12-17 evening (the ring image of the band-passed
pixels over the whole window, the papers' eq. (8) direction, the conic's plane-cut scale, the papers'
key points from the extreme pixels in every window)."""
REPO = Path(__file__).resolve().parents[1]


def old_ring_module(tmp: Path, commit: str = BASE_COMMIT):
    """pipelines/ring.py of ``commit`` as a module (it imports today's ring_pose lazily)."""
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:pipelines/ring.py"], check=True,
                         capture_output=True, text=True).stdout
    name = f"ring_{commit}"
    path = tmp / f"{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def scene_dir(data: Path, range_m: float, duration_s: float, n_leds: int = 96, seed: int = 7) -> Path:
    out = data / (f"ring-{range_m:g}m-{duration_s:g}s" + (f"-{n_leds}leds" if n_leds != 96 else "")
                  + (f"-seed{seed}" if seed != 7 else ""))
    if not (out / "truth.yaml").exists():
        # Altitude keeps the view ~15-25 deg above the ring plane, as a camera below a flight would.
        scene = make_scene("ring", duration_s=duration_s, range_m=range_m, altitude_m=0.5 + 0.35 * range_m, seed=seed,
                           marker=ring_leds_marker(make_scene("ring"), n_leds))
        simulate(scene, out, overwrite=True)
    return out


def truth_at(sim: Path, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(body origin in the camera frame (N, 3) m, ring in view (N,) bool) at t_us."""
    gt = np.loadtxt(sim / "gt_camera.tum")
    t_s = t_us * 1e-6
    pos = np.stack([np.interp(t_s, gt[:, 0], gt[:, k]) for k in (1, 2, 3)], axis=1)
    rows = [line.split(",", 1) for line in (sim / "visibility.csv").read_text().splitlines()[1:]]
    t_vis = np.array([float(r[0]) for r in rows])
    seen = np.array([r[1].strip().strip('"') == "ring" for r in rows])
    return pos, seen[np.clip(np.searchsorted(t_vis, t_s), 0, len(seen) - 1)]


def run_scene(sim: Path, detectors: dict, timed: bool) -> dict:
    """Poses of every window by each detector and both methods; ``timed``: a second, timed pass
    (the first compiles each layout the windows need)."""
    cam = next(iter(load_camchain(sim / "camchain.yaml").values()))[0]
    marker = load_marker(sim / "marker.yaml")
    up = load_camera_pose(sim / "camera_pose.yaml").rotation_enu_cam().inv().apply([0.0, 0.0, 1.0])
    base = replace(RingSettings(), prior_normal_cam=tuple(float(v) for v in up))
    store = open_store(sim / "recording.zarr")
    ev = store.read_range(0, store.n_events)
    window_us, step_us = new_ring.window_us_step(base)
    n = int((int(ev.t[-1]) - window_us) // step_us) + 1
    t_mid = np.arange(n) * step_us + window_us // 2
    truth, seen = truth_at(sim, t_mid)
    out = {"truth": truth, "seen": seen}
    for name, (mod, defaults) in detectors.items():
        settings = replace(base, **defaults)
        model = mod.model_from_marker(cam, marker)
        res = {m: np.full((n, 3), np.nan) for m in ("papers", "conic")}
        for k, t0, w in iter_window_events(ev, t0_us=0, n_windows=n, window_us=window_us, step_us=step_us):
            det = mod.detect_ring(w, t0, settings, model) if len(w) else None
            if det is None:
                continue
            for method in ("papers", "conic"):
                row = ring_pose(det, replace(settings, method=method), model)
                if row is not None:
                    res[method][k] = [row["x_m"], row["y_m"], row["z_m"]]
        times = []
        for k, t0, w in iter_window_events(ev, t0_us=0, n_windows=n if timed else 0, window_us=window_us,
                                           step_us=step_us):
            started = time.perf_counter()
            det = mod.detect_ring(w, t0, settings, model) if len(w) else None
            if det is not None:
                ring_pose(det, replace(settings, method="conic"), model)
            times.append(time.perf_counter() - started)
        out[name] = {"poses": res, "ms": 1e3 * np.median(times) if times else np.nan}
    return out


def summarise(scenes: list[dict], name: str, method: str) -> dict:
    seen = np.concatenate([s["seen"] for s in scenes])
    truth = np.concatenate([s["truth"] for s in scenes])
    est = np.concatenate([s[name]["poses"][method] for s in scenes])
    rng = np.linalg.norm(truth, axis=1)
    has = np.all(np.isfinite(est), axis=1)
    rel = np.abs(est - truth) / rng[:, None]
    wrong = has & (np.linalg.norm(est - truth, axis=1) > 0.25 * rng)
    good = has & ~wrong & seen
    near = good & (rng <= 6.0)

    def worst_axis(sel):
        return float(np.max(np.median(rel[sel], axis=0))) if sel.any() else np.nan

    # The papers' own definition (ring-marker-localization.txt Sec. IV: "subtracting ... then divided by
    # the benchmark value"), per axis |error| / |true coordinate|; it is meaningless where the true
    # coordinate is near zero (x, y of a ring near the image centre), so only where |true| >= range / 4.
    own = np.abs(est - truth) / np.maximum(np.abs(truth), 1e-9)
    big = np.abs(truth) >= 0.25 * rng[:, None]

    def worst_own(sel):
        meds = [np.median(own[sel & big[:, k], k]) for k in range(3) if (sel & big[:, k]).any()]
        return 100 * float(np.max(meds)) if meds else np.nan

    return {"pose_pct": 100.0 * np.mean(has[seen]) if seen.any() else np.nan, "wrong": int(wrong.sum()),
            "n_seen": int(seen.sum()), "rel_near_pct": 100 * worst_axis(near), "rel_all_pct": 100 * worst_axis(good),
            "rel_far_pct": 100 * worst_axis(good & (rng > 6.0)), "own_near_pct": worst_own(near),
            "own_all_pct": worst_own(good)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.2, help="flight length per range, s")
    ap.add_argument("--ranges", default="3,5,12,24", help="path-centre ranges, m (comma-separated)")
    ap.add_argument("--data", type=Path, default=None, help="keep the simulations here (default: a temp dir)")
    ap.add_argument("--leds", type=int, default=96, help="LEDs in the ring (24-32: separate dots at range)")
    ap.add_argument("--seed", type=int, default=7, help="simulation seed (7: the scenes the settings were chosen on)")
    args = ap.parse_args()
    ranges = [float(r) for r in args.ranges.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or Path(tmp)
        data.mkdir(parents=True, exist_ok=True)
        # The base commit's detector with its own defaults (its median filter was on: 3 px).
        # The base detector runs today's ring_pose with the range cross-check and the dot radius correction off.
        detectors = {"base": (old_ring_module(Path(tmp)), {"median_px": 3, "max_size_disagreement": 0.0,
                                                            "dot_radius": False, "papers_bearing": False,
                                                            "conic_scale": "plane"}),
                     "previous": (new_ring, PREVIOUS),
                     "new": (new_ring, {})}
        t0 = time.perf_counter()
        sims = [scene_dir(data, r, args.duration, args.leds, args.seed) for r in ranges]
        print(f"simulated {len(sims)} ring flights of {args.duration:g} s in {time.perf_counter() - t0:.1f} s")
        scenes = [run_scene(sim, detectors, timed=i == len(sims) // 2) for i, sim in enumerate(sims)]
    print(f"{'detector':8} {'method':7} {'pose %':>7} {'wrong':>6} {'axis err 2-6 m %':>17} "
          f"{'>6 m %':>7} {'all %':>6} {'papers-def 2-6 m %':>19} {'all %':>6}"
          f"  (windows with the ring in view: {scenes and sum(s['seen'].sum() for s in scenes)})")
    for name in ("base", "previous", "new"):
        for method in ("papers", "conic"):
            r = summarise(scenes, name, method)
            print(f"{name:8} {method:7} {r['pose_pct']:7.1f} {r['wrong']:6d} {r['rel_near_pct']:17.2f} "
                  f"{r['rel_far_pct']:7.2f} {r['rel_all_pct']:6.2f} {r['own_near_pct']:19.2f} {r['own_all_pct']:6.2f}")
    print("per range (new, conic): " + ", ".join(
        f"{rg:g} m: {summarise([s], 'new', 'conic')['pose_pct']:.0f} % / {summarise([s], 'new', 'conic')['wrong']} wrong"
        for rg, s in zip(ranges, scenes)))
    timed = scenes[len(scenes) // 2]
    base_ms, prev_ms, new_ms = timed["base"]["ms"], timed["previous"]["ms"], timed["new"]["ms"]
    print(f"ms/window at {ranges[len(ranges) // 2]:g} m (median of the warm pass): base {base_ms:.1f}, "
          f"previous {prev_ms:.1f}, new {new_ms:.1f}, ratio new/base {new_ms / base_ms:.2f} (goal <= 2)")


if __name__ == "__main__":
    main()
