"""Synthetic blinking-blob events written from the spec (square waves), for pipeline tests."""

from __future__ import annotations

import numpy as np

from evproc.events import Events


def blinking_blobs(rng, blobs, *, t0_us: int, t1_us: int, radius_px: int = 1, jitter_us: float = 5.0,
                   noise_per_s: float = 0.0, width: int = 640, height: int = 480) -> Events:
    """Events of square-wave blobs [(x, y, freq_hz)]: ON at rising, OFF at falling edges, per pixel."""
    t, x, y, p = [], [], [], []
    for bx, by, f in blobs:
        period = 1e6 / f
        phase = rng.uniform(0, period)
        edges = np.arange(t0_us - period + phase, t1_us, period / 2)
        pol = (np.arange(edges.size) % 2 == 0).astype(np.uint8)
        for dy in range(-radius_px, radius_px + 1):
            for dx in range(-radius_px, radius_px + 1):
                te = edges + rng.normal(0, jitter_us, edges.size)
                t.append(te), p.append(pol)
                x.append(np.full(edges.size, bx + dx)), y.append(np.full(edges.size, by + dy))
    n_noise = int(noise_per_s * (t1_us - t0_us) * 1e-6)
    t.append(rng.uniform(t0_us, t1_us, n_noise)), p.append(rng.integers(0, 2, n_noise))
    x.append(rng.integers(0, width, n_noise)), y.append(rng.integers(0, height, n_noise))
    t, x, y, p = (np.concatenate(a) for a in (t, x, y, p))
    t = np.round(t).astype(np.int64)
    keep = (t >= t0_us) & (t < t1_us)
    order = np.argsort(t[keep], kind="stable")
    return Events.from_arrays(t[keep][order], x[keep][order], y[keep][order], p[keep][order])
