"""Distractor lights: where and how fast they blink, slice independence, and the ring preset's set."""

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
    assert sorted({lamp.freq_hz for lamp in d.lamps}) == [100.0, 120.0]
    assert [b.freq_hz for b in d.beacons] == [43.0] and len(d.movers) == 1
    assert scene.marker.ring.n_leds == 96
    assert make_scene("uvdar").distractors == DistractorSettings()
