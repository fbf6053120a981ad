"""Events/s through counting + band-pass + labelling + statistics on a synthetic LED chunk.

Synthetic blinking LED blobs (UVDAR-like 1-4 kHz, bursts of events per edge) on a 1280x720 sensor
with uniform background events topping the rate up to an EVK4-like ``--rate-mev-s`` (17 M ev/s).
Each case (``--cases``: chunk lengths in ms, default a 40 ms chunk of ~0.7 M events and a 220 ms
chunk of ~3.8 M events) times the JAX stage (one jitted call) against a numpy/scipy reference
measured in the same run (np.bincount per window, the same band, scipy.ndimage.label,
scipy.ndimage statistics) and compares the components found. For the first case each kernel is
then timed alone (wall and process CPU time: CPU time is steadier on a shared machine), and
labelling per dense frame is timed against scipy.ndimage.label. Both sides are warmed by one
call and timed best of ``--repeat``; a ratio is printed only when the outputs agree, otherwise
the script says what differs and exits with status 1.
Run: ``python bench/kernels.py [--cases 40,220] [--rate-mev-s 17]``; JAX_PLATFORMS=cuda runs the
JAX side on a GPU (see bench/gpu.sh).
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.ndimage as ndi

from evproc.kernels._static import pad_events
from evproc.kernels.bandpass import BandpassSettings, band_pass
from evproc.kernels.components import LabelSettings, compact_pixels, component_stats, label_mask, label_pixels
from evproc.kernels.counting import CountSettings, count_windows


def synthetic_chunk(rng, *, width, height, duration_us, n_leds, radius_px, rate_mev_s, fire_prob, burst):
    """Time-sorted (t, x, y, p) of blinking disks plus uniform background filling the total event
    rate up to ``rate_mev_s`` (at least the LEDs' own events); int64 us / int32 px."""
    freqs = np.array([4000.0, 2000.0, 1333.3, 1000.0])
    parts = []
    for k in range(n_leds):
        cx, cy = rng.uniform(radius_px + 2, width - radius_px - 2), rng.uniform(radius_px + 2, height - radius_px - 2)
        yy, xx = np.mgrid[-radius_px:radius_px + 1, -radius_px:radius_px + 1]
        disk = xx**2 + yy**2 <= radius_px**2
        px, py = (xx[disk] + int(cx)), (yy[disk] + int(cy))
        period = 1e6 / freqs[k % freqs.size]
        edges = rng.uniform(0, period) + np.arange(0, duration_us / period) * period
        edge_t = np.concatenate([edges, edges + period / 2])
        edge_p = np.concatenate([np.ones(edges.size), np.zeros(edges.size)]).astype(np.int32)
        # Every (edge, pixel, burst slot) fires with fire_prob: Lambertian falloff is not modelled.
        e, q, _ = np.meshgrid(np.arange(edge_t.size), np.arange(px.size), np.arange(burst), indexing="ij")
        fire = rng.random(e.shape) < fire_prob
        e, q = e[fire], q[fire]
        t = edge_t[e] + rng.exponential(min(30.0, period / 8), e.size)
        parts.append((t, px[q], py[q], edge_p[e]))
    n_led = sum(part[0].size for part in parts)
    n_noise = max(0, int(rate_mev_s * duration_us) - n_led)
    parts.append((rng.uniform(0, duration_us, n_noise), rng.integers(0, width, n_noise),
                  rng.integers(0, height, n_noise), rng.integers(0, 2, n_noise)))
    t, x, y, p = (np.concatenate([part[i] for part in parts]) for i in range(4))
    keep = (t >= 0) & (t < duration_us)
    order = np.argsort(t[keep], kind="stable")
    return (t[keep][order].astype(np.int64), x[keep][order].astype(np.int32), y[keep][order].astype(np.int32),
            p[keep][order].astype(np.int32))


def best_of(fn, repeat):
    """Best wall time of ``repeat`` calls of a numpy/scipy reference, s, after one warm-up call:
    the same rule as ``timed`` applies to ours, so a ratio compares warm best with warm best."""
    out = fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def disagree(what: str) -> None:
    """Outputs differ: no speed-up is meaningful. Say so and stop with a non-zero exit."""
    print(f"\nbench/kernels.py: FAIL: {what}; no ratio printed", file=sys.stderr)
    sys.exit(1)


def timed(fn, repeat):
    """Best wall time of ``repeat`` calls, s, after one warm-up (compilation) call."""
    out = jax.block_until_ready(fn())
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best, out


def blob_weights(both, src):
    """(W, P) counts gathered at (W, L) ``compact_pixels`` sources (P = padding -> 0), without
    concatenating a zero column (a copy of the whole count table)."""
    P = both.shape[-1]
    return jnp.where(src < P, jnp.take_along_axis(both, jnp.minimum(src, P - 1), axis=1), 0)


def timed_cpu(fn, repeat):
    """Best process CPU time of ``repeat`` calls, s (all threads; steadier than wall time on a shared machine)."""
    jax.block_until_ready(fn())
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        jax.block_until_ready(fn())
        best = min(best, time.process_time() - t0)
    return best


def breakdown(chunk, cs: CountSettings, bp: BandpassSettings, ls: LabelSettings, label_px: int, repeat: int):
    """Each kernel of the stage jitted and timed on its own: ``[(name, wall s, cpu s)]``."""
    n_pix = cs.width * cs.height
    count = jax.jit(lambda c: count_windows(c, cs).both)
    counts = count_windows(chunk, cs)
    band = jax.jit(lambda both: band_pass(both, cs.window_us, bp))
    mask = band(counts.both)
    compact = jax.jit(lambda pid, m: compact_pixels(jnp.broadcast_to(pid, m.shape), m, label_px, n_pix))
    ids, src, _ = compact(counts.pixel_ids, mask)
    label = jax.jit(lambda i: label_pixels(i, i < n_pix, cs.width, cs.height, ls).labels)
    labels = label(ids)

    @jax.jit
    def stats(i, lab, s, both):
        weights = blob_weights(both, s)
        return component_stats(i, lab, weights, cs.width, cs.height, ls.max_components)

    steps = [("count_windows (both)", lambda: count(chunk)), ("band_pass", lambda: band(counts.both)),
             ("compact_pixels", lambda: compact(counts.pixel_ids, mask)), ("label_pixels", lambda: label(ids)),
             ("component_stats", lambda: stats(ids, labels, src, counts.both))]
    return [(name, timed(fn, repeat)[0], timed_cpu(fn, repeat)) for name, fn in steps]


def make_stage(cs: CountSettings, bp: BandpassSettings, ls: LabelSettings, label_px: int):
    @jax.jit
    def stage(chunk):
        counts = count_windows(chunk, cs)
        mask = band_pass(counts.both, cs.window_us, bp)
        ids, src, too_many = compact_pixels(jnp.broadcast_to(counts.pixel_ids, mask.shape), mask, label_px,
                                            cs.width * cs.height)
        res = label_pixels(ids, ids < cs.width * cs.height, cs.width, cs.height, ls)
        weights = blob_weights(counts.both, src)
        stats = component_stats(ids, res.labels, weights, cs.width, cs.height, ls.max_components)
        return stats, res.n_components, counts.overflow | too_many.any() | res.overflow.any()

    return stage


def reference(t, x, y, cs: CountSettings, bp: BandpassSettings):
    """numpy/scipy: per-window bincount, band, 8-connected label, area / event sum / centroid / bbox."""
    n_comp, areas, masks = [], [], []
    pix = y.astype(np.int64) * cs.width + x
    lo, hi = (2 * f * cs.window_us * 1e-6 for f in (bp.f_lo_hz, bp.f_hi_hz))
    for k in range(cs.n_windows):
        i0, i1 = np.searchsorted(t, [k * cs.step_us, k * cs.step_us + cs.window_us])
        counts = np.bincount(pix[i0:i1], minlength=cs.width * cs.height).reshape(cs.height, cs.width)
        mask = (counts > 0) & (counts >= lo) & (counts <= hi)
        lab, n = ndi.label(mask, structure=np.ones((3, 3)))
        index = np.arange(1, n + 1)
        area = ndi.sum_labels(np.ones_like(counts), lab, index)
        ndi.sum_labels(counts, lab, index)
        ndi.center_of_mass(mask, lab, index)
        ndi.find_objects(lab)
        n_comp.append(n)
        areas.append(np.sort(area.astype(np.int64)))
        masks.append(mask)
    return n_comp, areas, np.stack(masks)


def run_case(a, rng, duration_ms: float, detail: bool) -> None:
    """One chunk: the stage against the reference; with ``detail`` the per-kernel and labelling tables."""
    window_us = int(a.window_ms * 1000)
    duration_us = int(duration_ms * 1000)
    t, x, y, p = synthetic_chunk(rng, width=a.width, height=a.height, duration_us=duration_us, n_leds=a.leds,
                                 radius_px=a.radius_px, rate_mev_s=a.rate_mev_s, fire_prob=a.fire_prob,
                                 burst=a.burst)
    n = t.size
    # Capacity: the next power of two above the chunk's active pixels (background events make
    # most of the sensor active at EVK4 rates), unless given.
    n_active = np.unique(y.astype(np.int64) * a.width + x).size
    max_pixels = a.max_pixels or 1 << max(n_active - 1, 1).bit_length()
    cs = CountSettings(a.width, a.height, window_us=window_us, step_us=window_us,
                       n_windows=max(1, duration_us // window_us), max_pixels=max_pixels)
    bp = BandpassSettings(f_lo_hz=500.0, f_hi_hz=6000.0)
    ls = LabelSettings(connectivity=8, max_components=64)
    chunk = jax.device_put(pad_events(t, x, y, p))
    stage = make_stage(cs, bp, ls, a.label_pixels)

    print(f"\n{duration_ms:g} ms chunk: events {n:,} ({n / duration_us:.1f} M ev/s), padded {chunk.size:,}, "
          f"sensor {a.width}x{a.height}, windows {cs.n_windows} x {window_us} us, active pixels {n_active:,} "
          f"(capacity {max_pixels:,})")
    t_jax, (stats, n_comp, overflow) = timed(lambda: stage(chunk), a.repeat)
    cpu_stage = timed_cpu(lambda: stage(chunk), a.repeat)
    t_ref, (ref_n, ref_areas, masks) = best_of(lambda: reference(t, x, y, cs, bp), a.repeat)
    n_comp = np.asarray(n_comp)
    area = np.asarray(stats.area_px)
    agree = all(int(n_comp[k]) == ref_n[k] and np.array_equal(np.sort(area[k][area[k] > 0]), ref_areas[k])
                for k in range(cs.n_windows))
    if not agree or bool(overflow):
        disagree(f"stage components {n_comp.tolist()} vs scipy {list(ref_n)} (overflow {bool(overflow)})")
    print(f"{'stage':<34}{'jax s':>10}{'jax cpu s':>10}{'ref s':>10}{'jax Mev/s':>12}{'ref Mev/s':>12}"
          f"{'speed-up':>10}")
    print(f"{'count+bandpass+label+stats':<34}{t_jax:>10.4f}{cpu_stage:>10.4f}{t_ref:>10.4f}{n / t_jax / 1e6:>12.1f}"
          f"{n / t_ref / 1e6:>12.1f}{t_ref / t_jax:>10.2f}")
    print(f"components per window {n_comp.tolist()}: equal to scipy's, areas too")
    if not detail:
        return
    print(f"{'per kernel, jitted alone':<34}{'wall ms':>10}{'cpu ms':>10}{'% stage cpu':>12}")
    for name, wall, cpu in breakdown(chunk, cs, bp, ls, a.label_pixels, a.repeat):
        print(f"  {name:<32}{wall * 1e3:>10.2f}{cpu * 1e3:>10.2f}{100 * cpu / cpu_stage:>12.0f}")
    print(f"  {'whole stage (one jit)':<32}{t_jax * 1e3:>10.2f}{cpu_stage * 1e3:>10.2f}{100:>12.0f}")

    # Labelling per dense frame (the band-passed masks) against scipy.ndimage.label.
    dense = jnp.asarray(masks)
    cap = int(max(64, masks.reshape(cs.n_windows, -1).sum(1).max()))
    cap = 1 << (cap - 1).bit_length()
    t_lab, (labels, res) = timed(lambda: label_mask(dense, ls, max_pixels=cap), a.repeat)
    eight = np.ones((3, 3))
    t_sci, ref_labels = best_of(lambda: [ndi.label(m, structure=eight)[0] for m in masks], a.repeat)
    if not all(np.array_equal(np.asarray(labels[k]), ref_labels[k]) for k in range(cs.n_windows)):
        disagree("label_mask's dense labels differ from scipy.ndimage.label's")
    per = 1e3 / cs.n_windows
    print(f"{'label per frame (dense in/out)':<34}{t_lab * per:>9.3f}m{t_sci * per:>9.3f}m"
          f"{'':>24}{t_sci / t_lab:>10.2f}   labels identical")
    ids = jnp.asarray(np.flatnonzero(masks[0]).astype(np.int32))
    sparse_ids = jnp.full(cap, a.width * a.height, jnp.int32).at[: ids.size].set(ids)
    t_sp, sp = timed(lambda: label_pixels(sparse_ids, sparse_ids < a.width * a.height, a.width, a.height, ls),
                     a.repeat)
    t_sci0, ref0 = best_of(lambda: ndi.label(masks[0], structure=eight)[0], a.repeat)
    if not np.array_equal(np.asarray(sp.labels)[: ids.size], ref0.ravel()[np.asarray(ids)]):
        disagree("label_pixels' labels of the first frame differ from scipy.ndimage.label's")
    print(f"{'label first frame (sparse ids)':<34}{t_sp * 1e3:>9.3f}m{t_sci0 * 1e3:>9.3f}m"
          f"{'':>24}{t_sci0 / t_sp:>10.2f}   labels identical")
    print("(m = milliseconds per frame; speed-up = reference time / jax time, both warm, best of "
          f"{a.repeat}, same run)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--cases", default="40,220", help="chunk lengths, ms, comma-separated (first one in detail)")
    ap.add_argument("--duration-ms", type=float, help="one chunk length, ms (instead of --cases)")
    ap.add_argument("--window-ms", type=float, default=20.0, help="window and step, ms")
    ap.add_argument("--rate-mev-s", type=float, default=17.0, help="total event rate, M ev/s (EVK4-like)")
    ap.add_argument("--leds", type=int, default=8)
    ap.add_argument("--radius-px", type=int, default=6)
    ap.add_argument("--fire-prob", type=float, default=0.25)
    ap.add_argument("--burst", type=int, default=2)
    ap.add_argument("--max-pixels", type=int, default=0, help="active-pixel capacity per chunk (0: fit the chunk)")
    ap.add_argument("--label-pixels", type=int, default=2048, help="band-passed pixel capacity per window")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    print(f"device {jax.devices()[0].platform}:{jax.devices()[0].device_kind}")
    cases = [a.duration_ms] if a.duration_ms else [float(c) for c in a.cases.split(",")]
    for i, duration_ms in enumerate(cases):
        run_case(a, rng, duration_ms, detail=i == 0)


if __name__ == "__main__":
    main()
