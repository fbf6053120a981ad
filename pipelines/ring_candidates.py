"""Ring candidates of one window: which band-passed components are the ring, and which are not.

The papers' frame band-pass (Algorithm 1) cannot tell a 100/120 Hz mains lamp from the 40 Hz ring:
sampled by 4 ms binary frames its count aliases into the band. So each cleaned component is
measured again at event resolution, and the survivors are scored as rings:
1. frequency: the component's events (of its band-passed pixels) are one "pixel" of the
   constellation pipeline's interval estimator (``kernels.frequency.pixel_frequency``): its ON
   and OFF bursts, one per edge of the whole component, give period samples and their median the
   blink frequency, first with periods within 2x of the ring's (an edge's burst of a near ring
   lasts up to half a period), then, where that finds none, within 4x (a lamp measures 100/120 Hz;
   isolated noise events, which would start bursts of
   their own, are dropped first: see ``burst_us``); ``tone_bank``'s coherence at the ring frequency
   (|S(f)|^2 / n^2) confirms that the events follow one square wave. A component within
   ``freq_tolerance`` is at the ring frequency; a sparse one (<= ``max_dot_events``) without a
   frequency is undetermined; every other one is rejected;
2. grouping: components at the ring frequency and undetermined ones whose boxes lie within
   ``group_gap_px`` form one candidate (far away the ring is separate dots); a group needs most of
   its events in ring-frequency components; where those outline a ring by themselves, an
   undetermined one joins only if it lies on their ellipse (``on_ellipse``: a hot pixel beside the
   ring does not);
3. shape (``kernels.ring_score``): an ellipse fitted to the group's pixels must fit them (RMS
   Sampson distance over the major semi-axis), be hollow (few band-passed pixels inside the
   ellipse shrunk to ``hollow_radius``, or to half the hole the band's own thickness leaves
   where that is smaller; checked when the minor semi-axis is at least ``min_hollow_px`` and
   ``min_hollow_aspect`` of the major one, where a hole can show) and fill most angular sectors,
   and its size must put the ring of the known diameter between ``min_range_m`` and ``max_range_m``;
4. the ring is the valid candidate with the most events (or the one nearest the previous window's
   ring, within ``track_gate_px``). If its ellipse centre lies on a
   rejected component (e.g. the ring passes over a lamp), the window gives no ring: its pixels
   may be mixed with the lamp's.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from evproc.events import Events
from evproc.kernels._static import bucket_size, pad_events
from evproc.kernels.frequency import IntervalSettings, pixel_frequency, tone_bank
from evproc.kernels.ring_score import inner_coverage, ring_shape
from evproc.pipelines.ring_pose import ellipse_conic, unit_frame
from evproc.pipelines.settings import RingSettings

RING, REJECTED_FREQUENCY, REJECTED_SHAPE, UNDETERMINED = 0, 1, 2, 3
"""Candidate verdicts (``Candidate.verdict``)."""


@dataclass(frozen=True)
class Candidate:
    """One component or group of a window and what was decided about it."""

    members: np.ndarray
    """(k,) component labels (1-based) it is made of."""
    centroid_xy: np.ndarray
    """(2,) event-weighted centroid, px."""
    bbox: np.ndarray
    """(4,) x_min, y_min, x_max, y_max, px (inclusive)."""
    area_px: int
    """Cleaned area of its components, px."""
    n_events: int
    """Events of its band-passed pixels."""
    freq_hz: float
    """Blink frequency from event times (0: too few bursts), Hz."""
    verdict: int
    """RING, REJECTED_FREQUENCY, REJECTED_SHAPE or UNDETERMINED."""


def interval_settings(settings: RingSettings, freq_hz: float, span: float) -> IntervalSettings:
    """Interval estimator for candidates: periods from 1/span to span times the ring's.

    Events of one candidate closer than half the shortest period form one burst, so a narrow span
    (2) keeps the long bursts of a near, bright ring whole, and a wide one (4) resolves a lamp.
    """
    return IntervalSettings(min_freq_hz=freq_hz / span, max_freq_hz=freq_hz * span, tolerance=settings.freq_tolerance,
                            min_periods=settings.min_periods)


def poisson_upper(mean: np.ndarray, false_alarm: float) -> np.ndarray:
    """Least k (int) with P(X >= k) <= false_alarm for X ~ Poisson(mean), per entry of mean (M,)."""
    mean = np.asarray(mean, np.float64)
    k = np.arange(int(np.max(mean, initial=0.0) + 10 * np.sqrt(np.max(mean, initial=0.0)) + 20))
    log_pmf = k[None] * np.log(np.maximum(mean[:, None], 1e-300)) - mean[:, None] - np.cumsum(
        np.log(np.maximum(k, 1)))[None]
    cdf_below = np.cumsum(np.exp(log_pmf), axis=1) - np.exp(log_pmf)  # P(X < k)
    return np.argmax(1.0 - cdf_below <= false_alarm, axis=1)


def burst_floor(series: np.ndarray, t_rel_us: np.ndarray, n_series: int, settings: RingSettings) -> np.ndarray:
    """Events an event's +-burst_us must hold (of its component and polarity, ``series`` (N,) in
    [0, n_series)) for it to be an edge's, per series (n_series,) int.

    At least ``min_burst_events``; above that, the count a series' background reaches with chance
    ``burst_false_alarm``: Poisson with the series' median events per 2 burst_us over the window (a
    50 % square wave's edges and their tails fill less than half of each period, so the median is
    a quiet stretch's rate). A near ring's component of 2000 pixels holds 1-4 stray events per ms
    between its edges, which chain one edge's burst to the next at a fixed floor of 3.
    """
    s = settings
    span = 2 * s.burst_us
    n_bins = int(np.max(t_rel_us, initial=0) // span) + 1
    per_bin = np.bincount(series * n_bins + t_rel_us // span, minlength=n_series * n_bins).reshape(n_series, n_bins)
    return np.maximum(poisson_upper(np.median(per_bin, axis=1), s.burst_false_alarm), s.min_burst_events)


def component_frequency(ev: Events, t0_us: int, comp: np.ndarray, n_comp: int, settings: RingSettings,
                        freq_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(freq_hz (K,), coherence (K,)) of components 1..K from the events ``comp`` (N,) assigns them."""
    keep = np.flatnonzero(comp > 0)
    # A component's background-activity events fall between its bursts and would start bursts of
    # their own (a chain of them closer than half a period joins one edge's burst to the next);
    # keep the events with at least the burst floor of the same component and polarity within
    # +-burst_us (an edge's events gather there, isolated noise does not).
    series = comp[keep].astype(np.int64) * 2 + ev.p[keep]
    key = series << 32 | (ev.t[keep] - t0_us)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    near = np.searchsorted(ks, ks + settings.burst_us, side="right") - np.searchsorted(ks, ks - settings.burst_us)
    floor = burst_floor(series, ev.t[keep] - t0_us, 2 * (n_comp + 1), settings)
    keep = np.sort(keep[order[near >= floor[series[order]]]])
    size = bucket_size(keep.size, min_size=settings.min_freq_events)
    chunk = pad_events(ev.t[keep] - t0_us, ev.x[keep], ev.y[keep], ev.p[keep], size=size)
    seg = np.zeros(size, np.int32)
    seg[:keep.size] = comp[keep]
    m = settings.max_components
    slot = np.where(seg > 0, seg - 1, m).astype(np.int32)
    f_near, _ = pixel_frequency(chunk, jnp.asarray(slot), interval_settings(settings, freq_hz, 2.0), max_pixels=m)
    f_wide, _ = pixel_frequency(chunk, jnp.asarray(slot), interval_settings(settings, freq_hz, 4.0), max_pixels=m)
    f = np.where(np.asarray(f_near) > 0, np.asarray(f_near), np.asarray(f_wide))
    _, coherence, _ = tone_bank(chunk, jnp.asarray(seg), jnp.asarray([freq_hz]), m)
    return np.asarray(f)[:n_comp], np.asarray(coherence)[:n_comp, 0]


