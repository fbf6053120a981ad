"""The detection program (``constellation._detect_batch``) of another checkout against this one's,
alternating call by call in one process pinned to one CPU with one XLA thread, on the same padded
windows (this checkout's pre-filter and buckets); every output array compared.

Run: ``python bench/ab_detection.py FLIGHT --base /path/to/other/checkout [--windows 20] [--rounds 4]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab_constellation import import_other  # noqa: E402

jax.config.update("jax_enable_x64", True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("flight", type=Path)
    ap.add_argument("--base", type=Path, required=True, help="the other checkout (its kernels/ and pipelines/)")
    ap.add_argument("--windows", type=int, default=20, help="20 ms windows")
    ap.add_argument("--rounds", type=int, default=4, help="timed calls per window and version")
    ap.add_argument("--start-s", type=float, default=0.6, help="first window's start, s")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, [sorted(os.sched_getaffinity(0))[0]])
    import evproc.pipelines.constellation as new
    old = import_other(args.base.resolve())
    from evproc.calib import load_camchain
    from evproc.kernels._static import bucket_size, pad_events
    from evproc.pipelines.settings import ConstellationSettings
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    store = open_store(args.flight / "recording.zarr")
    camera = next(iter(load_camchain(args.flight / "camchain.yaml").values()))[0]
    marker = load_marker(args.flight / "marker.yaml")
    s = ConstellationSettings()
    mods = {"base": old, "new": new}
    models = {k: m.model_from_marker(camera, marker) for k, m in mods.items()}
    batches = []
    for k in range(args.windows):
        t0 = int(args.start_s * 1e6) + k * 20_000
        kept, cap = new._plan(store.read_window(t0, t0 + 20_000), s, camera.width, camera.height, True)
        chunk = pad_events(kept.t - t0, kept.x, kept.y, kept.p, size=bucket_size(len(kept), min_size=s.min_bucket_events))
        batches.append((jax.tree.map(lambda a: np.asarray(a)[None], chunk), cap))
    spent = {"base": [], "new": []}
    for r in range(args.rounds + 1):  # round 0 compiles
        for batch, cap in batches:
            outs = {}
            for v in ("base", "new") if r % 2 else ("new", "base"):
                m = mods[v]
                st = m._stages(s, models[v], cap)
                c0 = time.process_time()
                outs[v] = jax.device_get(m._detect_batch(batch, jnp.asarray(models[v].led_freqs_hz), st=st))
                if r:
                    spent[v].append(time.process_time() - c0)
            for key, a in outs["base"].items():
                if not np.array_equal(a, outs["new"][key], equal_nan=a.dtype.kind == "f"):
                    raise SystemExit(f"{args.flight.name}: output {key} differs")
    b, n = (1e3 * np.asarray(spent[v]) for v in ("base", "new"))
    print(f"{args.flight.name}: detection program CPU ms per window, base {b.mean():.3f} (median {np.median(b):.3f}), "
          f"new {n.mean():.3f} (median {np.median(n):.3f}); median of pairwise new - base {np.median(n - b):+.3f} "
          f"(n = {len(b)}); every output identical; load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
