"""count_windows_slots: the counting's own slots equal event_slots' for every counted event (brute
force: each event's pixel looked up in the id list with numpy), P for the others, overflow included."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.kernels._static import pad_events
from evproc.kernels.counting import CountSettings, count_windows, count_windows_slots, event_slots


@pytest.mark.parametrize("max_pixels", [4096, 40])
def test_slots_of_counted_events_match_event_slots(rng, max_pixels):
    w, h, n = 64, 48, 3000
    t = rng.integers(0, 30_000, n)  # a third past the 20 ms span: counted by neither
    x, y = rng.integers(0, w + 3, n), rng.integers(0, h, n)  # some off the sensor
    ch = pad_events(t, x, y, rng.integers(0, 2, n))
    s = CountSettings(w, h, window_us=20_000, step_us=20_000, n_windows=1, max_pixels=max_pixels)
    counts, slot = count_windows_slots(ch, s)
    ids, slot = np.asarray(counts.pixel_ids), np.asarray(slot)
    np.testing.assert_array_equal(ids, np.asarray(count_windows(ch, s).pixel_ids))
    counted = np.zeros(ch.size, bool)
    counted[:n] = (t < 20_000) & (x < w)
    pix = np.asarray(ch.y) * w + np.asarray(ch.x)
    expect = np.array([np.searchsorted(ids, q) if c and q in ids else max_pixels for q, c in zip(pix, counted)])
    np.testing.assert_array_equal(slot, expect)
    lookup = np.asarray(event_slots(ch, counts.pixel_ids, w, h))
    np.testing.assert_array_equal(slot[counted], lookup[counted])
    assert bool(counts.overflow) == (max_pixels == 40) and (slot[counted] < max_pixels).sum() > 0
