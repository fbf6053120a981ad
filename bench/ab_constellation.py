"""The constellation pipeline of another checkout against this one, alternating in one process.

Both versions' ``kernels/`` and ``pipelines/`` are imported side by side (the other checkout's
modules under their own names, bound to each other as in that checkout), so one process pinned
to one CPU with one XLA thread (as a local dask worker runs) calls the two in turn on the same
chunks: machine load shifts both alike. Per version and stage, CPU ms per window
(``time.process_time``): the pre-filter (``_plan``), the detection program (``_detect_batch``)
and the rest of ``process_chunk`` (pose, per-blob Python, padding). Every chunk's table (poses
and blobs) of the two versions is compared column by column; any difference is printed.

Run: ``python bench/ab_constellation.py FLIGHT [FLIGHT ...] --base /path/to/other/checkout
[--chunks 6] [--chunk-windows 25] [--rounds 3]``. A FLIGHT is a folder of ``evproc simulate``.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import evproc.kernels  # noqa: E402
import evproc.pipelines  # noqa: E402

PACKAGES = ("evproc.kernels", "evproc.pipelines")


def import_other(checkout: Path):
    """The other checkout's ``evproc.pipelines.constellation`` (with its own kernels), leaving this
    checkout's modules in place for every later import."""
    saved = {k: v for k, v in sys.modules.items() if k.startswith(PACKAGES)}
    paths = {name: list(sys.modules[name].__path__) for name in PACKAGES}
    # Importing a submodule also sets it as an attribute of its package: restored below too.
    attrs = {name: dict(vars(sys.modules[name])) for name in PACKAGES}
    try:
        for k in saved:
            if k not in PACKAGES:
                del sys.modules[k]
        for name in PACKAGES:
            sys.modules[name].__path__[:] = [str(checkout / name.split(".")[1])]
        import evproc.pipelines.constellation as other
        return other
    finally:
        for k in [k for k in sys.modules if k.startswith(PACKAGES)]:
            del sys.modules[k]
        sys.modules.update(saved)
        for name in PACKAGES:
            sys.modules[name].__path__[:] = paths[name]
            package = vars(sys.modules[name])
            package.clear()
            package.update(attrs[name])


@contextlib.contextmanager
def timed(module, names):
    """``module``'s functions ``names`` wrapped to add their CPU seconds (results ready) to the dict."""
    spent = {n: 0.0 for n in names}
    originals = {n: getattr(module, n) for n in names}

    def wrap(name, fn):
        def run(*args, **kwargs):
            c0 = time.process_time()
            out = jax.block_until_ready(fn(*args, **kwargs))
            spent[name] += time.process_time() - c0
            return out
        return run

    for n, fn in originals.items():
        setattr(module, n, wrap(n, fn))
    try:
        yield spent
    finally:
        for n, fn in originals.items():
            setattr(module, n, fn)


def same_table(a: dict, b: dict) -> list[str]:
    """Columns (``pose__*``, ``blob__*``) that differ between two chunk tables (NaN equals NaN)."""
    diff = []
    for col in sorted(set(a) | set(b)):
        x, y = np.asarray(a.get(col)), np.asarray(b.get(col))
        same = x.shape == y.shape and x.dtype == y.dtype and (
            np.array_equal(x, y, equal_nan=True) if x.dtype.kind in "fc" else np.array_equal(x, y))
        if not same:
            diff.append(col)
    return diff


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("flights", nargs="+", type=Path)
    ap.add_argument("--base", type=Path, required=True, help="the other checkout (its kernels/ and pipelines/)")
    ap.add_argument("--chunks", type=int, default=6, help="chunks per flight and round")
    ap.add_argument("--chunk-windows", type=int, default=25, help="windows per chunk (process_chunk call)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds; each times every chunk in both versions")
    ap.add_argument("--start-s", type=float, default=0.5, help="first chunk's start in the flight, s")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, [sorted(os.sched_getaffinity(0))[0]])
    from evproc.cluster.workers import limit_heap_growth

    limit_heap_growth()
    import evproc.pipelines.constellation as new
    old = import_other(args.base.resolve())
    assert old is not new and old.__file__ != new.__file__, (old.__file__, new.__file__)
    from evproc.calib import load_camchain
    from evproc.pipelines.settings import ConstellationSettings
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    print(f"load average at start: {os.getloadavg()[0]:.1f}; base {old.__file__}; new {new.__file__}")
    for folder in args.flights:
        store = open_store(folder / "recording.zarr")
        camera = next(iter(load_camchain(folder / "camchain.yaml").values()))[0]
        marker = load_marker(folder / "marker.yaml")
        s = ConstellationSettings()
        versions = {"base": (old, old.model_from_marker(camera, marker)),
                    "new": (new, new.model_from_marker(camera, marker))}
        window_us, step_us = new.window_us_step(s)
        span_us = args.chunk_windows * step_us
        t_start = int(args.start_s * 1e6) // step_us * step_us
        starts = [t_start + k * span_us for k in range(args.chunks)]
        chunks = [(t0, store.read_window(t0, t0 + span_us + window_us - step_us)) for t0 in starts]
        spent = {v: {"prefilter": [], "detection program": [], "rest of process_chunk": [], "process_chunk": []}
                 for v in versions}
        diffs = set()
        for r in range(args.rounds + 1):  # round 0 compiles every layout
            order = list(versions) if r % 2 else list(versions)[::-1]
            for t0, ev in chunks:
                tables = {}
                for v in order:
                    mod, model = versions[v]
                    with timed(mod, ("_plan", "_detect_batch")) as inner:
                        c0 = time.process_time()
                        tables[v] = mod.process_chunk(ev, t0_us=t0, n_windows=args.chunk_windows, settings=s,
                                                      model=model)
                        whole = time.process_time() - c0
                    if r:
                        rows = spent[v]
                        rows["prefilter"].append(inner["_plan"] / args.chunk_windows)
                        rows["detection program"].append(inner["_detect_batch"] / args.chunk_windows)
                        rows["rest of process_chunk"].append((whole - inner["_plan"] - inner["_detect_batch"])
                                                             / args.chunk_windows)
                        rows["process_chunk"].append(whole / args.chunk_windows)
                diffs.update(same_table(tables["base"], tables["new"]))
        n_ev = np.mean([len(ev) for _, ev in chunks]) / args.chunk_windows
        print(f"\n### {folder.name}: {args.chunks} chunks x {args.chunk_windows} windows x {args.rounds} rounds, "
              f"{n_ev / 1e3:.0f} k events per window; load at end {os.getloadavg()[0]:.1f}")
        print("| stage (CPU ms per window) | base mean | new mean | base median | new median | "
              "median of pairwise new - base |")
        print("|---|---|---|---|---|---|")
        for stage in spent["base"]:
            b, n = (1e3 * np.asarray(spent[v][stage]) for v in ("base", "new"))
            print(f"| {stage} | {b.mean():.2f} | {n.mean():.2f} | {np.median(b):.2f} | {np.median(n):.2f} | "
                  f"{np.median(n - b):+.2f} |")
        print("tables identical (poses and blobs, every column)" if not diffs
              else f"TABLES DIFFER in: {', '.join(sorted(diffs))}")


if __name__ == "__main__":
    main()
