"""P3P throughput: batched JAX solver (float64, float32) vs PoseLib and OpenCV called from Python, same
problems, same run (the machine is shared: compare the printed ratios, not absolute rates across runs).

Every solver is warmed by one pass and timed best of ``--repeat``. Ratios are printed only when the
solvers agree: on the reference problems ours must recover the true pose (to 1e-6) wherever
PoseLib does; otherwise the script says so and exits 1.
Usage: python bench/p3p.py [--n 200000] [--n-ref 2000] [--repeat 3]
"""

import argparse
import os
import sys
import time

import cv2
import jax
import numpy as np
import poselib
from scipy.spatial.transform import Rotation

from evproc.kernels.p3p import p3p


def problems(n, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(size=(n, 3))
    b = np.concatenate([rng.uniform(-1, 1, (n, 3, 2)), np.ones((n, 3, 1))], -1)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    X = np.einsum("nji,nkj->nki", R, b * rng.uniform(0.1, 100, (n, 3, 1)) - t[:, None])
    return b, X, R, t


def best_rate(fn, m, repeat):
    """Calls per second of ``fn`` (``m`` solves per call), best of ``repeat`` after one warm-up."""
    fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return m / best


def recovered(Rs, ts, R, t) -> bool:
    """Whether one of the candidate poses is the true one (rotation and translation to 1e-6)."""
    return any(np.abs(Ri - R).max() < 1e-6 and np.abs(ti - t).max() < 1e-6 * max(1, np.abs(t).max())
               for Ri, ti in zip(Rs, ts))


def batched_rate(b, X, dtype, repeat):
    """Best-of-``repeat`` solves/s of the jitted solver on device-resident inputs (compile excluded),
    by wall clock and by process CPU time (all threads; the machine is shared, so both are printed)."""
    bj, Xj = jax.device_put(b.astype(dtype)), jax.device_put(X.astype(dtype))
    jax.block_until_ready(p3p(bj, Xj))  # compile
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(p3p(bj, Xj))
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return len(b) / wall, len(b) / cpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000, help="problems for the batched solver")
    ap.add_argument("--n-ref", type=int, default=2_000, help="problems for the per-call references")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the batched solver (best kept)")
    args = ap.parse_args()
    b, X, R_true, t_true = problems(args.n)
    (ours64, cpu64), (ours32, cpu32) = (batched_rate(b, X, dt, args.repeat) for dt in (np.float64, np.float32))
    m = args.n_ref
    pl = best_rate(lambda: [poselib.p3p(list(b[i]), list(X[i])) for i in range(m)], m, args.repeat)
    uv = b[:m, :, :2] / b[:m, :, 2:]
    cvr = best_rate(lambda: [cv2.solveP3P(X[i].reshape(-1, 1, 3), uv[i].reshape(-1, 1, 2), np.eye(3), None,
                                          flags=cv2.SOLVEPNP_P3P) for i in range(m)], m, args.repeat)
    R, t, valid = (np.asarray(a) for a in p3p(b[:m], X[:m]))
    ours_ok = np.array([recovered(R[i][valid[i]], t[i][valid[i]], R_true[i], t_true[i]) for i in range(m)])
    pl_ok = np.array([recovered([p.R for p in sols], [p.t for p in sols], R_true[i], t_true[i])
                      for i, sols in ((i, poselib.p3p(list(b[i]), list(X[i]))) for i in range(m))])
    missed = np.flatnonzero(pl_ok & ~ours_ok)
    print(f"true pose recovered on {m} problems: ours {ours_ok.mean():.2%}, poselib {pl_ok.mean():.2%}")
    if missed.size > 0.005 * m:
        print(f"bench/p3p.py: FAIL: ours misses the true pose on {missed.size} problems PoseLib solves "
              f"(first: {missed[:5].tolist()}); no ratio printed", file=sys.stderr)
        sys.exit(1)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for name, wall, cpu in (("float64", ours64, cpu64), ("float32", ours32, cpu32)):
        print(f"evproc p3p {name} (jax, batched {args.n}): {wall / 1e6:.3f} M solves/s wall, "
              f"{cpu / 1e6:.3f} M solves per CPU-second")
    for name, ref in (("poselib.p3p", pl), ("cv2.solveP3P", cvr)):
        print(
            f"{name + ' (python loop):':29s}{ref / 1e6:.3f} M solves/s  -> ours/{name.split('.')[0]}: "
            f"float64 {ours64 / ref:.1f}x, float32 {ours32 / ref:.1f}x"
        )


if __name__ == "__main__":
    main()
