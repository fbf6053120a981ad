"""Per-window CPU of the LED-constellation pipeline by stage, noise-dense against LED-dense (issue 18).

Two simulated cases, each a short flight simulated once into ``--work`` (reused when present):
- ``noise``: the uvdar scene at ``--rate-scale 35`` (EVK4-like 18-19 M events/s, ~87 % of them
  background noise that the exact pre-filter drops), as in bench/scale.py's thesis-sized flight;
- ``led``: the ``octo`` scene (8 LED groups, 800-4000 Hz) at ``--led-range-m`` (default 8 m: ~4 M
  events/s, ~90 % of them LED events that every stage must process).

For ``--windows`` 20 ms windows of each case, in one process pinned to one CPU with one XLA
thread (as a local dask worker runs), each stage's CPU time (``time.process_time``) is measured on
its own, in the order the pipeline runs them: the store read, the pre-filter (``_plan``), each
detection kernel compiled alone on the window's layout, and the pose step; then ``process_chunk``
as a whole on the same windows (the figure that counts; the stages alone do not add up to it
exactly, since the detection program fuses across kernel boundaries), with the pre-filter and the
detection program timed again inside it, so that "pose + Python" is what that call spent besides
them. The real-time line is the
window step: one core keeps up when a window costs less CPU than its step; ``evproc run`` with
two workers on two cores needs under two steps per window (less the client's ~2 %).

Run: ``python bench/pipeline.py [--cases noise,led] [--windows 40] [--work /tmp/evproc-bench-pipeline]``.
"""

from __future__ import annotations

import os

# One XLA thread and one CPU, as cluster.workers gives each local worker (before jax is imported).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from evproc.kernels._static import bucket_size, pad_events  # noqa: E402
from evproc.kernels.components import component_stats, label_pixels  # noqa: E402
from evproc.kernels.counting import count_windows_slots  # noqa: E402
from evproc.kernels.frequency import pixel_frequency  # noqa: E402
from evproc.pipelines import constellation as pipe  # noqa: E402
from evproc.pipelines.settings import ConstellationSettings  # noqa: E402

CASES = {"noise": ("uvdar", {"rate_scale": 35.0}), "led": ("octo", {})}


def simulate_case(name: str, work: Path, duration_s: float, led_range_m: float) -> Path:
    """The case's recording folder (simulated once; kept for later runs)."""
    from evproc.sim.run import simulate
    from evproc.sim.scenes import make_scene

    scene_name, over = CASES[name]
    if name == "led":
        over = {**over, "range_m": led_range_m}
    folder = work / (f"{name}-{duration_s:g}s" + (f"-{led_range_m:g}m" if name == "led" else ""))
    if not (folder / "recording.zarr" / "zarr.json").exists():
        simulate(make_scene(scene_name, duration_s=duration_s, **over), folder, overwrite=True)
    return folder


CLOCK = time.process_time
"""CPU time of this process (default; on a GPU, --clock wall times the device work too)."""


def cpu(fn):
    """(result, seconds of ``CLOCK``) of ``fn()``, device work included."""
    c0 = CLOCK()
    out = jax.block_until_ready(fn())
    return out, CLOCK() - c0


_BLOB_STAGE = jax.jit(pipe._blob_frequencies, static_argnames=("st",))


def stage_times(ev, t0, s: ConstellationSettings, model) -> dict[str, float]:
    """CPU seconds of each detection stage of one window, each kernel called on its own as the
    detection program calls it."""
    cam = model.camera
    times = {}
    (kept, cap), times["prefilter"] = cpu(lambda: pipe._plan(ev, s, cam.width, cam.height, True))
    if not len(kept):
        return times
    st = pipe._stages(s, model, cap)
    size = bucket_size(len(kept), min_size=s.min_bucket_events)
    chunk = pad_events(kept.t - t0, kept.x, kept.y, kept.p, size=size)
    led_f = jnp.asarray(model.led_freqs_hz)
    P, M = st.count.max_pixels, st.label.max_components
    (counts, slot), times["count_windows_slots"] = cpu(lambda: count_windows_slots(chunk, st.count))
    (pix_f, _), times["pixel_frequency (cells)"] = cpu(lambda: pixel_frequency(
        chunk, slot, st.interval, max_pixels=P, span_us=st.count.span_us, cell_us=st.cell_us))
    near = jnp.abs(pix_f[..., None] - led_f) <= st.band_tolerance * led_f
    keep = counts.valid & jnp.any(near, axis=-1)
    lab, times["label_pixels"] = cpu(lambda: label_pixels(counts.pixel_ids[None], keep[None], cam.width, cam.height,
                                                          st.label))
    _, times["component_stats"] = cpu(lambda: component_stats(counts.pixel_ids[None], lab.labels, counts.both,
                                                              cam.width, cam.height, M, jnp.float64))
    seg = jnp.where(slot < P, lab.labels[0][jnp.minimum(slot, P - 1)], 0)
    _, times["tone bank + blob spectrum (1 us signal)"] = cpu(lambda: _BLOB_STAGE(chunk, seg, led_f, st=st))
    batch = jax.tree.map(lambda a: a[None], chunk)
    _, times["detection program"] = cpu(lambda: pipe._detect_batch(batch, led_f, st=st))
    return times


@contextlib.contextmanager
def _timed(module, names: tuple[str, ...]):
    """Replace ``module``'s functions ``names`` by wrappers that add their ``CLOCK`` seconds (device
    work included) to the yielded dict, by name; restored on exit."""
    spent: dict[str, float] = {}
    originals = {n: getattr(module, n) for n in names}

    def wrap(name, fn):
        def timed(*args, **kwargs):
            out, sec = cpu(lambda: fn(*args, **kwargs))
            spent[name] = spent.get(name, 0.0) + sec
            return out
        return timed

    for n, fn in originals.items():
        setattr(module, n, wrap(n, fn))
    try:
        yield spent
    finally:
        for n, fn in originals.items():
            setattr(module, n, fn)


