"""Band-pass (Algorithm 1) and the ON/OFF floor against their numpy formulas, batched."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from oracle import check_batched, oracle_test

from evproc.kernels.bandpass import BandpassSettings, OnOffSettings, band_pass, blink_rate_hz, on_off_pass


@oracle_test(dtypes=[np.float64])
def test_band_pass_matches_papers_formula(rng, batch_shape, dtype):
    counts = rng.integers(0, 40, batch_shape + (50,))
    window_us = 80_000
    lo, hi = float(rng.uniform(10, 60)), float(rng.uniform(60, 200))
    settings = BandpassSettings(f_lo_hz=lo, f_hi_hz=hi)

    def oracle(c):
        # N frames/s, W frames, n events -> N n / (2 W) Hz; N / W = 1 / window_s.
        f = c / (2 * window_us * 1e-6)
        return (c > 0) & (f >= lo) & (f <= hi)

    check_batched(lambda c: band_pass(c, window_us, settings), oracle, (counts,), batch_shape, 1, dtype)


def test_band_pass_settings_are_leaves_and_rate_is_papers():
    """Changing the band reuses the compiled program (numeric leaves); 40 Hz ring: n ~ 6.4 in 80 ms."""
    c = jnp.array([0, 4, 6, 24])  # 0, 25, 37.5, 150 Hz
    a = band_pass(c, 80_000, BandpassSettings(30.0, 50.0))
    size = band_pass._cache_size()
    b = band_pass(c, 80_000, BandpassSettings(90.0, 200.0))
    assert band_pass._cache_size() == size
    assert np.asarray(a).tolist() == [False, False, True, False]
    assert np.asarray(b).tolist() == [False, False, False, True]
    assert float(blink_rate_hz(16, 80_000)) == 100.0


@oracle_test(dtypes=[np.float64])
def test_on_off_floor(rng, batch_shape, dtype):
    on = rng.integers(0, 5, batch_shape + (30,))
    off = rng.integers(0, 5, batch_shape + (30,))
    floor = int(rng.integers(1, 4))
    check_batched(lambda a, b: on_off_pass(a, b, OnOffSettings(floor)),
                  lambda a, b: (a >= floor) & (b >= floor), (on, off), batch_shape, 1, dtype)
