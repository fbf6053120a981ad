"""Noise and distractors: rates match their parameters, lamp timing, slice independence."""

import numpy as np
import pytest

from evproc.sim.events import SensorSettings, threshold_map
from evproc.sim.noise import (NoiseSettings, background_activity, flicker_lamp, hot_pixel_positions, noise_events,
                              waving_branch)

W, H = 320, 240


@pytest.mark.parametrize("rate_hz", [0.5, 5.0])
def test_background_rate_matches_parameter(rng, rate_hz):
    seed = int(rng.integers(1 << 30))
    ev = background_activity(seed, 0, 400_000, W, H, rate_hz, 10_000)
    expected = rate_hz * W * H * 0.4
    assert abs(len(ev) - expected) < 5 * np.sqrt(expected)
    assert abs(ev.p.mean() - 0.5) < 0.02
    assert ev.t.min() >= 0 and ev.t.max() < 400_000
    # Uniform over the sensor: the four quadrants get equal shares (chi-square, 3 dof, p ~ 1e-4).
    q = (ev.x >= W // 2).astype(int) * 2 + (ev.y >= H // 2)
    counts = np.bincount(q, minlength=4)
    assert np.sum((counts - counts.mean()) ** 2 / counts.mean()) < 21.0


def test_hot_pixels_fire_at_their_rate(rng):
    seed = int(rng.integers(1 << 30))
    s = NoiseSettings(ba_rate_hz=0.0, static_light_xy=None, lamp_xy=None, branch=False, hot_pixels=8, hot_rate_hz=300.0)
    thr = threshold_map(seed, W, H, SensorSettings())
    ev = noise_events(seed, 0, 1_000_000, W, H, thr, s)
    hx, hy = hot_pixel_positions(seed, W, H, 8)
    assert set(zip(ev.x.tolist(), ev.y.tolist())) <= set(zip(hx.tolist(), hy.tolist()))
    assert abs(len(ev) - 2400) < 5 * np.sqrt(2400)


def test_flicker_lamp_events_follow_the_mains_phase(rng):
    seed = int(rng.integers(1 << 30))
    s = NoiseSettings(lamp_freq_hz=100.0, jitter_us=0.0)
    thr = threshold_map(seed, W, H, SensorSettings())
    ev = flicker_lamp(seed, 0, 200_000, W, H, thr, s)
    assert len(ev) > 1000
    phase = (ev.t % 10_000) / 10_000
    # Intensity 1 + m cos(2 pi f t): falls on (0, 0.5) of a period (OFF), rises on (0.5, 1) (ON).
    assert np.all(phase[ev.p == 0] <= 0.5 + 1e-4) and np.all(phase[ev.p == 1] >= 0.5 - 1e-4)
    assert np.count_nonzero(ev.p == 1) == np.count_nonzero(ev.p == 0)


def test_branch_polarity_depends_on_direction(rng):
    s = NoiseSettings(jitter_us=0.0, branch_freq_hz=1.0)
    ev = waving_branch(1, 0, 1_000_000, W, H, s)
    assert len(ev) > 0
    t_s = ev.t * 1e-6
    x0 = s.branch_x * W
    moving_right = np.cos(2 * np.pi * t_s) > 0
    left_edge = np.abs(ev.x - (x0 + s.branch_amplitude_px * np.sin(2 * np.pi * t_s))) < 1.5
    # A dark bar moving right clears pixels at its left (trailing) edge: ON.
    sel = left_edge & (np.abs(np.cos(2 * np.pi * t_s)) > 0.2)
    assert sel.sum() > 50
    assert np.all(ev.p[sel] == moving_right[sel])


def test_noise_does_not_depend_on_slicing(rng):
    seed = int(rng.integers(1 << 30))
    thr = threshold_map(seed, W, H, SensorSettings())
    s = NoiseSettings(branch_freq_hz=5.0)
    whole = noise_events(seed, 0, 90_000, W, H, thr, s)
    cuts = [0, 13_337, 50_000, 71_111, 90_000]
    parts = [noise_events(seed, a, b, W, H, thr, s) for a, b in zip(cuts[:-1], cuts[1:])]
    key = lambda e: np.sort((e.t << 22) | (e.y.astype(np.int64) << 11) | e.x)  # noqa: E731
    got = np.concatenate([key(p) for p in parts])
    assert np.array_equal(np.sort(got), key(whole))
