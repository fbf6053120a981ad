"""Scale benchmark (issue 8): simulate a thesis-like flight, ingest its EVT 3.0 file, run the
LED-constellation pipeline, evaluate it; report each stage's throughput and the peak resident
memory of every process, at several recording sizes and worker counts. Appends to bench/RESULTS.md.

Each stage runs as the real CLI in a subprocess while a sampler thread walks the process tree
(psutil) every 0.1 s and keeps each process's peak RSS, so dask worker processes are counted too.
The anchor of the "scaling" ratio is the 1-worker run measured in the same invocation. Events/s
divide the events each stage actually handled: the simulator's store for simulate, the ingested
store's count (its n_events attribute) for ingest and run; evaluate reads poses, so it has none.

Usage:
  python bench/scale.py --durations 2,8 --rate-scale 35 --workers 1,2     # ~0.1 and ~0.5 GB
  python bench/scale.py --durations 180 --rate-scale 35 --workers 2       # >= 3 G events, >= 10 GB RAW
  python bench/scale.py --durations 1 --workers 0,1 --platform cuda --batch-windows 8   # bench/gpu.sh

``--workers 0`` runs the chunks in the CLI process itself (no dask). ``--platform`` is the JAX
platform of the run stage only; simulate, ingest and evaluate always run on the CPU.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]


class PeakSampler:
    """Peak RSS and CPU time (user + system, last sample) per process of a process tree, sampled in a thread."""

    def __init__(self, pid: int, period_s: float = 0.1) -> None:
        self.root = psutil.Process(pid)
        self.period_s = period_s
        self.peaks: dict[tuple[int, str], int] = {}
        self.cpu_s: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.NoSuchProcess:
                return
            for p in procs:
                try:
                    key = (p.pid, " ".join(p.cmdline()[1:3])[:60] or p.name())
                    self.peaks[key] = max(self.peaks.get(key, 0), p.memory_info().rss)
                    cpu = p.cpu_times()
                    self.cpu_s[p.pid] = cpu.user + cpu.system
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    continue
            self._stop.wait(self.period_s)

    def stop(self) -> dict[tuple[int, str], int]:
        self._stop.set()
        self._thread.join()
        return self.peaks


def stage(name: str, argv: list[str], log: Path, platform: str = "cpu") -> dict:
    t0 = time.perf_counter()
    env = os.environ | {"JAX_PLATFORMS": platform}
    with open(log, "ab") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "evproc.cli.main", *argv], stdout=fh, stderr=fh, env=env)
        sampler = PeakSampler(proc.pid)
        rc = proc.wait()
        peaks = sampler.stop()
    wall = time.perf_counter() - t0
    cpu_s = sum(sampler.cpu_s.values())
    if rc != 0:
        raise SystemExit(f"{name} failed (exit {rc}); see {log}")
    return {"stage": name, "wall_s": wall, "cpu_s": cpu_s, "peak_rss_max_mb": max(peaks.values(), default=0) / 2**20,
            "peak_rss_sum_mb": sum(peaks.values()) / 2**20, "n_procs": len(peaks)}


def n_events(store: Path) -> int:
    import zarr

    return int(zarr.open_group(str(store), mode="r").attrs["n_events"])


def run_config(path: Path, paths: dict[str, Path], platform: str, batch_windows: int) -> Path:
    """Write a run config: the inputs, the output and the settings the flags change."""
    gpu = "true" if platform != "cpu" else "false"
    lines = [f"{k}: '{Path(v).resolve()}'" for k, v in paths.items()]
    lines += [f"constellation: {{batch_windows: {batch_windows}}}", f"schedule: {{worker: {{gpu: {gpu}}}}}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def one_flight(work: Path, duration_s: float, rate_scale: float, workers: list[int], seed: int,
               platform: str = "cpu", batch_windows: int = 1, warmup: bool = True,
               keep_sim: bool = False) -> list[dict]:
    sim = work / f"sim_{duration_s:g}s"
    log = work / "scale.log"
    rows = []
    # A finished simulation writes truth.yaml last; keep_sim reuses one (a 3 G-event flight takes
    # ~20 min to simulate) and leaves its row out of the table.
    reuse = keep_sim and (sim / "truth.yaml").exists() and (sim / "recording.raw").exists()
    if sim.exists() and not reuse:
        shutil.rmtree(sim)
    if not reuse:
        r = stage("simulate", ["simulate", "uvdar", "-o", str(sim), "--raw", "--duration", str(duration_s),
                               "--rate-scale", str(rate_scale), "--seed", str(seed), "--no-progress"], log)
    n = n_events(sim / "recording.zarr")
    raw_gb = (sim / "recording.raw").stat().st_size / 1e9
    if not reuse:
        rows.append(r | {"events": n})
    store = work / f"ingested_{duration_s:g}s.zarr"
    r = stage("ingest", ["ingest", str(sim / "recording.raw"), "-o", str(store), "--overwrite", "--no-progress"], log)
    n_store = n_events(store)  # what ingest wrote and every run reads, not what the simulator meant to write
    rows.append(r | {"events": n_store})
    # Warm-up runs fill JAX's persistent compilation cache with this flight's layouts (in-process and
    # dask workers compile with different XLA flags, so one each), so timed runs measure the steady
    # state; their row shows what a first run on a machine pays.
    for w in sorted({min(w, 1) for w in workers}) if warmup else []:
        out = work / f"run_{duration_s:g}s_warmup{w}"
        config = run_config(work / f"run_{duration_s:g}s_warmup{w}.yaml", {
            "recording": store, "camera": sim / "camchain.yaml", "marker": sim / "marker.yaml", "output": out,
        }, platform, batch_windows)
        r = stage(f"warm-up run ({'in-process' if w == 0 else '1 worker'}, compiles)",
                  ["run", str(config), "--workers", str(w), "--overwrite", "--no-progress"], log, platform)
        rows.append(r | {"events": n_store})
    for w in workers:
        out = work / f"run_{duration_s:g}s_w{w}"
        config = run_config(work / f"run_{duration_s:g}s_w{w}.yaml", {
            "recording": store, "camera": sim / "camchain.yaml", "marker": sim / "marker.yaml", "output": out,
        }, platform, batch_windows)
        where = "in-process" if w == 0 else f"{w} worker{'s' if w > 1 else ''}"
        r = stage(f"run ({where}{', ' + platform if platform != 'cpu' else ''})",
                  ["run", str(config), "--workers", str(w), "--overwrite", "--no-progress"], log, platform)
        rows.append(r | {"events": n_store, "workers": w})
    r = stage("evaluate", ["evaluate", str(out / "poses.parquet"), "--gt", str(sim / "gnss.nmea"), "--camera-pose",
                           str(sim / "camera_pose.yaml"), "--visibility", str(sim / "visibility.csv"), "--json"], log)
    rows.append(r | {"events": None})  # evaluate reads poses, not events: no events/s for it
    for row in rows:
        row["duration_s"], row["raw_gb"] = duration_s, raw_gb
        row["mev_per_s"] = None if row["events"] is None else row["events"] / row["wall_s"] / 1e6
    return rows


def table(rows: list[dict]) -> list[str]:
    lines = ["| flight s | RAW GB | events | stage | wall s | M ev/s | CPU s (all procs) | peak RSS max MB | "
             "peak RSS sum MB | procs |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        events = "-" if r["events"] is None else f"{r['events'] / 1e6:.1f} M"
        rate = "-" if r["mev_per_s"] is None else f"{r['mev_per_s']:.1f}"
        lines.append(f"| {r['duration_s']:g} | {r['raw_gb']:.2f} | {events} | {r['stage']} | "
                     f"{r['wall_s']:.1f} | {rate} | {r['cpu_s']:.1f} | {r['peak_rss_max_mb']:.0f} | "
                     f"{r['peak_rss_sum_mb']:.0f} | {r['n_procs']} |")
    runs = {(r["duration_s"], r["workers"]): r["wall_s"] for r in rows if "workers" in r}
    events = {r["duration_s"]: r["events"] for r in rows if "workers" in r}
    durations = sorted({k[0] for k in runs})
    for w in sorted({k[1] for k in runs}):
        have = [d for d in durations if (d, w) in runs]
        if len(have) >= 2 and runs[(have[-1], w)] > runs[(have[0], w)]:
            # The fixed start-up cost (imports, cluster, tracing) cancels in the difference.
            rate = (events[have[-1]] - events[have[0]]) / (runs[(have[-1], w)] - runs[(have[0], w)]) / 1e6
            lines.append(f"\nmarginal run throughput, {w} worker(s), {have[0]:g} s -> {have[-1]:g} s flight: "
                         f"{rate:.1f} M ev/s")
    for d in sorted({k[0] for k in runs}):
        if (d, 1) in runs and (d, 2) in runs:
            lines.append(f"\nworker scaling at {d:g} s: 2 workers are {runs[(d, 1)] / runs[(d, 2)]:.2f}x "
                         f"the 1-worker anchor")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--durations", default="2,8", help="flight lengths, s, comma-separated")
    ap.add_argument("--rate-scale", type=float, default=35.0, help="simulator rate scale (35: ~17-19 M ev/s)")
    ap.add_argument("--workers", default="1,2", help="worker counts for the run stage")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--platform", default="cpu", choices=["cpu", "cuda"], help="JAX platform of the run stage")
    ap.add_argument("--batch-windows", type=int, default=1, help="constellation.batch_windows of the run stage")
    ap.add_argument("--no-warmup", action="store_true", help="time the first run (compiles) instead of warming up")
    ap.add_argument("--keep-sim", action="store_true",
                    help="reuse a finished simulation in WORK/sim_<duration>s instead of simulating again")
    ap.add_argument("--work", default=str(ROOT / "bench" / "_data" / "scale"), help="scratch folder")
    ap.add_argument("--results", default=str(ROOT / "bench" / "RESULTS.md"))
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for d in [float(v) for v in args.durations.split(",")]:
        rows += one_flight(work, d, args.rate_scale, [int(w) for w in args.workers.split(",")], args.seed,
                           args.platform, args.batch_windows, not args.no_warmup, args.keep_sim)
        print("\n".join(table(rows)), flush=True)
    mem = psutil.virtual_memory().total / 2**30
    head = (f"\n## bench/scale.py, {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC\n\n"
            f"Machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, {mem:.0f} GiB, "
            f"Python {platform.python_version()}, load average at start {os.getloadavg()[0]:.1f}. "
            f"Command: `python bench/scale.py {' '.join(sys.argv[1:])}`\n\n")
    with open(args.results, "a") as fh:
        fh.write(head + "\n".join(table(rows)) + "\n")
    print(f"appended to {args.results}")


if __name__ == "__main__":
    main()
