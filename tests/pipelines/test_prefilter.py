"""The constellation pipeline's pixel pre-filter: a literal reference, necessity, and exactness end to end."""

from __future__ import annotations

import dataclasses
from collections import Counter

import jax.numpy as jnp
import numpy as np
import pytest

from evproc.events import Events
from evproc.kernels._static import pad_events
from evproc.kernels.counting import event_slots
from evproc.kernels.frequency import IntervalSettings, pixel_frequency
from evproc.pipelines.constellation import (FILTER_BLOCK, _filter_capacity, _pixel_filter, _plan, model_from_marker,
                                           process_chunk, validate)
from evproc.pipelines.settings import ConstellationSettings

from simdata import simulated


def _reference_keep(ev: Events, width: int, height: int, min_periods: int) -> tuple[np.ndarray, int, int]:
    """Literal spec: a pixel can get a frequency iff (ON events - 1)+ + (OFF events - 1)+ >= max(min_periods, 1)."""
    per_key = Counter()
    for x, y, p in zip(ev.x.tolist(), ev.y.tolist(), ev.p.tolist()):
        if x < width and y < height:
            per_key[(x, y, p != 0)] += 1
    pixels = {(x, y) for x, y, _ in per_key}
    can = {(x, y) for x, y in pixels
           if max(per_key[(x, y, True)] - 1, 0) + max(per_key[(x, y, False)] - 1, 0) >= max(min_periods, 1)}
    keep = np.array([(x, y) in can for x, y in zip(ev.x.tolist(), ev.y.tolist())], bool)
    return keep, len(can), len(pixels)


def _near_threshold_events(rng, n_pixels: int, width: int, height: int, t1_us: int) -> Events:
    """Pixels with 1-7 events of random polarity, periodic (250 Hz, below every LED band) or random
    in time: many sit at the filter's threshold."""
    t, x, y, p = [], [], [], []
    for _ in range(n_pixels):
        k = int(rng.integers(1, 8))
        px, py = int(rng.integers(0, width + 2)), int(rng.integers(0, height))  # a few off-sensor columns
        start = rng.uniform(0, t1_us - 14_000)
        times = start + 2000.0 * np.arange(k) if rng.random() < 0.5 else rng.uniform(0, t1_us, k)
        t.append(times), x.append(np.full(k, px)), y.append(np.full(k, py))
        p.append(np.arange(k) % 2 if rng.random() < 0.5 else rng.integers(0, 2, k))
    t, x, y, p = (np.concatenate(a) for a in (t, x, y, p))
    order = np.argsort(t, kind="stable")
    return Events.from_arrays(np.round(t[order]).astype(np.int64), x[order], y[order], p[order])


@pytest.mark.parametrize("min_periods", [0, 1, 3, 5])
def test_filter_matches_literal_reference(rng, min_periods):
    width, height = int(rng.integers(20, 60)), int(rng.integers(10, 40))
    ev = _near_threshold_events(rng, 600, width, height, 20_000)
    s = ConstellationSettings(min_periods=min_periods, max_pixels=16, min_bucket_events=1024)
    keep, n_can, n_active = _reference_keep(ev, width, height, min_periods)
    kept, cap = _plan(ev, s, width, height, prefilter=True)
    np.testing.assert_array_equal(kept.t, ev.t[keep])
    np.testing.assert_array_equal(kept.x, ev.x[keep])
    np.testing.assert_array_equal(kept.y, ev.y[keep])
    np.testing.assert_array_equal(kept.p, ev.p[keep])
    assert cap >= max(n_can, 16) and cap < max(2 * n_can, 17)
    everything, cap_all = _plan(ev, s, width, height, prefilter=False)
    assert len(everything) == len(ev) and n_active <= cap_all < 2 * n_active
    assert 0 < keep.sum() < len(ev)


@pytest.mark.parametrize("polarity", [0, 1])
@pytest.mark.parametrize("hot", [65_536, 65_537, 131_073])
def test_filter_exact_when_a_hot_pixel_wraps_the_small_counters(rng, hot, polarity):
    """A pixel with >= 2**16 events of one polarity in a window wraps its 16-bit count (an ON count
    out of the packed entry, an OFF count into its ON half); the count check must notice and count
    again in int32 (here the hot pixel would otherwise read 0, 1 or 1 events of that polarity)."""
    width, height = 40, 30
    base = _near_threshold_events(rng, 400, width, height, 20_000)
    t = np.concatenate([base.t, np.sort(rng.integers(0, 20_000, hot))])
    x = np.concatenate([base.x, np.full(hot, 7)])
    y = np.concatenate([base.y, np.full(hot, 5)])
    p = np.concatenate([base.p, np.full(hot, polarity, base.p.dtype)])
    order = np.argsort(t, kind="stable")
    ev = Events.from_arrays(t[order], x[order], y[order], p[order])
    keep, n_can, n_active = _reference_keep(ev, width, height, 3)
    s = ConstellationSettings(min_periods=3, max_pixels=16, min_bucket_events=1024)
    kept, cap = _plan(ev, s, width, height, prefilter=True)
    assert keep[(ev.x == 7) & (ev.y == 5)].all() and len(kept) == keep.sum()
    np.testing.assert_array_equal(kept.t, ev.t[keep])
    np.testing.assert_array_equal(kept.x, ev.x[keep])
    assert cap >= max(n_can, 16)
    _, cap_all = _plan(ev, s, width, height, prefilter=False)
    assert n_active <= cap_all < 2 * n_active


