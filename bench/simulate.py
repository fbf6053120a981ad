"""Simulator throughput: the numba LED event kernel against a numpy reference, and a whole run.

1. Kernel: the edges of a default ``uvdar`` flight (``--duration`` s) through
   ``evproc.sim.events.edges_to_events`` and through a vectorized numpy implementation of the same
   model (jitter off in both, outputs compared for equality) -> ratio.
2. End to end: ``simulate`` of the scene (store, and EVT 3.0 with ``--raw``) -> M events/s
   generated per wall second and per CPU second; ``--rate-scale`` raises the noise rate (the
   thesis's ~17 M ev/s EVK4 flights need ``--rate-scale 35``).

Usage: python bench/simulate.py [--duration S] [--rate-scale X] [--raw] [--scene uvdar]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time

import numpy as np

from evproc.sim.events import SensorSettings, edge_keys, edges_to_events
from evproc.sim.optics import emitters_from_marker, led_images
from evproc.sim.run import _edges, camera_sims, simulate
from evproc.sim.scenes import make_scene
from evproc.sim.trajectory import Trajectory


def numpy_reference(t_edge, uv, sigma, peak, rising, t_on, t_off, thr, s: SensorSettings):
    """The events.py model (no jitter) by broadcasting every edge over its pixel window."""
    r = 8
    off = np.arange(-r, r + 1)
    cx, cy = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    xs = cx[:, None, None] + off[None, None, :]
    ys = cy[:, None, None] + off[None, :, None]
    xs, ys = np.broadcast_arrays(xs, ys)
    h, w = thr.shape
    ok = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    d2 = (xs - uv[:, 0, None, None]) ** 2 + (ys - uv[:, 1, None, None]) ** 2
    c_pix = peak[:, None, None] * np.exp(-0.5 * d2 / sigma[:, None, None] ** 2)
    ok &= c_pix >= s.min_contrast
    dl = np.log1p(c_pix)
    tau = s.tau_min_us + s.tau_bg_us / (1 + c_pix)
    ea, eb = np.exp(-t_on[:, None, None] / tau), np.exp(-t_off[:, None, None] / tau)
    x_hi = dl * (1 - ea) / (1 - ea * eb)
    x_lo = x_hi * eb
    thr_pix = thr[np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)]
    n = np.where(ok, np.minimum(np.floor((x_hi - x_lo) / thr_pix), s.max_events_per_edge), 0).astype(int)
    span = np.where(rising[:, None, None], dl - x_lo, x_hi)
    pulse = np.where(rising, t_on, t_off)[:, None, None]
    t_all = []
    prev = np.full(n.shape, -1e300)
    alive = np.ones(n.shape, bool)
    for j in range(1, s.max_events_per_edge + 1):
        frac = np.minimum(j * thr_pix / span, 1 - 1e-12)
        dt = np.minimum(np.maximum(-tau * np.log1p(-frac) + s.latency_us, prev + s.refractory_us), pulse - 1.0)
        alive &= j <= n
        prev = np.where(alive, dt, prev)
        t_all.append(np.floor(t_edge[:, None, None] + dt)[alive])
    return np.concatenate(t_all)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="uvdar", choices=("uvdar", "ring", "stereo"))
    ap.add_argument("--duration", type=float, default=1.0, help="recording length, s")
    ap.add_argument("--rate-scale", type=float, default=1.0, help="noise-rate multiplier")
    ap.add_argument("--raw", action="store_true", help="also write EVT 3.0")
    args = ap.parse_args()

    scene = make_scene(args.scene, duration_s=args.duration, rate_scale=args.rate_scale)
    cam = camera_sims(scene)[0]
    sensor = dataclasses.replace(scene.sensor, jitter_frac=0.0)
    emitters = emitters_from_marker(scene.marker, scene.optics)
    e, k, rising, t_edge, t_on, t_off = _edges(emitters, 0.0, min(args.duration, 0.2) * 1e6)
    R, p = Trajectory(scene.path()).pose(t_edge * 1e-6)
    img = led_images(cam.camera, cam.R_enu_cam.T, cam.p_enu_cam, R, p, emitters, e, scene.optics)
    vis = img.peak > 0
    args_k = dict(t_edge_us=t_edge[vis], uv=img.uv[vis], sigma_px=img.sigma_px[vis], peak=img.peak[vis],
                  rising=rising[vis], t_on_us=t_on[vis], t_off_us=t_off[vis],
                  key=edge_keys(1, e[vis], k[vis], rising[vis]), thresholds=cam.thresholds, settings=sensor)
    edges_to_events(**args_k)  # compile / load the cache
    t0 = time.perf_counter()
    got = edges_to_events(**args_k)
    t_numba = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = numpy_reference(t_edge[vis], img.uv[vis], img.sigma_px[vis], img.peak[vis], rising[vis], t_on[vis],
                          t_off[vis], cam.thresholds, sensor)
    t_numpy = time.perf_counter() - t0
    same = np.array_equal(np.sort(got[0]), np.sort(ref.astype(np.int64)))
    n = got[0].size
    print(f"kernel: {vis.sum()} edges -> {n} events; numba {n / t_numba / 1e6:.1f} M ev/s, "
          f"numpy {ref.size / t_numpy / 1e6:.2f} M ev/s, ratio {t_numpy / t_numba:.1f}x, identical={same}")

    with tempfile.TemporaryDirectory() as tmp:
        c0, w0 = time.process_time(), time.perf_counter()
        res = simulate(scene, tmp, raw=args.raw)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    total = sum(res.n_events)
    print(f"simulate {args.scene} {args.duration:.1f} s: {total} events ({res.events_per_s / 1e6:.2f} M ev/s of "
          f"recording); {total / wall / 1e6:.2f} M ev/s per wall s, {total / cpu / 1e6:.2f} M ev/s per CPU s; "
          f"real-time factor {args.duration / wall:.2f}")


if __name__ == "__main__":
    main()
