"""Ring candidates among distractors, on events written here from the sources' edges (no simulator).

A source is a set of pixels and a blink law: a square wave (ring, beacon, strobe) fires a burst of
ON events at each rising edge and of OFF events at each falling edge; a mains lamp fires ON events
through the rising half of its cosine and OFF events through the falling half.
"""

from __future__ import annotations

import numpy as np
import pytest

from evproc.events import Events
from evproc.kernels.camera import Camera
from evproc.pipelines.ring import RingModel, find_ring
from evproc.pipelines.ring_candidates import (REJECTED_FREQUENCY, REJECTED_SHAPE, RING, UNDETERMINED,
                                              component_frequency)
from evproc.pipelines.settings import RingSettings

W, H, F_PX = 320, 240, 300.0
WINDOW_US = 80_000


def _camera():
    return Camera("pinhole-radtan", W, H, np.array([F_PX, F_PX, (W - 1) / 2, (H - 1) / 2, 0, 0, 0, 0, 0.0]))


def _model():
    return RingModel(camera=_camera(), diameter_m=0.61, freq_hz=40.0, normal_body=np.array([0, 0, 1.0]),
                     center_body_m=np.zeros(3))


def _square(rng, xy, freq_hz, phase=0.3, per_edge=2):
    """Events of pixels xy (n, 2) blinking as a square wave over one window."""
    period = 1e6 / freq_hz
    edges = (np.arange(-1, WINDOW_US / period * 2 + 1) + phase) * period / 2
    t, x, y, p = [], [], [], []
    for k, te in enumerate(edges):
        jit = rng.exponential(300.0, (len(xy), per_edge)).cumsum(axis=1)
        t.append((te + jit).ravel())
        x.append(np.repeat(xy[:, 0], per_edge))
        y.append(np.repeat(xy[:, 1], per_edge))
        p.append(np.full(len(xy) * per_edge, int(round(k + 2 * phase)) % 2))
    return [np.concatenate(a) for a in (t, x, y, p)]


def _lamp(rng, xy, freq_hz, levels=4):
    """Mains lamp: ON events at the level crossings of the rising half-cosine, OFF on the falling one."""
    period = 1e6 / freq_hz
    t, x, y, p = [], [], [], []
    for k in range(-1, int(WINDOW_US / period) + 2):
        for j in range(1, levels + 1):
            phi = np.arccos(1 - 2 * j / (levels + 1)) / (2 * np.pi)
            for ph, pol in ((1 - phi, 1), (phi, 0)):
                t.append((k + ph) * period + rng.normal(0, 30.0, len(xy)))
                x.append(xy[:, 0])
                y.append(xy[:, 1])
                p.append(np.full(len(xy), pol))
    return [np.concatenate(a) for a in (t, x, y, p)]


def _disc(cx, cy, r):
    ys, xs = np.mgrid[0:H, 0:W]
    m = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
    return np.stack([xs[m], ys[m]], 1)


def _ring(cx, cy, a, b, width=1.5, dots=0):
    ys, xs = np.mgrid[0:H, 0:W]
    r = np.hypot((xs - cx) / a, (ys - cy) / b)
    m = np.abs(r - 1) * b <= width
    if dots:
        ang = np.arctan2((ys - cy) / b, (xs - cx) / a)
        m &= np.cos(ang * dots) > 0.3  # separate dots around the ring
    return np.stack([xs[m], ys[m]], 1)


