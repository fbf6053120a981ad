"""`evproc run` end to end against the real-time line, exported programs off and on (issue 18).

Each round runs the same flight twice with the defaults (2 local workers): with
``EVPROC_EXPORTED_PROGRAMS=off`` (every worker traces and lowers its programs, then loads them
from the persistent compilation cache: the anchor) and with the exported programs of
``evproc.programs``. With ``--cold`` the first round starts from empty caches (``EVPROC_JAX_CACHE``
under ``--work``), so round 1 shows a first run and later rounds warm ones. Printed per run: wall
s, CPU s of the process tree (client and workers), the load average, x real time (flight length /
wall), and per worker process the seconds JAX reports for tracing, lowering and compiling or
loading (its monitoring events; wall time, so inflated by the machine's load), the pipeline
programs run with the process CPU seconds of their first calls (loading or exporting, lowering,
compiling or loading), and the exported programs loaded and exported, from run.json.

``--compare threads`` instead pairs the default local cluster (2 worker processes) with
``--threads`` (2 worker threads of the ``evproc run`` process), exported programs on in both.

Run: ``python bench/startup.py FLIGHT [FLIGHT ...] [--rounds 2] [--compare exported|threads]
[--cold | --cache DIR] [--work /tmp/evproc-bench-startup]``
(a FLIGHT is a folder that ``evproc simulate`` wrote).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _adopt_orphans() -> None:
    """Become the subreaper of the runs (Linux): the local workers' fork server outlives the
    `evproc run` process by a moment and is then reparented here, so its CPU and its workers'
    count in RUSAGE_CHILDREN once :func:`_reap` has waited for it."""
    if sys.platform == "linux":
        import ctypes

        ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER


def _reap() -> None:
    while True:
        try:
            os.waitpid(-1, 0)
        except ChildProcessError:
            return


def evproc_run(config: Path, out: Path, env: dict[str, str], flags: tuple[str, ...] = ()) -> dict:
    """Wall s, CPU s of the CLI process and its children, and run.json's compilation figures."""
    c0, w0 = _children_cpu_s(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "evproc.cli.main", "run", str(config), "-o", str(out), "--overwrite",
                    "--no-progress", *flags], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                   env={**os.environ, **env})
    wall = time.perf_counter() - w0
    _reap()
    cpu = _children_cpu_s() - c0
    return {"wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0],
            "cache": json.loads((out / "run.json").read_text())["jax_compilation_cache"]}


def _per_process(cache: dict) -> str:
    parts = []
    for name, p in sorted(cache["per_process"].items()):
        s = f"{name} {p['trace_s']:.2f}/{p['lower_s']:.2f}/{p['compile_or_load_s']:.2f}"
        if "programs" in p:
            s += f", {p['programs']} programs, first calls {p['programs_first_call_cpu_s']:.2f} CPU-s"
        if "exported_hits" in p:
            s += f" (exported {p['exported_hits']} loaded, {p['exported_misses']} new)"
        parts.append(s)
    return "; ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("flights", nargs="+", type=Path, help="folders written by evproc simulate")
    ap.add_argument("--rounds", type=int, default=2, help="off/on pairs per flight")
    ap.add_argument("--cold", action="store_true", help="start from empty caches under --work")
    ap.add_argument("--cache", type=Path, help="EVPROC_JAX_CACHE of the runs (default: the user's)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/evproc-bench-startup"), help="outputs and caches")
    ap.add_argument("--compare", choices=("exported", "threads"), default="exported",
                    help="exported: exported programs off/on (2 worker processes); threads: 2 worker processes "
                         "against the local cluster of threads (--threads), exported programs on")
    args = ap.parse_args()
    _adopt_orphans()
    modes = {"exported": (("off", ()), ("on", ())),
             "threads": (("processes", ()), ("threads", ("--threads",)))}[args.compare]
    args.work.mkdir(parents=True, exist_ok=True)
    env = {}
    if args.cold:
        env["EVPROC_JAX_CACHE"] = str(args.work / f"jax-{os.getpid()}")
    elif args.cache:
        env["EVPROC_JAX_CACHE"] = str(args.cache)
    print(f"load average at start {os.getloadavg()[0]:.1f}; caches {env.get('EVPROC_JAX_CACHE', 'default')}")
    column = "exported programs" if args.compare == "exported" else "local cluster"
    print(f"| flight | round | {column} | wall s | CPU s (tree) | load | x real time | hit rate | "
          "trace/lower/compile-or-load s per worker |")
    print("|---|---|---|---|---|---|---|---|---|")
    for flight in args.flights:
        from evproc.store import open_store

        store = open_store(flight / "recording.zarr")
        duration_s = (store.t_last_us - store.t_first_us) / 1e6
        config = args.work / f"{flight.name}.yaml"
        config.write_text(f"recording: {flight / 'recording.zarr'}\ncamera: {flight / 'camchain.yaml'}\n"
                          f"marker: {flight / 'marker.yaml'}\npipeline: constellation\n")
        for r in range(args.rounds):
            for mode, flags in modes:
                exported = "off" if mode == "off" else "on"
                res = evproc_run(config, args.work / f"out-{flight.name}",
                                 {**env, "EVPROC_EXPORTED_PROGRAMS": exported}, flags)
                c = res["cache"]
                rate = f"{c['hit_rate']}" + (f", exported {c['exported_hit_rate']}" if exported == "on" else "")
                print(f"| {flight.name} | {r + 1} | {mode} | {res['wall_s']:.1f} | {res['cpu_s']:.1f} | "
                      f"{res['load']:.1f} | {duration_s / res['wall_s']:.2f} | {rate} | {_per_process(c)} |",
                      flush=True)


if __name__ == "__main__":
    main()
