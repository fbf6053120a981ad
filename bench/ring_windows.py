"""Why a ring window gives no pose: per window of a simulated ring flight, what the detector decided.

For every output window of a flight simulated by ``evproc simulate ring`` (a folder of bench/ring_e2e.py
or bench/ring.py, ``--sim``), with the ring in view (visibility.csv at the window centre), it prints
the ring's true image centre and range, the candidate whose box holds that centre (its verdict, blink
frequency from event times, events, box) and both methods' worst-axis error / range (%), or the reason
there is none:
- ``no candidate``: nothing at the ring's place passed the band-pass and clean-up;
- ``rejected: frequency`` / ``rejected: shape`` / ``undetermined``: the candidate's verdict;
- ``not chosen``: a valid ring candidate there, but the window's ring is another one, or none because its
  centre lies on a rejected candidate or vetoed pixels;
- ``refused``: the window's ring is there but the method gave no pose (the conic's cross-checks).
Then the count of each reason. Single windows, no tracker, no temporal gate (as bench/ring.py).

Usage: python bench/ring_windows.py --sim DIR [--ring 'frame_runs: true'] [--quiet]
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from evproc.calib import load_camchain
from evproc.gt.geodesy import load_camera_pose
from evproc.kernels.camera import project
from evproc.pipelines import ring as ring_pipe
from evproc.pipelines.ring_candidates import REJECTED_FREQUENCY, REJECTED_SHAPE, RING, UNDETERMINED
from evproc.pipelines.ring_pose import ring_pose
from evproc.pipelines.settings import RingSettings
from evproc.pipelines.windows import iter_window_events
from evproc.sim.marker import load_marker
from evproc.store import open_store

from ring import truth_at

VERDICT = {RING: "ring", REJECTED_FREQUENCY: "rejected: frequency", REJECTED_SHAPE: "rejected: shape",
           UNDETERMINED: "undetermined"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", type=Path, required=True, help="a simulated ring flight (truth.yaml, recording.zarr)")
    ap.add_argument("--ring", default="", help="ring settings, YAML flow items (e.g. 'frame_runs: true')")
    ap.add_argument("--quiet", action="store_true", help="the reasons' counts only")
    args = ap.parse_args()
    sim = args.sim
    cam = next(iter(load_camchain(sim / "camchain.yaml").values()))[0]
    up = load_camera_pose(sim / "camera_pose.yaml").rotation_enu_cam().inv().apply([0.0, 0.0, 1.0])
    extra = yaml.safe_load("{" + args.ring + "}") if args.ring else {}
    settings = replace(RingSettings(), prior_normal_cam=tuple(float(v) for v in up), **extra)
    model = ring_pipe.model_from_marker(cam, load_marker(sim / "marker.yaml"))
    store = open_store(sim / "recording.zarr")
    ev = store.read_range(0, store.n_events)
    window_us, step_us = ring_pipe.window_us_step(settings)
    n = int((int(ev.t[-1]) - window_us) // step_us) + 1
    truth, seen = truth_at(sim, np.arange(n) * step_us + window_us // 2)
    centre_px = np.asarray(project(cam, truth)[0])
    reasons = {m: Counter() for m in ("papers", "conic")}
    for k, t0, w in iter_window_events(ev, t0_us=0, n_windows=n, window_us=window_us, step_us=step_us):
        if not seen[k]:
            continue
        found = ring_pipe.find_ring(w, t0, settings, model) if len(w) else ring_pipe.WindowRing(None, [])
        cx, cy = centre_px[k]
        at = [i for i, c in enumerate(found.candidates) if c.bbox[0] - 2 <= cx <= c.bbox[2] + 2
              and c.bbox[1] - 2 <= cy <= c.bbox[3] + 2]
        rng = float(np.linalg.norm(truth[k]))
        line = f"{k:3d} range {rng:5.1f} m  ring at ({cx:6.1f}, {cy:6.1f})  "
        # The window's ring where it is there, else a valid one, else the one with most events.
        at.sort(key=lambda i: (i != found.ring_index, found.candidates[i].verdict != RING,
                               -found.candidates[i].n_events))
        if at:
            c = found.candidates[at[0]]
            line += (f"candidate {VERDICT[c.verdict]:<20} {c.freq_hz:6.1f} Hz {c.n_events:6d} ev "
                     f"box {c.bbox.tolist()}  ")
        for method in ("papers", "conic"):
            if not at:
                why = "no candidate"
            elif found.ring is None or found.ring_index not in at:
                c = found.candidates[at[0]]
                why = "not chosen" if c.verdict == RING else VERDICT[c.verdict]
            else:
                pose = ring_pose(found.ring, replace(settings, method=method), model)
                if pose is None:
                    why = "refused"
                else:
                    err = np.abs(np.array([pose["x_m"], pose["y_m"], pose["z_m"]]) - truth[k]) / rng
                    why = "wrong" if np.linalg.norm(err) > 0.25 else "pose"
                    line += f"{method} {100 * err.max():5.1f} %  "
            reasons[method][why] += 1
            if why != "pose":
                line += f"{method}: {why}  "
        if not args.quiet:
            print(line)
    for method, count in reasons.items():
        total = sum(count.values())
        print(f"{method}: {total} windows with the ring in view: " + ", ".join(
            f"{why} {m} ({100 * m / total:.0f} %)" for why, m in count.most_common()))


if __name__ == "__main__":
    main()
