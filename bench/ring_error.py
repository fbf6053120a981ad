"""Where the ring pipeline's position error comes from: per window, error along / across the line of
sight, the ring's image motion in the window, and the fitted ellipse against the true one.

For every window with a ring detection of the ``ring`` scene (simulated as bench/ring.py does, or
read from ``--data``), it prints one line:
- range, speed (m/s) and the ring centre's image motion over the window (px) against the ring's
  true image diameter at the window's mid-time (px);
- for both pose methods, the error along the line of sight and across it, % of range;
- the horizontal extent X_R - X_L of the detected ring pixels (motion-compensated unless
  ``--no-motion``), of the dot-corrected key points and of the mid-line ellipse fitted by the conic
  method, against the true projected ring at mid-time (px).
Then the medians per range. Usage: python bench/ring_error.py [--ranges 3,5,12,24] [--data DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from evproc.calib import load_camchain
from evproc.gt.geodesy import load_camera_pose
from evproc.kernels.camera import project
from evproc.pipelines import ring as ring_pipe
from evproc.pipelines.ring_pose import band_midline, corrected_tips, ellipse_conic, ring_pose
from evproc.pipelines.settings import RingSettings
from evproc.pipelines.windows import iter_window_events
from evproc.sim.marker import load_marker
from evproc.store import open_store

from ring import scene_dir


def extent_x(q_px: np.ndarray) -> float:
    """Horizontal extent of the ellipse x^T q x = 0 (pixels), px."""
    a = q_px[:2, :2]
    c = np.linalg.solve(a, -q_px[:2, 2])
    k = c @ a @ c - q_px[2, 2]
    return float(2 * np.sqrt(k * np.linalg.inv(a)[0, 0]))


def run(sim: Path, settings: RingSettings) -> list[dict]:
    cam = next(iter(load_camchain(sim / "camchain.yaml").values()))[0]
    marker = load_marker(sim / "marker.yaml")
    up = load_camera_pose(sim / "camera_pose.yaml").rotation_enu_cam().inv().apply([0.0, 0.0, 1.0])
    settings = replace(settings, prior_normal_cam=tuple(float(v) for v in up))
    model = ring_pipe.model_from_marker(cam, marker)
    gt = np.loadtxt(sim / "gt_camera.tum")
    leds = marker.ring.led_positions_m()
    store = open_store(sim / "recording.zarr")
    ev = store.read_range(0, store.n_events)
    window_us, step_us = ring_pipe.window_us_step(settings)
    n = int((int(ev.t[-1]) - window_us) // step_us) + 1

    def pose_at(t_s):
        p = np.array([np.interp(t_s, gt[:, 0], gt[:, k]) for k in (1, 2, 3)])
        i = int(np.clip(np.searchsorted(gt[:, 0], t_s), 0, len(gt) - 1))
        return p, Rotation.from_quat(gt[i, 4:8])

    rows = []
    for k, t0, w in iter_window_events(ev, t0_us=0, n_windows=n, window_us=window_us, step_us=step_us):
        det = ring_pipe.detect_ring(w, t0, settings, model) if len(w) else None
        if det is None:
            continue
        t_mid = (t0 + window_us / 2) * 1e-6
        p, rot = pose_at(t_mid)
        p0, _ = pose_at(t0 * 1e-6)
        p1, _ = pose_at((t0 + window_us) * 1e-6)
        uv = np.asarray(project(cam, rot.apply(leds) + p)[0])
        c01 = np.asarray(project(cam, np.stack([p0, p1]))[0])
        q_true = ellipse_conic(uv)
        row = dict(range_m=float(np.linalg.norm(p)), speed=float(np.linalg.norm(p1 - p0) / (window_us * 1e-6)),
                   motion_px=float(np.linalg.norm(c01[1] - c01[0])), true_dx=extent_x(q_true),
                   pix_dx=float(det.right[0] - det.left[0]))
        u_left, u_right = corrected_tips(det)
        row["dot_dx"] = u_right - u_left
        q_mid = ellipse_conic(band_midline(det.pixels_xy, settings.midline_angles))
        row["mid_dx"] = extent_x(q_mid) if q_mid is not None else np.nan
        los = p / np.linalg.norm(p)
        for method in ("papers", "conic"):
            out = ring_pose(det, replace(settings, method=method), model)
            if out is None:
                row[f"{method}_along"] = row[f"{method}_across"] = np.nan
                continue
            e = np.array([out["x_m"], out["y_m"], out["z_m"]]) - p
            along = float(e @ los)
            row[f"{method}_along"] = 100 * along / row["range_m"]
            row[f"{method}_across"] = 100 * float(np.linalg.norm(e - along * los)) / row["range_m"]
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.2, help="flight length per range, s")
    ap.add_argument("--ranges", default="3,5,12,24", help="path-centre ranges, m (comma-separated)")
    ap.add_argument("--data", type=Path, default=None, help="simulations folder (default: a temp dir)")
    ap.add_argument("--quiet", action="store_true", help="medians only")
    ap.add_argument("--no-dot-radius", action="store_true", help="without the LED dot radius correction")
    ap.add_argument("--no-motion", action="store_true", help="without motion compensation")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or Path(tmp)
        keys = ("range_m", "speed", "motion_px", "true_dx", "pix_dx", "dot_dx", "mid_dx", "papers_along", "papers_across",
                "conic_along", "conic_across")
        print(" ".join(f"{k:>13}" for k in keys))
        for r in (float(v) for v in args.ranges.split(",")):
            rows = run(scene_dir(data, r, args.duration), RingSettings(dot_radius=not args.no_dot_radius,
                                                                        motion_compensation=not args.no_motion))
            if not args.quiet:
                for row in rows:
                    print(" ".join(f"{row[k]:13.2f}" for k in keys))
            print("median " + " ".join(f"{np.nanmedian([row[k] for row in rows]):13.2f}" for k in keys))


if __name__ == "__main__":
    main()