def _groups(boxes: np.ndarray, gap_px: float) -> list[np.ndarray]:
    """Single-linkage groups (lists of row indices) of boxes (k, 4) whose gap is <= gap_px."""
    k = len(boxes)
    parent = np.arange(k)

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    dx = np.maximum(boxes[:, None, 0] - boxes[None, :, 2], boxes[None, :, 0] - boxes[:, None, 2])
    dy = np.maximum(boxes[:, None, 1] - boxes[None, :, 3], boxes[None, :, 1] - boxes[:, None, 3])
    near = np.maximum(dx, dy) <= gap_px
    for i, j in zip(*np.nonzero(np.triu(near, 1))):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([root(i) for i in range(k)])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]


def shape_ok(xy: np.ndarray, passed: np.ndarray, settings: RingSettings, f_px: float, diameter_m: float) -> bool:
    """Whether pixels (n, 2) look like the ring: ellipse fit, hollow, filled, plausible size.

    ``passed`` (H, W) bool is the window's band-passed pixel image (the hollow test reads it).
    """
    s = settings
    if len(xy) < max(s.min_area_px // 4, 6):
        return False
    q = ellipse_conic(xy)
    if q is None:
        return False
    size = bucket_size(len(xy), min_size=256)
    pts = np.zeros((size, 2))
    pts[:len(xy)] = xy
    conic = jnp.asarray([q[0, 0], 2 * q[0, 1], q[1, 1], 2 * q[0, 2], 2 * q[1, 2], q[2, 2]])
    sh = ring_shape(jnp.asarray(pts), jnp.arange(size) < len(xy), conic, n_sectors=s.shape_sectors)
    major, minor = float(sh.major_px), float(sh.minor_px)
    if not (np.isfinite(major) and np.isfinite(minor)) or major < s.min_radius_px:
        return False
    range_m = f_px * 0.5 * diameter_m / major  # the major axis is the ring's diameter seen face-on
    if not s.min_range_m <= range_m <= s.max_range_m:
        return False
    if float(sh.residual) > s.max_fit_residual + s.fit_blur_px / major or float(sh.fill) < s.min_sector_fill:
        return False
    if minor < s.min_hollow_px or minor < s.min_hollow_aspect * major:
        return True
    # The hole of a band of pixel thickness t (its pixels over the ellipse's perimeter, Ramanujan's
    # approximation) reaches 1 - t / (2 minor) of the ellipse's size along the minor axis; the test
    # looks within half of that (the fitted centre moves where the body hides part of the band), at
    # most hollow_radius. A solid blob (fit ~0.7 of its radius, t ~ minor) still fills what is tested.
    ecc = ((major - minor) / (major + minor)) ** 2
    perimeter = np.pi * (major + minor) * (1 + 3 * ecc / (10 + np.sqrt(4 - 3 * ecc)))
    shrink = min(s.hollow_radius, 0.5 * (1.0 - 0.5 * len(xy) / perimeter / minor))
    if not shrink > 0:
        return False
    # The pixels of the shrunk ellipse's bounding box, padded to a bucket (a few compiled sizes).
    cx, cy = (float(c) for c in np.asarray(sh.centre))
    r = shrink * major
    h, w = passed.shape
    x0, x1 = max(int(np.floor(cx - r)), 0), min(int(np.ceil(cx + r)), w - 1)
    y0, y1 = max(int(np.floor(cy - r)), 0), min(int(np.ceil(cy + r)), h - 1)
    if x1 < x0 or y1 < y0:
        return False
    gy, gx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    n = gx.size
    g = bucket_size(n, min_size=256)
    grid = np.zeros((g, 2))
    grid[:n, 0], grid[:n, 1] = gx.ravel(), gy.ravel()
    is_set = np.zeros(g, bool)
    is_set[:n] = passed[y0:y1 + 1, x0:x1 + 1].ravel()
    cover = float(inner_coverage(jnp.asarray(grid), jnp.asarray(is_set), jnp.arange(g) < n, conic, shrink))
    return np.isfinite(cover) and cover <= s.max_hollow_fill


def on_ellipse(members: np.ndarray, on_freq: np.ndarray, pix_xy: np.ndarray, pix_comp: np.ndarray,
               settings: RingSettings) -> np.ndarray:
    """The group's members (0-based labels) less its undetermined ones that lie off the band of its
    ring-frequency members, where those outline a ring by themselves (at least ``min_area_px`` pixels
    filling ``min_sector_fill`` of the sectors about their ellipse): a far ring's dots lie on its LED circle, a hot pixel or a passing
    sparse source beside the ring does not.

    With the ring-frequency pixels mapped by their ellipse to the unit circle (the band then spans
    radii [lo, hi] about 1), a member is on the band when its pixels' median radius lies within
    [lo, hi] widened by ``fit_blur_px`` over the minor semi-axis (the widest a pixel of blur can be
    in that frame)."""
    s = settings
    und = members[~on_freq[members]]
    if und.size == 0:
        return members
    ring_xy = pix_xy[np.isin(pix_comp, members[on_freq[members]] + 1)]
    # An arc of a few dots fits a small ellipse of its own that its other dots lie off: the ring-frequency
    # pixels must make a ring component by themselves (min_area_px; the 20 m scene's 13-pixel arc by frames).
    frame = unit_frame(ring_xy) if len(ring_xy) >= max(s.min_area_px, 6) else None
    if frame is None:
        return members
    centre, to_unit = frame
    u = (ring_xy - centre) @ to_unit
    sector = np.floor((np.arctan2(u[:, 1], u[:, 0]) + np.pi) / (2 * np.pi) * s.shape_sectors).astype(np.int64)
    if not np.unique(sector % s.shape_sectors).size >= s.min_sector_fill * s.shape_sectors:
        return members
    r_ring = np.hypot(u[:, 0], u[:, 1])
    margin = s.fit_blur_px * float(np.max(np.linalg.norm(to_unit, axis=0)))  # px over the minor semi-axis
    lo, hi = float(r_ring.min()) - margin, float(r_ring.max()) + margin
    keep = [i for i in und if lo <= float(np.median(np.hypot(*((pix_xy[pix_comp == i + 1] - centre) @ to_unit).T)))
            <= hi]
    return np.concatenate([members[on_freq[members]], np.asarray(keep, members.dtype)])


def classify(pix_xy: np.ndarray, pix_comp: np.ndarray, pix_w: np.ndarray, stats: dict, freq: np.ndarray,
             coherence: np.ndarray, passed: np.ndarray, settings: RingSettings, f_px: float,
             model, previous_xy: np.ndarray | None = None) -> tuple[list[Candidate], int | None]:
    """Candidates of one window and the index of the ring among them (None: no valid ring).

    The ring is the valid candidate with most events, or, given the previous window's ring centre
    ``previous_xy`` (2,) px, the valid one nearest it within ``track_gate_px`` where there is one
    (the ring stays the one tracked while a larger valid look-alike is in view).

    pix_xy (n, 2), pix_comp (n,) 1-based label, pix_w (n,) counts of the band-passed pixels in
    components; stats: numpy arrays of ``component_stats`` (area_px, bbox); freq, coherence (K,);
    passed (H, W) bool band-passed image.
    """
    s = settings
    k = len(freq)
    n_ev = np.bincount(pix_comp, weights=pix_w, minlength=k + 1)[1:]
    on_freq = (np.abs(freq - model.freq_hz) <= s.freq_tolerance * model.freq_hz) & (coherence >= s.min_coherence)
    undetermined = (freq == 0) & (n_ev > 0) & (n_ev <= s.max_dot_events)
    out: list[Candidate] = []

    def add(members, freq_hz, verdict):
        sel = np.isin(pix_comp, members + 1)
        w = pix_w[sel]
        box = stats["bbox"][members]
        out.append(Candidate(members + 1, np.average(pix_xy[sel], axis=0, weights=w) if w.sum() > 0
                             else np.full(2, np.nan), np.array([box[:, 0].min(), box[:, 1].min(), box[:, 2].max(),
                                                                box[:, 3].max()]),
                             int(stats["area_px"][members].sum()), int(w.sum()), float(freq_hz), verdict))

    for i in np.flatnonzero((n_ev > 0) & ~on_freq & ~undetermined):
        add(np.array([i]), freq[i], REJECTED_FREQUENCY)
    rejected = list(range(len(out)))
    cand = np.flatnonzero(on_freq | undetermined)
    best, best_events = None, -1
    for g in _groups(stats["bbox"][cand], s.group_gap_px) if cand.size else []:
        members = cand[g]
        ring_events = n_ev[members][on_freq[members]].sum()
        if ring_events * 2 <= n_ev[members].sum():
            for i in members:
                add(np.array([i]), freq[i], UNDETERMINED)
            continue
        kept = on_ellipse(members, on_freq, pix_xy, pix_comp, s)
        for i in np.setdiff1d(members, kept):
            add(np.array([i]), freq[i], UNDETERMINED)
        members = kept
        f_group = float(np.average(freq[members][on_freq[members]], weights=n_ev[members][on_freq[members]]))
        ok = shape_ok(pix_xy[np.isin(pix_comp, members + 1)], passed, s, f_px, model.diameter_m)
        add(members, f_group, RING if ok else REJECTED_SHAPE)
        if ok and out[-1].n_events > best_events:
            best, best_events = len(out) - 1, out[-1].n_events
        elif not ok:
            rejected.append(len(out) - 1)
    if best is not None and previous_xy is not None and s.track_gate_px > 0:
        valid = [i for i, c in enumerate(out) if c.verdict == RING]
        dist = [float(np.hypot(*(out[i].centroid_xy - previous_xy))) for i in valid]
        if min(dist) <= s.track_gate_px:
            best = valid[int(np.argmin(dist))]
    if best is not None:
        q = ellipse_conic(pix_xy[np.isin(pix_comp, out[best].members)])
        centre = np.linalg.solve(q[:2, :2], -q[:2, 2]) if q is not None else out[best].centroid_xy
        for r in rejected:
            x0, y0, x1, y1 = out[r].bbox
            if x0 - 0.5 <= centre[0] <= x1 + 0.5 and y0 - 0.5 <= centre[1] <= y1 + 0.5:
                return out, None
    return out, best
