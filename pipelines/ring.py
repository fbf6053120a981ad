"""Ring-marker pipeline (ring-marker-localization*.txt): one pose per output window.

Per window of ``window_frames`` binary event frames of ``frame_us`` (papers: 20 x 4 ms):
1. temporal band-pass (Algorithm 1 lines 1-8): a pixel with n events in W frames blinks at
   ``f = N n / (2 W)`` Hz; keep pixels with ``f_lo_hz <= f <= f_hi_hz``;
2. pixel veto: a band-passed pixel whose own burst intervals (``pixel_frequency``) give a steady
   frequency off the ring's is dropped (a static beacon's pixels, so dilation cannot join them to
   the ring's); clean-up (Algorithm 1 lines 11-12, Sec. III-B): median filter, erosion, dilation,
   which also closes the gaps between the ring's LEDs;
3. candidates (``evproc.pipelines.ring_candidates``): frequency from event times (a component
   that measures none, e.g. a ring passing over a beacon, again from its pixels at the ring's
   rate: ``remeasure_mixed``), grouping of dots, ring shape; the valid one with most events is
   the ring (the papers took the largest component); its band-passed pixels are the ring pixels;
4. motion compensation (``evproc.pipelines.ring_motion``): the ring's events moved along its image
   velocity (burst centroids) to the window's mid time give the ring's pixels and their counts;
5. key points X_L, X_R, Y_T, Y_B (extreme ring pixels) -> position by the papers' eq. (1)-(8) and
   roll/pitch by eq. (9)-(15) (``method: papers``), or an ellipse fitted to the ring pixels ->
   exact circle pose from the conic with the known diameter (``method: conic``), the two-fold
   ambiguity resolved by the normal closest to ``prior_normal_cam``;
The papers' post-processing that drops detections jumping too far from the previous one is the
outlier gate of :mod:`evproc.pipelines.temporal`, applied after the chunks are merged.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from evproc.errors import PipelineError
from evproc.events import Events
from evproc.kernels._static import bucket_size, pad_events
from evproc.kernels.bandpass import BandpassSettings, band_pass
from evproc.kernels.camera import Camera
from evproc.kernels.components import LabelSettings, component_stats, label_pixels
from evproc.kernels.counting import CountSettings, count_windows, dense_mask, event_slots
from evproc.kernels.frequency import pixel_frequency
from evproc.kernels.morphology import MorphologySettings, clean_mask
from evproc.pipelines.ring_candidates import classify, component_frequency, interval_settings
from evproc.pipelines.ring_motion import burst_velocity, compensated_image
from evproc.pipelines.ring_pose import ellipse_conic
from evproc.pipelines.settings import RingSettings
from evproc.pipelines.windows import build_table, empty_pose_row, iter_window_events, steps_us


@dataclass(frozen=True)
class RingModel:
    """Camera and ring geometry."""

    camera: Camera
    """Camera model of the recording."""
    diameter_m: float
    """Ring diameter, m."""
    freq_hz: float
    """Ring blink frequency, Hz."""
    normal_body: np.ndarray
    """(3,) ring-plane normal in the body frame."""
    center_body_m: np.ndarray
    """(3,) ring centre in the body frame, m."""


def model_from_marker(camera: Camera, marker) -> RingModel:
    """The ring of a ``ring`` marker (evproc.sim.marker.Marker)."""
    ring = marker.ring
    return RingModel(camera=camera, diameter_m=float(ring.diameter_m), freq_hz=float(ring.freq_hz),
                     normal_body=np.asarray(ring.normal, float), center_body_m=np.asarray(ring.center_m, float))


def window_us_step(settings: RingSettings) -> tuple[int, int]:
    """(window_us, step_us) of the output grid."""
    return settings.frame_us * settings.window_frames, steps_us(settings.output_hz, "ring")


def validate(settings: RingSettings, model: RingModel) -> None:
    """Raise PipelineError on settings that cannot see this ring."""
    s = settings
    window_us, _ = window_us_step(s)
    if s.frame_us <= 0 or s.window_frames <= 0:
        raise PipelineError(f"ring.frame_us and ring.window_frames must be > 0, got {s.frame_us}, {s.window_frames}")
    if not s.f_lo_hz < model.freq_hz < s.f_hi_hz:
        raise PipelineError(f"ring: the ring blinks at {model.freq_hz} Hz, outside the band "
                            f"[{s.f_lo_hz}, {s.f_hi_hz}] Hz")
    # Binary frames must resolve every edge: a frame shorter than half a period (papers: sample at
    # >= 4x the blink rate, ring-marker-localization.txt Sec. III-A).
    if s.frame_us * 4 * model.freq_hz > 1e6 * 1.0001:
        raise PipelineError(f"ring.frame_us {s.frame_us} us is longer than a quarter period of the "
                            f"{model.freq_hz} Hz ring")
    if window_us * model.freq_hz * 1e-6 < 1:
        raise PipelineError(f"ring: a window of {window_us} us holds less than one ring period")
    prior = np.asarray(s.prior_normal_cam, dtype=np.float64)
    if prior.shape != (3,) or not np.linalg.norm(prior) > 0:
        raise PipelineError(f"ring.prior_normal_cam must be a non-zero 3-vector, got {s.prior_normal_cam!r}")
    if s.method not in ("conic", "papers"):
        raise PipelineError(f"ring.method must be 'conic' or 'papers', got {s.method!r}")
    if s.papers_key_points not in ("auto", "tips"):
        raise PipelineError(f"ring.papers_key_points must be 'auto' or 'tips', got {s.papers_key_points!r}")
    if s.conic_scale not in ("auto", "tips", "plane"):
        raise PipelineError(f"ring.conic_scale must be 'auto', 'tips' or 'plane', got {s.conic_scale!r}")
    if not s.min_compensated_edges > 0:
        raise PipelineError(f"ring.min_compensated_edges must be > 0, got {s.min_compensated_edges}")
    if not 0 < s.freq_tolerance < 0.5 or s.min_periods < 1 or s.min_burst_events < 1 or s.burst_us <= 0:
        raise PipelineError(f"ring: freq_tolerance must be in (0, 0.5) and min_periods, min_burst_events, burst_us "
                            f"> 0; got {s.freq_tolerance}, {s.min_periods}, {s.min_burst_events}, {s.burst_us}")
    if not isinstance(s.min_centre_veto_px, int) or s.min_centre_veto_px < 1:
        raise PipelineError(f"ring.min_centre_veto_px must be an integer >= 1, got {s.min_centre_veto_px!r}")
    if not 0 < s.burst_false_alarm < 1:
        raise PipelineError(f"ring.burst_false_alarm must be in (0, 1), got {s.burst_false_alarm}")
    if not 0 < s.min_range_m < s.max_range_m or not 0 < s.hollow_radius < 1 or s.shape_sectors < 4:
        raise PipelineError(f"ring: need 0 < min_range_m < max_range_m, 0 < hollow_radius < 1, shape_sectors >= 4; "
                            f"got {s.min_range_m}, {s.max_range_m}, {s.hollow_radius}, {s.shape_sectors}")
    if not isinstance(s.midline_angles, int) or not (s.midline_angles == 0 or s.midline_angles >= 8):
        raise PipelineError(f"ring.midline_angles must be 0 or an integer >= 8, got {s.midline_angles!r}")


@dataclass(frozen=True)
class RingDetection:
    """The ring found in one window."""

    pixels_xy: np.ndarray
    """(n, 2) band-passed ring pixels (x column, y row), px."""
    left: np.ndarray
    """(2,) X_L: leftmost ring pixel, px."""
    right: np.ndarray
    """(2,) X_R: rightmost ring pixel, px."""
    top: np.ndarray
    """(2,) Y_T: topmost ring pixel, px."""
    bottom: np.ndarray
    """(2,) Y_B: bottommost ring pixel, px."""
    centroid_xy: np.ndarray
    """(2,) event-weighted centroid of the ring pixels, px."""
    area_px: int
    """Cleaned component area, px."""
    n_events: int
    """Binary-frame counts summed over the ring pixels in the window."""
    blink_hz: float
    """Blink frequency of the ring from its event times (burst-to-burst periods), Hz."""
    pixel_events: np.ndarray | None = None
    """(n,) events of each of ``pixels_xy`` in the window (moved events with ``motion_compensation``);
    None: all equal."""
    velocity_px_s: np.ndarray | None = None
    """(2,) image velocity of the ring in the window (``motion_compensation``; then ``pixels_xy`` and the
    key points are those of its events moved to the window's mid time), px/s; None without."""
    band_pixels_xy: np.ndarray | None = None
    """(m, 2) the band-passed ring pixels before motion compensation (``motion_compensation``), px;
    None: ``pixels_xy`` are those."""


@dataclass(frozen=True)
class WindowRing:
    """Everything one window's detection decided: the ring (or None) and every candidate."""

    ring: RingDetection | None
    """The ring, None when no candidate is valid (or its centre lies on a rejected one)."""
    candidates: list
    """All candidates (``evproc.pipelines.ring_candidates.Candidate``)."""
    ring_index: int | None = None
    """Index of the ring among the candidates."""


def remeasure_mixed(ev: Events, t0_us: int, ev_pix: np.ndarray, ev_comp: np.ndarray, freq: np.ndarray,
                    coherence: np.ndarray, passed_map: np.ndarray, pix: np.ndarray, pix_comp: np.ndarray,
                    pix_w: np.ndarray, pix_freq: np.ndarray, settings: RingSettings,
                    freq_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Frequency and coherence of components whose events gave no frequency, again from only their
    pixels at the ring frequency, where those hold most of the component's events.

    A ring passing over a static beacon takes in the pixels where both fire (their bursts interleave,
    so neither the pixel veto nor the component's burst periods see a steady rate): the component
    measures no frequency and was rejected (the ring scene's first window at 3 m). Its own pixels,
    away from the beacon, still blink at the ring's rate.
    """
    s = settings
    n_ev = np.bincount(pix_comp, weights=pix_w, minlength=freq.size + 1)[1:]
    on_pix = np.abs(pix_freq - freq_hz) <= s.freq_tolerance * freq_hz
    on_ev = np.bincount(pix_comp[on_pix], weights=pix_w[on_pix], minlength=freq.size + 1)[1:]
    mixed = (freq == 0) & (n_ev > s.max_dot_events) & (on_ev * 2 > n_ev)
    if not mixed.any():
        return freq, coherence
    ring_pixel = np.zeros(passed_map.size, bool)
    ring_pixel[pix[on_pix & mixed[pix_comp - 1]]] = True
    comp = np.where(ring_pixel[ev_pix], ev_comp, 0)
    f2, c2 = component_frequency(ev, t0_us, comp, freq.size, s, freq_hz)
    return np.where(mixed, f2, freq), np.where(mixed, c2, coherence)


def compensate_ring(ev: Events, t0_us: int, window_us: int, comp_map: np.ndarray, vetoed: np.ndarray, ring,
                    settings: RingSettings, model: RingModel) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The ring's image from its events moved to the window's mid time (``evproc.pipelines.ring_motion``):
    (pixels (m, 2), their moved-event counts (m,), velocity (2,) px/us), or None without a velocity.

    The ring's events are all events in its members' box (grown by the dilation) on pixels of its
    members or of no component, off vetoed pixels: the band-passed pixels miss the ends of the motion.
    A moved pixel is the ring's when it holds at least ``min_compensated_edges`` events per blink edge
    of the window (a pixel the ring covers fires at each edge); stray events do not pile up on one
    moved pixel."""
    s, w, h = settings, model.camera.width, model.camera.height
    members = np.asarray(ring.members)
    grow = s.dilation_px
    x0, y0 = max(int(ring.bbox[0]) - grow, 0), max(int(ring.bbox[1]) - grow, 0)
    x1, y1 = min(int(ring.bbox[2]) + grow, w - 1), min(int(ring.bbox[3]) + grow, h - 1)
    allowed = np.isin(comp_map, members) | (comp_map == 0)
    allowed &= ~vetoed.reshape(-1)
    ex, ey = ev.x.astype(np.int64), ev.y.astype(np.int64)
    sel = (ex >= x0) & (ex <= x1) & (ey >= y0) & (ey <= y1)
    sel[sel] = allowed[ey[sel] * w + ex[sel]]
    t = (ev.t[sel] - t0_us).astype(np.float64)
    x, y = ex[sel].astype(np.float64), ey[sel].astype(np.float64)
    velocity = burst_velocity(t, x, y, model.freq_hz)
    if velocity is None:
        return None
    n_edges = 2.0 * model.freq_hz * window_us * 1e-6
    xy, counts = compensated_image(t, x, y, velocity, 0.5 * window_us, w, h,
                                   max(int(np.ceil(s.min_compensated_edges * n_edges)), 1))
    if xy.shape[0] < 5:
        return None
    return xy, counts, velocity


def find_ring(ev: Events, t0_us: int, settings: RingSettings, model: RingModel,
              previous_xy: np.ndarray | None = None) -> WindowRing:
    """Band-pass -> clean-up -> components -> event-time frequency and ring shape -> the ring.

    ``previous_xy``: the previous window's ring centroid (px), or None after a window without a ring
    (then the valid candidate with most events is taken: re-acquisition)."""
    s, cam = settings, model.camera
    w, h = cam.width, cam.height
    window_us, _ = window_us_step(s)
    none = WindowRing(None, [])
    chunk = pad_events(ev.t - t0_us, ev.x, ev.y, ev.p, min_size=s.min_bucket_events)
    counts = count_windows(chunk, CountSettings.from_frames(w, h, frame_us=s.frame_us, window_frames=s.window_frames,
                                                            n_windows=1, max_pixels=s.max_pixels, frame_binary=True,
                                                            frame_runs=s.frame_runs))
    passed = band_pass(counts.both[0], window_us, BandpassSettings(f_lo_hz=s.f_lo_hz, f_hi_hz=s.f_hi_hz))
    passed = passed & counts.valid
    # Pixel veto: a band-passed pixel whose own burst intervals give a steady frequency off the
    # ring's (a static beacon's, a lamp's) is dropped before the dilation can join it to the ring.
    slot = event_slots(chunk, counts.pixel_ids, w, h)
    pix_f, _ = pixel_frequency(chunk, slot, interval_settings(s, model.freq_hz, 2.0), max_pixels=s.max_pixels)
    off_freq = (pix_f > 0) & (jnp.abs(pix_f - model.freq_hz) > s.freq_tolerance * model.freq_hz)
    passed = passed & ~off_freq
    vetoed = np.asarray(dense_mask((off_freq & counts.valid)[None], counts.pixel_ids, w, h))[0]
    dense = dense_mask(passed[None], counts.pixel_ids, w, h)
    cleaned = np.asarray(clean_mask(dense, MorphologySettings(median_px=s.median_px, erosion_px=s.erosion_px,
                                                              dilation_px=s.dilation_px)))[0]
    ids = np.flatnonzero(cleaned.reshape(-1)).astype(np.int32)
    if ids.size < s.min_area_px:
        return none
    size = bucket_size(ids.size, min_size=s.max_pixels)
    padded = np.full(size, w * h, np.int32)
    padded[:ids.size] = ids
    lab = label_pixels(padded, padded < w * h, w, h, LabelSettings(connectivity=8, max_components=s.max_components))
    labels = np.asarray(lab.labels)[:ids.size]
    stats = component_stats(padded, lab.labels, jnp.ones(size, jnp.int32), w, h, s.max_components)
    area = np.asarray(stats.area_px)
    n_comp = int(min(int(lab.n_components), s.max_components))
    # Each band-passed active pixel takes the label of the cleaned component it lies in (dilation
    # only joins them); its events are the component's events.
    comp_map = np.zeros(w * h, np.int32)
    comp_map[ids] = labels
    act = np.asarray(counts.pixel_ids)
    sel = np.asarray(passed) & (act < w * h)
    pix = act[sel]
    pix_comp = comp_map[pix]
    small = np.isin(pix_comp, np.flatnonzero(area < s.min_area_px) + 1)
    inside = (pix_comp > 0) & ~small
    pix, pix_comp = pix[inside], pix_comp[inside]
    if pix.size < 5:
        return none
    pix_w = np.asarray(counts.both[0])[sel][inside].astype(np.float64)
    passed_map = np.zeros(w * h, np.int32)
    passed_map[pix] = pix_comp
    ev_pix = ev.y.astype(np.int64) * w + ev.x.astype(np.int64)
    ev_comp = passed_map[ev_pix]
    freq, coherence = component_frequency(ev, t0_us, ev_comp, n_comp, s, model.freq_hz)
    freq, coherence = remeasure_mixed(ev, t0_us, ev_pix, ev_comp, freq, coherence, passed_map, pix, pix_comp, pix_w,
                                      np.asarray(pix_f)[sel][inside], s, model.freq_hz)
    xy_all = np.stack([(pix % w).astype(np.float64), (pix // w).astype(np.float64)], axis=1)
    f_px = float(np.asarray(cam.params)[0]) if cam.model != "omni" else cam.width / np.pi
    cands, best = classify(xy_all, pix_comp, pix_w, {"bbox": np.asarray(stats.bbox)[:n_comp],
                                                      "area_px": area[:n_comp]}, freq, coherence,
                           np.asarray(dense)[0], s, f_px, model, previous_xy)
    if best is None:
        return WindowRing(None, cands)
    ring = cands[best]
    # A ring centred on vetoed pixels (a beacon behind the ring) gives no ring, as on a rejected candidate.
    # One vetoed pixel there is not a source: a pixel at a moving band's inner edge sees only some of
    # its edges, and their intervals can measure a steady rate just off the ring's (41.8 Hz at 10 m).
    q = ellipse_conic(xy_all[np.isin(pix_comp, ring.members)])
    if q is not None:
        cx, cy = np.round(np.linalg.solve(q[:2, :2], -q[:2, 2])).astype(int)
        if vetoed[max(cy - 1, 0):cy + 2, max(cx - 1, 0):cx + 2].sum() >= s.min_centre_veto_px:
            return WindowRing(None, cands)
    mine = np.isin(pix_comp, ring.members)
    xy, weights = xy_all[mine], pix_w[mine]
    band_xy = xy
    velocity = None
    if s.motion_compensation:
        moved = compensate_ring(ev, t0_us, window_us, comp_map, vetoed, ring, s, model)
        if moved is not None:
            xy, weights, velocity = moved
    x, y = xy[:, 0], xy[:, 1]
    # Extreme points with the kernels' tie-break (components.py): smaller other coordinate wins.
    left = xy[np.lexsort((y, x))[0]]
    right = xy[np.lexsort((y, -x))[0]]
    top = xy[np.lexsort((x, y))[0]]
    bottom = xy[np.lexsort((x, -y))[0]]
    det = RingDetection(xy, left, right, top, bottom, np.average(xy, axis=0, weights=weights), ring.area_px,
                        int(weights.sum()), ring.freq_hz, pixel_events=weights,
                        velocity_px_s=None if velocity is None else 1e6 * velocity,
                        band_pixels_xy=None if velocity is None else band_xy)
    return WindowRing(det, cands, best)


def detect_ring(ev: Events, t0_us: int, settings: RingSettings, model: RingModel) -> RingDetection | None:
    """The ring of one window (None if no candidate is valid); see :func:`find_ring`."""
    return find_ring(ev, t0_us, settings, model).ring


def process_chunk(events: Events, *, t0_us: int, n_windows: int, settings: RingSettings,
                  model: RingModel) -> dict[str, np.ndarray]:
    """Poses and ring detections of the windows ``t0_us + k * step_us``, k < n_windows."""
    from evproc.pipelines.ring_pose import ring_pose

    window_us, step_us = window_us_step(settings)
    pose_rows, blob_rows = [], []
    previous_xy = None
    for _, t0, ev in iter_window_events(events, t0_us=t0_us, n_windows=n_windows, window_us=window_us,
                                        step_us=step_us):
        row = empty_pose_row(t0, window_us)
        pose_rows.append(row)
        found = find_ring(ev, t0, settings, model, previous_xy) if len(ev) else WindowRing(None, [])
        previous_xy = found.ring.centroid_xy if found.ring is not None else None
        # Every candidate is a blob row: the ring led_id 0, the rejected ones -1 (with their frequency).
        for i, c in enumerate(found.candidates):
            is_ring = i == found.ring_index
            xy = found.ring.centroid_xy if is_ring else c.centroid_xy
            blob_rows.append(dict(t_us=row["t_us"], window=t0 // step_us, cam=0, x_px=xy[0], y_px=xy[1],
                                  area_px=c.area_px, n_events=c.n_events, freq_hz=c.freq_hz, snr=np.nan,
                                  led_id=0 if is_ring else -1))
        det = found.ring
        if det is None:
            continue
        pose = ring_pose(det, settings, model)
        if pose is not None:
            row.update(pose)
            row.update(leds_used="ring", n_leds=0, valid=True)
    return build_table(pose_rows, blob_rows)