def run_case(name: str, folder: Path, n_windows: int, skip_windows: int) -> dict:
    from evproc.calib import load_camchain
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    store = open_store(folder / "recording.zarr")
    camera = next(iter(load_camchain(folder / "camchain.yaml").values()))[0]
    model = pipe.model_from_marker(camera, load_marker(folder / "marker.yaml"))
    s = ConstellationSettings()
    pipe.validate(s, model)
    window_us, step_us = pipe.window_us_step(s)
    t_start = (store.t_first_us // step_us + skip_windows) * step_us
    starts = [t_start + k * step_us for k in range(n_windows)]
    rows: dict[str, list[float]] = {}
    n_ev, n_kept = [], []
    # A task reads its whole chunk at once: the read's cost per window is that of one span read,
    # in a process past its first read (which pays the first touch of its buffers once), the
    # previous span freed as a task's is: the median of three.
    store.read_window(starts[0], starts[-1] + window_us)
    t_span = float(np.median([cpu(lambda: store.read_window(starts[0], starts[-1] + window_us))[1]
                              for _ in range(3)]))
    for warm in (True, False):  # the first pass compiles every layout the windows need
        for t0 in starts:
            ev = store.read_window(t0, t0 + window_us)
            times = {"store read (chunk read / windows)": t_span / n_windows, **stage_times(ev, t0, s, model)}
            if warm:
                continue
            n_ev.append(len(ev))
            n_kept.append(len(pipe._plan(ev, s, camera.width, camera.height, True)[0]))
            for k, v in times.items():
                rows.setdefault(k, []).append(v)
    whole, inside = [], []
    with _timed(pipe, ("_plan", "_detect_batch")) as spent:
        for warm in (True, False):
            for t0 in starts:
                ev = store.read_window(t0, t0 + window_us)
                spent.clear()
                table, c = cpu(lambda: pipe.process_chunk(ev, t0_us=t0, n_windows=1, settings=s, model=model))
                if not warm:
                    whole.append(c + t_span / n_windows)
                    inside.append(c - sum(spent.values()))
    # Timed inside the same process_chunk call (not as the stages above minus the whole): the rest
    # of the window's CPU is the pose, the per-blob Python and the padding and transfers.
    rows["pose + Python (process_chunk - its prefilter and detection calls)"] = inside
    return {"name": name, "folder": folder, "rows": rows, "whole": whole, "n_ev": n_ev, "n_kept": n_kept,
            "step_us": step_us}


def report(res: dict) -> None:
    step_ms = res["step_us"] / 1e3
    ev = np.mean(res["n_ev"])
    whole_ms = 1e3 * np.mean(res["whole"])
    print(f"\n### {res['name']}: {res['folder'].name}, {len(res['whole'])} windows, "
          f"{ev / 1e3:.0f} k events per 20 ms window ({ev / step_ms / 1e3:.2f} M ev/s), "
          f"{np.mean(res['n_kept']) / 1e3:.0f} k after the pre-filter")
    print(f"| stage | {'CPU' if CLOCK is time.process_time else 'wall'} ms per window (mean) | median | max |")
    print("|---|---|---|---|")
    for k, v in res["rows"].items():
        v = 1e3 * np.asarray(v)
        print(f"| {k} | {v.mean():.2f} | {np.median(v):.2f} | {v.max():.2f} |")
    print(f"| **store read + process_chunk** | **{whole_ms:.2f}** | {1e3 * np.median(res['whole']):.2f} | "
          f"{1e3 * np.max(res['whole']):.2f} |")
    print(f"real-time line: {step_ms:.0f} ms of CPU per window on one core, {2 * step_ms:.0f} ms on two; "
          f"one core runs at {step_ms / whole_ms:.2f}x real time ({ev / whole_ms / 1e3:.2f} M ev per CPU-s), "
          f"two workers at up to {2 * step_ms / whole_ms:.2f}x before start-up and client costs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="noise,led", help="comma-separated: noise, led")
    ap.add_argument("--windows", type=int, default=40, help="20 ms windows timed per case")
    ap.add_argument("--skip-windows", type=int, default=5, help="windows skipped at the flight start")
    ap.add_argument("--duration-s", type=float, default=1.2, help="simulated flight length, s")
    ap.add_argument("--led-range-m", type=float, default=8.0, help="distance of the octocopter, m")
    ap.add_argument("--work", type=Path, default=Path("/tmp/evproc-bench-pipeline"), help="simulated flights")
    ap.add_argument("--no-pin", action="store_true", help="do not pin this process to one CPU")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu", help="process CPU time or wall time")
    args = ap.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, [sorted(os.sched_getaffinity(0))[0]])
    args.work.mkdir(parents=True, exist_ok=True)
    from evproc.cluster.workers import enable_jax_cache, limit_heap_growth

    enable_jax_cache()
    limit_heap_growth()  # the malloc thresholds a dask worker runs with
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            ap.error(f"unknown case {c!r}; choose from {', '.join(CASES)}")
    folders = {c: simulate_case(c, args.work, args.duration_s, args.led_range_m) for c in cases}
    print(f"load average at start: {os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.default_backend()}")
    for c in cases:
        report(run_case(c, folders[c], args.windows, args.skip_windows))


if __name__ == "__main__":
    main()
