"""`evproc run --scheduler` on two `dask worker` processes against the local cluster (issue 18).

The workers are started bare, as the issue's slow run was: no documented exports, no thread
limits, no malloc or cache variables (only PATH-like variables are kept); the client's
WorkerEnvironment plugin must give them the local workers' settings and the persistent
compilation cache. Each round runs, on the same simulated flight, the local cluster (2 workers)
then fresh remote workers (scheduler + 2 workers started for that run only, so nothing is
compiled in their memory yet), and prints wall time, CPU time of the whole process tree, and the
run's compilation-cache hit rate from run.json. The anchor is the local run of the same round.

Run: ``python bench/remote.py [--rounds 2] [--duration-s 2] [--work /tmp/evproc-bench-remote]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

DROP = ("MALLOC_", "OMP_", "OPENBLAS_", "MKL_", "NUMBA_", "XLA_", "JAX_")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def bare_cluster(n_workers: int) -> tuple[str, list[subprocess.Popen]]:
    """A loopback `dask scheduler` and ``n_workers`` `dask worker` processes without our exports."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith(DROP)}
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(n_workers):
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                       "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(n_workers, timeout=120)
    return address, procs


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs[::-1]:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def evproc_run(config: Path, out: Path, extra: list[str]) -> dict:
    """Wall s, CPU s of the CLI process and its children (local workers), run.json's cache figures."""
    c0, w0 = _children_cpu_s(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "evproc.cli.main", "run", str(config), "-o", str(out), "--overwrite",
                    "--no-progress", *extra], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall, cpu = time.perf_counter() - w0, _children_cpu_s() - c0
    cache = json.loads((out / "run.json").read_text())["jax_compilation_cache"]
    return {"wall_s": wall, "cpu_s": cpu, "hit_rate": cache["hit_rate"], "requests": cache["requests"],
            "compile_s": max((p["trace_s"] + p["lower_s"] + p["compile_or_load_s"]
                              for p in cache["per_process"].values()), default=0.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="local/remote pairs")
    ap.add_argument("--duration-s", type=float, default=2.0, help="flight length, s")
    ap.add_argument("--scene", default="octo", help="simulator scene (octo: LED-dense)")
    ap.add_argument("--range-m", type=float, default=8.0, help="camera -> path centre, m")
    ap.add_argument("--work", type=Path, default=Path("/tmp/evproc-bench-remote"), help="flight and outputs")
    args = ap.parse_args()
    from evproc.sim.run import simulate
    from evproc.sim.scenes import make_scene

    flight = args.work / f"{args.scene}-{args.duration_s:g}s-{args.range_m:g}m"
    if not (flight / "recording.zarr" / "zarr.json").exists():
        simulate(make_scene(args.scene, duration_s=args.duration_s, range_m=args.range_m), flight, overwrite=True)
    config = args.work / "run.yaml"
    config.write_text(f"recording: {flight / 'recording.zarr'}\ncamera: {flight / 'camchain.yaml'}\n"
                      f"marker: {flight / 'marker.yaml'}\npipeline: constellation\n")
    print(f"load average at start {os.getloadavg()[0]:.1f}; flight {flight.name}")
    print("| round | run | wall s | CPU s (tree) | cache hit rate | max trace+lower+compile s per process |")
    print("|---|---|---|---|---|---|")
    evproc_run(config, args.work / "out-warm", ["--workers", "2"])  # fills the persistent cache
    for r in range(args.rounds):
        local = evproc_run(config, args.work / "out-local", ["--workers", "2"])
        c0 = _children_cpu_s()
        address, procs = bare_cluster(2)
        try:
            remote = evproc_run(config, args.work / "out-remote", ["--scheduler", address])
        finally:
            stop(procs)
        remote["cpu_s"] = _children_cpu_s() - c0  # the workers' start-up and work, like the local tree's
        for name, res in (("local cluster, 2 workers", local), ("--scheduler, 2 fresh bare workers", remote)):
            print(f"| {r + 1} | {name} | {res['wall_s']:.1f} | {res['cpu_s']:.1f} | {res['hit_rate']} | "
                  f"{res['compile_s']:.1f} |")
        print(f"| {r + 1} | remote / local | {remote['wall_s'] / local['wall_s']:.2f}x | | | |")


if __name__ == "__main__":
    main()
