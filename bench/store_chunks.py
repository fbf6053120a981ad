"""Measure store chunk size and sharding: write rate, size, file count, window-read latency.

Writes the same LED-like events (bench/store_layout.py's generator) with each layout and prints
the numbers relative to the default layout (StoreSettings()) measured in the same run. Rates are
given per wall second and per CPU second (process time of all threads): on a shared machine the
CPU-second figure is the stable one.
Usage: python bench/store_chunks.py [--events N] [--reads K]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from store_layout import led_like_events  # noqa: E402

from evproc.events import Events  # noqa: E402
from evproc.store import StoreSettings, StoreWriter, open_store  # noqa: E402


def measure(root: Path, events: Events, settings: StoreSettings, reads: int) -> dict:
    path = root / f"c{settings.chunk_events}_s{settings.shard_chunks}.zarr"
    t0, c0 = time.perf_counter(), time.process_time()
    with StoreWriter.create(path, width=1280, height=720, source_name="bench", source_format="synthetic",
                            settings=settings) as w:
        step = 1 << 20  # a reader hands over ~1 M events per chunk
        for i in range(0, len(events), step):
            w.append(events.slice(i, i + step))
    write_s, write_cpu = time.perf_counter() - t0, time.process_time() - c0
    files = sum(1 for p in path.rglob("*") if p.is_file())
    size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    store = open_store(path)
    rng = np.random.default_rng(0)
    starts = rng.integers(store.t_first_us, store.t_last_us - 10_000, reads)
    t0 = time.perf_counter()
    for s in starts:
        store.read_window(int(s), int(s) + 1000)
    window_ms = (time.perf_counter() - t0) / reads * 1e3
    t0, c0 = time.perf_counter(), time.process_time()
    n = sum(len(win.events) for win in store.iter_windows(10_000, halo_us=1000))
    scan_s, scan_cpu = time.perf_counter() - t0, time.process_time() - c0
    shutil.rmtree(path)
    return {"write": len(events) / write_s / 1e6, "write_cpu": len(events) / write_cpu / 1e6,
            "B/ev": size / len(events), "files": files, "window_ms": window_ms,
            "scan": n / scan_s / 1e6, "scan_cpu": n / scan_cpu / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=16 * 2**20, help="events written per layout")
    ap.add_argument("--reads", type=int, default=30, help="random 1 ms window reads per layout")
    args = ap.parse_args()
    ev = led_like_events(np.random.default_rng(1), args.events, 17e6)
    events = Events.from_arrays(ev["t"], ev["x"], ev["y"], ev["p"])
    layouts = [StoreSettings(), StoreSettings(cname="zstd", clevel=1), StoreSettings(chunk_events=2**18), StoreSettings(chunk_events=2**20),
               StoreSettings(chunk_events=2**22), StoreSettings(chunk_events=2**18, shard_chunks=8)]
    with tempfile.TemporaryDirectory() as tmp:
        ref = None
        for s in layouts:
            r = measure(Path(tmp), events, s, args.reads)
            ref = ref or r
            print(f"{s.cname}{s.clevel} chunk {s.chunk_events:>8d} shard x{s.shard_chunks}: write {r['write']:6.1f} Mev/s wall, "
                  f"{r['write_cpu']:6.1f} per CPU-s ({r['write_cpu'] / ref['write_cpu']:.2f}x default)  "
                  f"{r['B/ev']:.3f} B/event  {r['files']:4d} files  "
                  f"1 ms window {r['window_ms']:7.2f} ms ({r['window_ms'] / ref['window_ms']:.2f}x)  "
                  f"scan {r['scan']:6.1f} Mev/s wall, {r['scan_cpu']:6.1f} per CPU-s "
                  f"({r['scan_cpu'] / ref['scan_cpu']:.2f}x)")


if __name__ == "__main__":
    main()