def _events(rng, *sources):
    parts = [s for s in sources]
    t, x, y, p = (np.concatenate([s[i] for s in parts]) for i in range(4))
    bg = rng.integers(0, W * H, 400)
    t = np.concatenate([t, rng.uniform(0, WINDOW_US, 400)])
    x, y = np.concatenate([x, bg % W]), np.concatenate([y, bg // W])
    p = np.concatenate([p, rng.integers(0, 2, 400)])
    keep = (t >= 0) & (t < WINDOW_US)
    order = np.argsort(t[keep], kind="stable")
    return Events.from_arrays(np.floor(t[keep][order]).astype(np.int64), x[keep][order], y[keep][order],
                              p[keep][order])


def _near(cands, x, y):
    """The candidates whose box holds (x, y)."""
    return [c for c in cands if c.bbox[0] <= x <= c.bbox[2] and c.bbox[1] <= y <= c.bbox[3]]


def _at(cands, x, y):
    """The candidate whose box holds (x, y)."""
    hits = [c for c in cands if c.bbox[0] <= x <= c.bbox[2] and c.bbox[1] <= y <= c.bbox[3]]
    assert len(hits) == 1, hits
    return hits[0]


@pytest.mark.parametrize("dots", [0, 12])
def test_ring_is_found_among_lamps_beacon_strobe_and_a_solid_blob(rng, dots):
    ring_xy = _ring(200, 120, 40, 22, dots=dots)
    ev = _events(rng, _square(rng, ring_xy, 40.0), _lamp(rng, _disc(60, 50, 6), 100.0),
                 _lamp(rng, _disc(260, 40, 3), 120.0), _square(rng, _disc(60, 180, 4), 43.0, phase=0.1),
                 _square(rng, _disc(120, 200, 3), 33.0), _square(rng, _disc(130, 60, 7), 40.0, phase=0.6))
    found = find_ring(ev, 0, RingSettings(), _model())
    assert found.ring is not None
    ring = found.candidates[found.ring_index]
    assert ring.verdict == RING and abs(ring.freq_hz - 40.0) < 0.4
    np.testing.assert_allclose(found.ring.centroid_xy, [200, 120], atol=1.5)
    if dots:
        assert len(ring.members) >= 3  # the separate dots were grouped into one candidate
    # The beacon and the strobe: their pixels are vetoed by their own frequency (what is left of
    # them is too sparse to measure), or their candidate is rejected by its measured one.
    for x, y, f in ((60, 180, 43.0), (120, 200, 33.0)):
        for c in _near(found.candidates, x, y):
            assert c.verdict != RING and (c.verdict != REJECTED_FREQUENCY or abs(c.freq_hz - f) < 0.5)
    # A solid blob at the ring frequency is not hollow.
    assert _at(found.candidates, 130, 60).verdict == REJECTED_SHAPE


@pytest.mark.parametrize("freq_hz", [100.0, 120.0])
def test_lamp_measures_its_mains_frequency_from_event_times(rng, freq_hz):
    """The frequency stage on a lamp's events (with background noise on its pixels): 100/120 Hz."""
    lamp_xy = _disc(150, 120, 6)
    ev = _events(rng, _lamp(rng, lamp_xy, freq_hz))
    on_lamp = np.isin(ev.y.astype(np.int64) * W + ev.x, lamp_xy[:, 1] * W + lamp_xy[:, 0])
    freq, _ = component_frequency(ev, 0, on_lamp.astype(np.int32), 1, RingSettings(), 40.0)
    assert abs(freq[0] - freq_hz) < 0.02 * freq_hz


def test_ring_centred_on_a_rejected_beacon_gives_no_ring(rng):
    ring_xy = _ring(160, 120, 40, 25)
    ev = _events(rng, _square(rng, ring_xy, 40.0), _square(rng, _disc(160, 120, 4), 43.0, phase=0.1))
    found = find_ring(ev, 0, RingSettings(), _model())
    assert found.ring is None
    # Away from the beacon the same ring is reported.
    ev = _events(rng, _square(rng, ring_xy, 40.0), _square(rng, _disc(40, 30, 4), 43.0, phase=0.1))
    assert find_ring(ev, 0, RingSettings(), _model()).ring is not None


def test_the_tracked_ring_is_kept_over_a_larger_look_alike(rng):
    """Two valid rings in view: without a previous ring the one with most events is taken; with the
    previous window's ring centre near the smaller one, that one stays the ring."""
    small, large = _ring(90, 120, 30, 18), _ring(225, 120, 45, 28)
    ev = _events(rng, _square(rng, small, 40.0), _square(rng, large, 40.0, phase=0.6))
    free = find_ring(ev, 0, RingSettings(), _model())
    assert free.ring is not None and abs(free.ring.centroid_xy[0] - 225) < 3
    tracked = find_ring(ev, 0, RingSettings(), _model(), previous_xy=np.array([95.0, 118.0]))
    assert tracked.ring is not None and abs(tracked.ring.centroid_xy[0] - 90) < 3
    # Off the gate (the previous ring was elsewhere): back to the one with most events.
    lost = find_ring(ev, 0, RingSettings(), _model(), previous_xy=np.array([300.0, 30.0]))
    assert abs(lost.ring.centroid_xy[0] - 225) < 3


@pytest.mark.parametrize("width_px, is_ring", [(5.2, True), (5.6, True), (9.0, False)])
def test_a_thick_ring_with_a_small_hole_is_a_ring_and_a_filled_one_is_not(rng, width_px, is_ring):
    """A band whose half-width is 65-70 % of the minor semi-axis (8 px) leaves a hole of 0.30-0.35 of
    the ellipse's size along the minor axis (a near ring's band, widened by the dots and the motion):
    the hollow test looked out to 0.4 and found the band there. It now looks within half the hole the
    band's own thickness leaves; a band wider than the minor semi-axis leaves none and is no ring."""
    ev = _events(rng, _square(rng, _ring(160, 120, 36, 8, width=width_px), 40.0))
    found = find_ring(ev, 0, RingSettings(), _model())
    assert (_at(found.candidates, 160, 120).verdict == RING) is is_ring
    assert (found.ring is not None) is is_ring


def test_a_ring_whose_edges_straddle_frames_passes_the_band_as_runs_of_frames(rng):
    """A bright ring's edge lasts ~3 ms (10 events per pixel); starting 2.5 ms into a 4 ms frame, most
    edges set two frames, so the papers' frame count puts its pixels above 55 Hz and nothing passes
    (the far ring of the steep e2e scene: 10-15 frames of 20). Counted as runs of frames
    (``frame_runs``), each edge is one change of the pixel and the ring is found at 40 Hz."""
    ev = _events(rng, _square(rng, _ring(160, 120, 20, 6, width=1.0), 40.0, phase=0.2, per_edge=10))
    assert find_ring(ev, 0, RingSettings(frame_runs=False), _model()).ring is None
    found = find_ring(ev, 0, RingSettings(frame_runs=True), _model())
    assert found.ring is not None and abs(found.candidates[found.ring_index].freq_hz - 40.0) < 0.4
    np.testing.assert_allclose(found.ring.centroid_xy, [160, 120], atol=1.5)


def _hot_pixel(rng, x, y, n=6):
    """A hot pixel: n events at random times over the window, of either polarity."""
    t = np.sort(rng.choice(np.arange(0, WINDOW_US, 5_000), n, replace=False) + rng.uniform(0, 2_000, n))
    return [t, np.full(n, x), np.full(n, y), rng.integers(0, 2, n)]


def test_a_hot_pixel_beside_the_ring_stays_out_of_its_group(rng):
    """With ``frame_runs`` a hot pixel's 6 changes in 20 frames (37.5 Hz) pass the band; it measures no
    frequency (undetermined) and lies within ``group_gap_px`` of the ring's box (the 10 m steep scene's
    (435, 334) beside the ring, which then failed the shape test or moved its pose). It is off the
    ring's band, so it is not one of the ring's dots: the ring's candidate is the ring alone."""
    ring_xy = _ring(160, 120, 20, 7, width=1.5)
    ev = _events(rng, _square(rng, ring_xy, 40.0), _hot_pixel(rng, 134, 104))
    found = find_ring(ev, 0, RingSettings(frame_runs=True), _model())
    assert found.ring is not None
    ring = found.candidates[found.ring_index]
    assert len(ring.members) == 1 and ring.bbox[0] > 134 - 1
    assert any(c.verdict == UNDETERMINED for c in _near(found.candidates, 134, 104))


def test_far_ring_dots_on_the_band_still_join_it(rng):
    """The gate keeps an undetermined component that lies on the ring's band: the ring less its right
    end, and there a sparse dot with no frequency of its own (a far ring's dot) joins the candidate."""
    ring_xy = _ring(160, 120, 40, 22, width=1.5)
    ev = _events(rng, _square(rng, ring_xy[ring_xy[:, 0] < 190], 40.0), _hot_pixel(rng, 200, 120))
    found = find_ring(ev, 0, RingSettings(frame_runs=True), _model())
    assert found.ring is not None
    assert len(found.candidates[found.ring_index].members) == 2


def test_stray_events_between_the_edges_do_not_chain_a_near_rings_bursts(rng):
    """A near ring's component of 2000 pixels holds 1-4 stray events per ms between its edges (the 3 m
    scene's first window with ``frame_runs``): at a fixed floor of 3 events within +-burst_us they chain
    one edge's burst to the next and the component measured no frequency. Its quiet-time rate
    (``burst_floor``) puts the floor above them."""
    ring_xy = _ring(160, 120, 100, 60, width=3.0)
    t, x, y, p = _square(rng, ring_xy, 40.0, per_edge=3)
    n = 2 * 80 * 2  # 2 per ms of each polarity
    pick = rng.integers(0, len(ring_xy), n)
    t = np.concatenate([t, rng.uniform(0, WINDOW_US, n)])
    x, y = np.concatenate([x, ring_xy[pick, 0]]), np.concatenate([y, ring_xy[pick, 1]])
    p = np.concatenate([p, np.arange(n) % 2])
    keep = (t >= 0) & (t < WINDOW_US)
    order = np.argsort(t[keep], kind="stable")
    ev = Events.from_arrays(np.floor(t[keep][order]).astype(np.int64), x[keep][order], y[keep][order],
                            p[keep][order])
    freq, _ = component_frequency(ev, 0, np.ones(len(ev), np.int32), 1, RingSettings(), 40.0)
    assert abs(freq[0] - 40.0) < 0.4


def test_one_vetoed_pixel_at_the_centre_is_not_a_beacon(rng):
    """A pixel at a moving band's inner edge that sees only some of the ring's edges measures a steady
    rate just off the ring's (41.8 Hz at 10 m) and is vetoed; at the ring's centre it gave the window no
    ring (the 10 m steep scene's windows 16, 23, ``frame_runs``). With ``min_centre_veto_px: 2`` one pixel
    is not a beacon and the ring is found; a beacon disc there still gives none
    (test_ring_centred_on_a_rejected_beacon_gives_no_ring)."""
    ring_xy = _ring(160, 120, 40, 25)
    ev = _events(rng, _square(rng, ring_xy, 40.0), _square(rng, np.array([[160, 120]]), 43.0, phase=0.1))
    found = find_ring(ev, 0, RingSettings(min_centre_veto_px=2), _model())
    assert found.ring is not None
    assert find_ring(ev, 0, RingSettings(min_centre_veto_px=1), _model()).ring is None
