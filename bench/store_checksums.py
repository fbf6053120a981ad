"""What the store's crc32c checksums and read checks cost: ingest and read, before against after.

Ingest: ``evproc.ingest.ingest`` of one EVT 3.0 file of LED-like events, in this process, writing
the layout before checksums (``StoreSettings(checksums=False)``) and the checksummed one, in
alternating order. Read: the reader as it was before checksums (``evproc/store/reader.py`` of
``--before``, loaded from git) on the old layout against today's reader (crc32c and value checks)
on the checksummed store, and today's reader on the old layout (value checks only): a scan of
every 10 ms window with 1 ms halos (``iter_windows``, how a whole-store pass reads) and random
20 ms ``read_window`` calls (how a chunk task reads), alternating too. All figures are CPU
seconds of the whole process (all threads): the stable figure on a shared machine; the best of
``--repeats`` is kept and the ratio after/before printed.
Usage: python bench/store_checksums.py [--events N] [--repeats K] [--before COMMIT]
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from store_layout import led_like_events  # noqa: E402

from evproc.events import Events  # noqa: E402
from evproc.ingest import ingest  # noqa: E402
from evproc.io.evt3_writer import Evt3Writer  # noqa: E402
from evproc.store import StoreSettings, open_store  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def old_reader(commit: str, tmp: Path):
    """The module evproc.store.reader as of ``commit``, imported under another name."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:evproc/store/reader.py"],
                            capture_output=True, text=True, check=True).stdout
    path = tmp / "reader_before.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("reader_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def cpu_of(fn) -> float:
    c0 = time.process_time()
    fn()
    return time.process_time() - c0


def read_pass(store, starts: np.ndarray) -> int:
    n = sum(len(w.events) for w in store.iter_windows(10_000, halo_us=1_000))
    for s in starts:
        n += len(store.read_window(int(s), int(s) + 20_000))
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=16 * 2**20, help="events in the recording")
    ap.add_argument("--repeats", type=int, default=5, help="alternating before/after pairs")
    ap.add_argument("--before", default="c0ff1eb", help="commit whose reader is the anchor (before checksums)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ev = led_like_events(np.random.default_rng(1), args.events, 17e6)
        raw = tmp / "rec.raw"
        with Evt3Writer(raw, width=1280, height=720) as w:
            w.write(Events.from_arrays(ev["t"], ev["x"], ev["y"], ev["p"]))
        del ev
        stores = {k: tmp / f"{k}.zarr" for k in ("old", "crc")}
        settings = {"old": StoreSettings(checksums=False), "crc": StoreSettings()}
        ingest_cpu: dict[str, list[float]] = {"old": [], "crc": []}
        for r in range(args.repeats):
            for kind in (("old", "crc") if r % 2 == 0 else ("crc", "old")):
                ingest_cpu[kind].append(cpu_of(lambda: ingest([raw], stores[kind], overwrite=True, progress=False,
                                                              store_settings=settings[kind])))
        before = old_reader(args.before, tmp)
        probe = open_store(stores["crc"])
        starts = np.random.default_rng(0).integers(probe.t_first_us, probe.t_last_us - 20_000, 40)
        readers = {"before": lambda: before.EventStore(stores["old"]), "after": lambda: open_store(stores["crc"]),
                   "after, old layout": lambda: open_store(stores["old"])}
        read_cpu: dict[str, list[float]] = {k: [] for k in readers}
        counts = set()
        for r in range(args.repeats):
            for kind in (list(readers) if r % 2 == 0 else list(readers)[::-1]):
                result = []
                read_cpu[kind].append(cpu_of(lambda: result.append(read_pass(readers[kind](), starts))))
                counts.add(result[0])
        assert len(counts) == 1, "the readers disagree on the events read"
        n_mev = args.events / 1e6
        size = {k: sum(p.stat().st_size for p in stores[k].rglob("*") if p.is_file()) for k in stores}
        b_old, b_new = min(ingest_cpu["old"]), min(ingest_cpu["crc"])
        print(f"{args.events:,} events, best of {args.repeats} alternating runs, CPU s (all threads)")
        print(f"ingest  before {b_old:.3f} s ({n_mev / b_old:.1f} M ev/CPU-s)  after {b_new:.3f} s "
              f"({n_mev / b_new:.1f})  ratio {b_new / b_old:.3f}  [all runs: before "
              f"{', '.join(f'{v:.2f}' for v in ingest_cpu['old'])}; after {', '.join(f'{v:.2f}' for v in ingest_cpu['crc'])}]")
        print(f"store   before {size['old'] / args.events:.4f} B/event  after {size['crc'] / args.events:.4f}")
        ref = min(read_cpu["before"])
        for kind, values in read_cpu.items():
            print(f"read    {kind:18s} {min(values):.3f} s  ratio {min(values) / ref:.3f}  "
                  f"[all runs: {', '.join(f'{v:.2f}' for v in values)}]")
        shutil.rmtree(stores["old"], ignore_errors=True)


if __name__ == "__main__":
    main()
