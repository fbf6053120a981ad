"""P3P throughput: batched JAX solver vs PoseLib and OpenCV called from Python, same problems, same run.

Published native numbers for context (single core, not measured here): PoseLib p3p (Ding et al. 2023)
~0.1-0.2 us per solve; Lambda Twist (Persson & Nordberg 2018) ~0.3 us; OpenCV solveP3P ~1-3 us.
Usage: python bench/p3p.py [--n 200000] [--n-ref 2000]
"""

import argparse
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
    return b, X


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000, help="problems for the batched solver")
    ap.add_argument("--n-ref", type=int, default=2_000, help="problems for the per-call references")
    args = ap.parse_args()
    b, X = problems(args.n)
    bj, Xj = jax.device_put(b), jax.device_put(X)
    jax.block_until_ready(p3p(bj, Xj))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(p3p(bj, Xj))
    ours = args.n / (time.perf_counter() - t0)
    m = args.n_ref
    t0 = time.perf_counter()
    for i in range(m):
        poselib.p3p(list(b[i]), list(X[i]))
    pl = m / (time.perf_counter() - t0)
    uv = b[:m, :, :2] / b[:m, :, 2:]
    t0 = time.perf_counter()
    for i in range(m):
        cv2.solveP3P(X[i].reshape(-1, 1, 3), uv[i].reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_P3P)
    cvr = m / (time.perf_counter() - t0)
    print(f"evproc p3p (jax, batched {args.n}): {ours / 1e6:.3f} M solves/s")
    print(f"poselib.p3p (python loop):         {pl / 1e6:.3f} M solves/s  -> ratio ours/poselib {ours / pl:.2f}")
    print(f"cv2.solveP3P (python loop):        {cvr / 1e6:.3f} M solves/s  -> ratio ours/opencv {ours / cvr:.2f}")


if __name__ == "__main__":
    main()
