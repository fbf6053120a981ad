"""Distractor lights: where and how fast they blink, slice independence, and the ring preset's set."""

import dataclasses

import numpy as np

from evproc.sim.distractors import Beacon, DistractorSettings, Lamp, Mover, distractor_events
from evproc.sim.events import SensorSettings, threshold_map
from evproc.sim.noise import NoiseSettings
from evproc.sim.scenes import make_scene

W, H = 320, 240


def _events(s, t0, t1, seed=5):
    thr = threshold_map(seed, W, H, SensorSettings())
    return distractor_events(seed, t0, t1, W, H, thr, s, NoiseSettings(), SensorSettings())


def _burst_period_us(t):
    """Median spacing of burst starts (gaps > 2 ms) of sorted event times."""
    t = np.sort(t)
    starts = t[np.r_[True, np.diff(t) > 2000]]
    return np.median(np.diff(starts))


def test_beacon_blinks_in_place_at_its_frequency():
    ev = _events(DistractorSettings(beacons=(Beacon((0.25, 0.5), 43.0),)), 0, 500_000)
    assert len(ev) > 100
    assert abs(np.mean(ev.x) - 80) < 1 and abs(np.mean(ev.y) - 120) < 1 and np.ptp(ev.x) < 20
    on = ev.t[ev.p == 1]
    assert abs(1e6 / _burst_period_us(on) - 43.0) < 0.5


def test_mover_travels_and_lamps_flicker_at_mains_rate():
    s = DistractorSettings(movers=(Mover((0.1, 0.5), (0.9, 0.5), move_hz=1.0, freq_hz=33.0),))
    ev = _events(s, 0, 500_000)
    early, late = ev.x[ev.t < 50_000], ev.x[(ev.t > 450_000)]
    assert np.mean(early) < 60 and np.mean(late) > 260  # half a back-and-forth cycle apart
    assert abs(1e6 / _burst_period_us(ev.t[ev.p == 1]) - 33.0) < 0.5
    for f in (100.0, 120.0):
        lamp = _events(DistractorSettings(lamps=(Lamp((0.5, 0.5), f, sigma_px=2.0),)), 0, 200_000)
        assert abs(1e6 / _burst_period_us(lamp.t[lamp.p == 1]) - f) < 0.02 * f


def test_distractors_do_not_depend_on_slicing():
    s = make_scene("ring").distractors
    whole = _events(s, 0, 120_000)
    parts = [_events(s, a, a + 40_000) for a in (0, 40_000, 80_000)]
    key = lambda e: np.sort(e.t.astype(np.int64) * 10**8 + e.y.astype(np.int64) * 10**5 + e.x * 2 + e.p)
    np.testing.assert_array_equal(key(whole), np.sort(np.concatenate([key(p) for p in parts])))


def test_ring_preset_carries_the_issue_distractors():
    scene = make_scene("ring")
    d = scene.distractors
    assert sorted({round(lamp.freq_hz) for lamp in d.lamps}) == [100, 120]
    assert any(lamp.threshold_noise > 0 for lamp in d.lamps)  # one aliases into the ring's frame band
    assert [b.freq_hz for b in d.beacons] == [43.0] and len(d.movers) == 1
    assert scene.marker.ring.n_leds == 96
    assert make_scene("uvdar").distractors == DistractorSettings()


def _frame_freq_hz(ev, t0_us, frame_us=4000, frames=20):
    """Per pixel, the ring pipeline's frame band-pass frequency N n / (2 W) over one window."""
    sel = (ev.t >= t0_us) & (ev.t < t0_us + frame_us * frames)
    pid = ev.y[sel].astype(np.int64) * W + ev.x[sel]
    pairs = np.unique(np.stack([pid, (ev.t[sel] - t0_us) // frame_us]), axis=1)
    _, n = np.unique(pairs[0], return_counts=True)
    return (1e6 / frame_us) * n / (2 * frames)


def test_shallow_mains_lamp_aliases_into_the_frame_band_but_not_in_event_time():
    """A 99.7 Hz lamp whose flicker is near the pixels' threshold fires on some half-cycles only: the
    4 ms binary frames count many of its pixels at 30-55 Hz (the issue's 39-42 Hz), while the burst
    periods of its events stay at the mains rate."""
    from evproc.pipelines.ring_candidates import component_frequency
    from evproc.pipelines.settings import RingSettings

    shallow = Lamp((0.5, 0.5), 99.7, sigma_px=4.0, modulation=0.13, threshold_noise=0.15)
    for lamp, aliased in ((shallow, True), (dataclasses.replace(shallow, threshold_noise=0.0), False)):
        ev = _events(DistractorSettings(lamps=(lamp,)), 0, 400_000)
        f = np.concatenate([_frame_freq_hz(ev, t0) for t0 in (0, 100_000, 200_000, 300_000)])
        in_band = np.mean((f >= 30) & (f <= 55))
        if aliased:
            assert in_band > 0.15, in_band
            freq, _ = component_frequency(ev, 0, np.ones(len(ev), np.int32), 1, RingSettings(), 40.0)
            assert abs(freq[0] - 99.7) < 2.0, freq
        else:
            assert in_band < 0.05, in_band


def test_ring_leds_marker_sets_the_led_count():
    import pytest

    from evproc.errors import SimulationError
    from evproc.sim.scenes import ring_leds_marker

    sparse = make_scene("ring", marker=ring_leds_marker(make_scene("ring"), 24))
    assert sparse.marker.ring.n_leds == 24
    assert sparse.marker.ring.diameter_m == make_scene("ring").marker.ring.diameter_m
    with pytest.raises(SimulationError):
        ring_leds_marker(make_scene("uvdar"), 24)