def test_filter_reads_only_the_blocks_and_events_it_was_given(rng):
    """Several loop blocks, n not a multiple of the block, and whatever the capacity holds past n
    (here copies of real events, which would add samples if they were counted) ignored."""
    width, height = 50, 40
    ev = _near_threshold_events(rng, 3 * FILTER_BLOCK // 4 + 77, width, height, 20_000)
    n = len(ev)
    assert n % FILTER_BLOCK and n > 2 * FILTER_BLOCK
    keep, n_can, _ = _reference_keep(ev, width, height, 3)
    size = _filter_capacity(n, 1024)
    assert size >= n and size & (size - 1) == 0
    x, y, p = (np.resize(a, size) for a in (ev.x, ev.y, ev.p))  # the tail repeats the window's events
    got, n_pixels = _pixel_filter(x, y, p, n, width=width, height=height, min_samples=3, prefilter=True)
    got = np.asarray(got)
    np.testing.assert_array_equal(got[:n], keep)
    assert not got[n:].any() and int(n_pixels) == n_can


def test_pixels_dropped_never_get_a_frequency(rng):
    """Necessity, checked on pixel_frequency itself: every pixel it gives a frequency survives the filter."""
    width, height = 64, 48
    ev = _near_threshold_events(rng, 1500, width, height, 20_000)
    interval = IntervalSettings(min_freq_hz=100.0, max_freq_hz=5000.0, tolerance=0.1, min_periods=3)
    ch = pad_events(ev.t, ev.x, ev.y, ev.p)
    ids = jnp.arange(width * height, dtype=jnp.int32)
    slot = event_slots(ch, ids, width, height)
    freq, _ = pixel_frequency(ch, slot, interval, max_pixels=width * height)
    has_freq = set(np.flatnonzero(np.asarray(freq) > 0).tolist())
    keep, _, _ = _reference_keep(ev, width, height, 3)
    survivors = set((ev.y[keep].astype(int) * width + ev.x[keep]).tolist())
    assert has_freq and has_freq <= survivors
    # The bound is tight: some pixels at exactly the threshold do get a frequency.
    at_threshold = [q for q in has_freq if np.count_nonzero((ev.y.astype(int) * width + ev.x) == q) == 4]
    assert at_threshold


def test_band_tolerance_must_exclude_zero_hz():
    from evproc.errors import PipelineError
    from evproc.kernels.camera import Camera
    from evproc.pipelines.constellation import ConstellationModel

    model = ConstellationModel(camera=Camera.pinhole_from_fov(64, 48, 60.0, 45.0), led_ids=np.arange(3),
                               led_positions_m=np.eye(3), led_normals=np.eye(3),
                               led_freqs_hz=np.array([1000.0, 2000.0, 4000.0]))
    with pytest.raises(PipelineError, match="band_tolerance"):
        validate(ConstellationSettings(band_tolerance=1.0), model)
    # min_periods past the pre-filter's 16-bit counts, in a window long enough for that many periods.
    with pytest.raises(PipelineError, match="min_periods must be an integer"):
        validate(ConstellationSettings(min_periods=65_535, window_us=100_000_000), model)
    validate(ConstellationSettings(min_periods=5), model)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return simulated(tmp_path_factory.mktemp("sim"), "uvdar", 0.3)


def test_outputs_identical_with_and_without_prefilter(flight, rng):
    from evproc.calib import load_camera
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    store = open_store(flight / "recording.zarr")
    camera = load_camera(flight / "camchain.yaml", expect_width=store.width, expect_height=store.height)
    model = model_from_marker(camera, load_marker(flight / "marker.yaml"))
    s = ConstellationSettings()
    t0 = (store.t_first_us // 20_000) * 20_000
    n_windows = 6
    ev = store.read_window(t0, t0 + n_windows * 20_000)
    # Extra pixels at the threshold, spread over the flight, so the filter decides close cases.
    extra = _near_threshold_events(rng, 9_000, store.width, store.height, n_windows * 20_000)
    extra = Events(extra.t + t0, extra.x, extra.y, extra.p)
    both = Events.concatenate([ev, extra]).take(np.argsort(np.concatenate([ev.t, extra.t]), kind="stable"))
    fast = process_chunk(both, t0_us=t0, n_windows=n_windows, settings=s, model=model)
    # Layout capacities do not change results; these give the unfiltered windows one compiled layout.
    wide = dataclasses.replace(s, max_pixels=16_384, min_bucket_events=98_304)
    slow = process_chunk(both, t0_us=t0, n_windows=n_windows, settings=wide, model=model, prefilter=False)
    assert list(fast) == list(slow)
    for name in fast:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
    # Meaningful only if LEDs were identified in most windows and nothing overflowed.
    assert np.unique(fast["blob__window"][fast["blob__led_id"] >= 0]).size >= n_windows // 2
    assert not np.any(fast["pose__flags"] & 8)
