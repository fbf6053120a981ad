"""pixel_frequency's (pixel, polarity, cell) path against the literal per-pixel loop and the sort path:
the same frequencies and agreeing counts, bit for bit, and the sort path wherever its preconditions fail."""

from __future__ import annotations

import numpy as np
import pytest
from test_frequency import square_wave_events

from evproc.kernels._static import pad_events
from evproc.kernels.frequency import IntervalSettings, pixel_frequency


def literal(t, x, p, P, s):
    """(freq, n_agree) per pixel written from the module's definition (a Python loop per pixel)."""
    min_period = 1e6 / s.max_freq_hz
    freq, n_agree = np.zeros(P), np.zeros(P, np.int64)
    for pix in range(P):
        periods = []
        for pol in (0, 1):
            ts = np.sort(t[(x == pix) & (p == pol)])
            starts = [ts[i] for i in range(ts.size) if i == 0 or ts[i] - ts[i - 1] > 0.5 * min_period]
            periods += [b - a for a, b in zip(starts[:-1], starts[1:]) if min_period <= b - a <= 1e6 / s.min_freq_hz]
        if periods:
            med = float(np.median(periods))
            n_agree[pix] = sum(abs(q - med) <= s.tolerance * med for q in periods)
            freq[pix] = 1e6 / med if n_agree[pix] >= s.min_periods else 0.0
    return freq, n_agree


def trains(rng, freq_hz, span_us):
    """One pixel's bursts as trains of 3-6 events 60-160 us apart: a burst longer than half the
    shortest period (it spans cells) that still holds no gap above it."""
    period = 1e6 / freq_hz
    t, p = [], []
    for k, edge in enumerate(np.arange(rng.uniform(0, period), span_us, period / 2)):
        times = edge + np.cumsum(rng.uniform(60, 160, int(rng.integers(3, 7))))
        t.append(times), p.append(np.full(times.size, k % 2))
    t, p = np.concatenate(t).astype(np.int64), np.concatenate(p)
    keep = t < span_us
    return t[keep], p[keep]


def bursty(rng, P, span_us, burst, shuffle):
    parts = [square_wave_events(rng, rng.uniform(60, 2500), span_us, burst=burst, jitter_us=rng.uniform(0, 150))
             for _ in range(P - 2)] + [trains(rng, rng.uniform(200, 600), span_us)]
    noise = np.sort(rng.integers(0, span_us, 300))  # one pixel of random events
    t = np.concatenate([a for a, _ in parts] + [noise])
    x = np.concatenate([np.full(a.size, k) for k, (a, _) in enumerate(parts)] + [np.full(noise.size, P - 1)])
    p = np.concatenate([b for _, b in parts] + [rng.integers(0, 2, noise.size)])
    order = rng.permutation(t.size) if shuffle else np.argsort(t, kind="stable")
    return t[order], x[order], p[order]


S = IntervalSettings(min_freq_hz=40.0, max_freq_hz=3000.0, tolerance=0.05, min_periods=3)
CELL_US = int(0.5 * 1e6 / S.max_freq_hz) + 1  # 167: the widest cell without a burst start inside


@pytest.mark.parametrize("burst,shuffle", [(1, False), (3, True), (9, False)])
def test_cells_match_literal_and_sort_path(rng, burst, shuffle):
    """Burst sizes whose occupied cells fill more and less than half the padded events (both
    list sizes); time order does not matter."""
    P, span_us = 6, 100_000
    t, x, p = bursty(rng, P, span_us, burst, shuffle)
    ch = pad_events(t, x, np.zeros_like(x), p)
    slot = np.where(np.asarray(ch.valid), np.asarray(ch.x), P).astype(np.int32)
    f_cells, n_cells = (np.asarray(a) for a in pixel_frequency(ch, slot, S, max_pixels=P, span_us=span_us,
                                                               cell_us=CELL_US))
    f_sort, n_sort = (np.asarray(a) for a in pixel_frequency(ch, slot, S, max_pixels=P))
    np.testing.assert_array_equal(f_cells, f_sort)
    np.testing.assert_array_equal(n_cells, n_sort)
    f_lit, n_lit = literal(t, x, p, P, S)
    np.testing.assert_array_equal(n_cells, n_lit)
    np.testing.assert_allclose(f_cells, f_lit, rtol=1e-12)
    assert (f_cells[:-1] > 0).sum() >= P - 2
    share = np.unique((x * 2 + p) * (span_us // CELL_US + 1) + t // CELL_US).size / ch.size
    assert share > 0.5 if burst == 1 else share <= 0.5, share


@pytest.mark.parametrize("case", ["event past the span", "cell wider than half a period", "negative time"])
def test_cells_fall_back_to_sorting_when_preconditions_fail(rng, case):
    """Where a cell could hold a burst start, or an event lies outside [0, span_us), the result
    is still the literal one (the program sorts instead)."""
    P, span_us = 5, 60_000
    t, x, p = bursty(rng, P, span_us, 3, False)
    cell_us, span = CELL_US, span_us
    if case == "event past the span":
        span = span_us - 5_000
    elif case == "cell wider than half a period":
        cell_us = 4 * CELL_US
    ch = pad_events(t, x, np.zeros_like(x), p)
    t_rel = np.asarray(ch.t_rel).copy()
    if case == "negative time":
        t_rel[: t.size] -= 1_000  # halo events before the window start (pad_events refuses them)
        ch = type(ch)(t_rel, ch.x, ch.y, ch.p, ch.valid)
    slot = np.where(np.asarray(ch.valid), np.asarray(ch.x), P).astype(np.int32)
    freq, n_agree = (np.asarray(a) for a in pixel_frequency(ch, slot, S, max_pixels=P, span_us=span, cell_us=cell_us))
    f_lit, n_lit = literal(t_rel[: t.size], x, p, P, S)
    np.testing.assert_array_equal(n_agree, n_lit)
    np.testing.assert_allclose(freq, f_lit, rtol=1e-12)


def test_span_and_cell_go_together():
    ch = pad_events(np.arange(10), np.zeros(10), np.zeros(10), np.ones(10))
    with pytest.raises(ValueError, match="span_us and cell_us"):
        pixel_frequency(ch, np.zeros(ch.size, np.int32), S, max_pixels=2, span_us=100)
