"""LED-constellation pipeline (thesis, UVDAR): blinking blobs -> LED identity by frequency -> pose.

Per output window (see :mod:`evproc.pipelines.windows`):
1. per-pixel blink frequency from same-polarity inter-burst intervals (``pixel_frequency``), and
   the band-pass around each LED frequency: a pixel is kept when its frequency is within
   ``band_tolerance`` of one of the marker's LED frequencies;
2. 8-connected components of the kept pixels, with event-weighted centroids;
3. per-blob dominant frequency (signed-polarity spectrum, thesis eq. 4.1) and the exact Fourier
   power at each LED frequency (``tone_bank``); the blob takes the identity of the LED whose
   frequency holds the most power, if the dominant frequency agrees with it. This replaces the
   thesis's manual labelling of the four arms. Blobs matching no LED are rejected; when two blobs
   claim one LED the stronger keeps it and the window is flagged ambiguous;
4. centroids -> bearings (camera model) -> P3P with 3 LEDs, PnP with 4+ (see
   :mod:`evproc.pipelines.pose`) -> pose of the body in the camera frame, distance, residual.
An occluded LED simply leaves fewer blobs; the pose is solved from those left (>= 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from evproc.errors import PipelineError
from evproc.events import Events
from evproc.kernels._static import pad_events
from evproc.kernels.camera import Camera
from evproc.kernels.components import LabelSettings, component_stats, label_pixels
from evproc.kernels.counting import CountSettings, count_windows, event_slots
from evproc.kernels.frequency import IntervalSettings, SpectrumSettings, blob_frequency, pixel_frequency, tone_bank
from evproc.pipelines.pose import solve_constellation
from evproc.pipelines.settings import ConstellationSettings
from evproc.pipelines.temporal import FLAG_AMBIGUOUS
from evproc.pipelines.windows import build_table, empty_pose_row, iter_window_events, steps_us


@dataclass(frozen=True)
class ConstellationModel:
    """What the pipeline needs besides events: camera, LED layout and frequencies."""

    camera: Camera
    """Camera model of the recording."""
    led_ids: np.ndarray
    """(L,) int LED ids."""
    led_positions_m: np.ndarray
    """(L, 3) LED positions in the body frame, m."""
    led_normals: np.ndarray
    """(L, 3) unit emission axes in the body frame."""
    led_freqs_hz: np.ndarray
    """(L,) blink frequencies, Hz."""


def validate(settings: ConstellationSettings, model: ConstellationModel) -> None:
    """Raise PipelineError on settings that cannot work with this marker."""
    s = settings
    steps_us(s.output_hz, "constellation")
    if s.window_us <= 0:
        raise PipelineError(f"constellation.window_us must be > 0 us, got {s.window_us!r}")
    if len(model.led_ids) < 3:
        raise PipelineError(f"constellation: the marker has {len(model.led_ids)} LEDs; a pose needs >= 3")
    f = np.sort(model.led_freqs_hz)
    if np.any(np.diff(f) <= 2 * s.freq_tolerance * f[1:]):
        raise PipelineError(f"constellation: LED frequencies {f.tolist()} Hz are closer than "
                            f"2 x freq_tolerance ({s.freq_tolerance}); identities would be ambiguous")
    if s.window_us * f[0] * 1e-6 < s.min_periods + 1:
        raise PipelineError(f"constellation.window_us {s.window_us} us holds fewer than min_periods + 1 "
                            f"periods of the slowest LED ({f[0]} Hz)")
    if 1e6 / (2 * s.spectrum_bin_us) <= f[-1] * (1 + s.freq_tolerance):
        raise PipelineError(f"constellation.spectrum_bin_us {s.spectrum_bin_us} us is too coarse for {f[-1]} Hz")


def window_us_step(settings: ConstellationSettings) -> tuple[int, int]:
    """(window_us, step_us) of the output grid."""
    return settings.window_us, steps_us(settings.output_hz, "constellation")


def detect_blobs(ev: Events, t0_us: int, settings: ConstellationSettings, model: ConstellationModel) -> dict:
    """Blobs of one window with their LED identity: dict of (B,) arrays (only real blobs)."""
    s, cam = settings, model.camera
    w, h = cam.width, cam.height
    chunk = pad_events(ev.t - t0_us, ev.x, ev.y, ev.p, min_size=s.min_bucket_events)
    counts = count_windows(chunk, CountSettings(w, h, window_us=s.window_us, step_us=s.window_us,
                                                n_windows=1, max_pixels=s.max_pixels))
    ids = counts.pixel_ids
    slot = event_slots(chunk, ids, w, h)
    f_lo, f_hi = float(model.led_freqs_hz.min()), float(model.led_freqs_hz.max())
    interval = IntervalSettings(min_freq_hz=f_lo * (1 - s.band_tolerance),
                                max_freq_hz=f_hi * (1 + s.band_tolerance),
                                tolerance=s.freq_tolerance, min_periods=s.min_periods)
    pix_f, _ = pixel_frequency(chunk, slot, interval, max_pixels=s.max_pixels)
    led_f = jnp.asarray(model.led_freqs_hz)
    near = jnp.abs(pix_f[:, None] - led_f[None, :]) <= s.band_tolerance * led_f[None, :]
    keep = counts.valid & jnp.any(near, axis=1)
    lab = label_pixels(ids, keep, w, h, LabelSettings(connectivity=8, max_components=s.max_blobs))
    stats = component_stats(ids, lab.labels, counts.both[0], w, h, s.max_blobs, jnp.float64)
    seg = jnp.where(slot < s.max_pixels, lab.labels[jnp.minimum(slot, s.max_pixels - 1)], 0)
    best, coherence, snr = tone_bank(chunk, seg, led_f, s.max_blobs)
    n_bins = 1 << int(np.ceil(np.log2(max(s.window_us // s.spectrum_bin_us, 2))))
    spec = blob_frequency(chunk, seg, SpectrumSettings(bin_us=s.spectrum_bin_us, n_bins=n_bins,
                                                       max_blobs=s.max_blobs, min_freq_hz=f_lo * 0.5,
                                                       max_freq_hz=f_hi * 1.5))
    n = int(min(int(lab.n_components), s.max_blobs))
    best = np.asarray(best)[:n]
    rows = np.arange(n)
    freq = np.asarray(spec.freq_hz)[:n]
    coh = np.asarray(coherence)[rows, best]
    led = model.led_ids[best]
    matches = (np.abs(freq - model.led_freqs_hz[best]) <= s.freq_tolerance * model.led_freqs_hz[best])
    n_ev = np.asarray(spec.n_events)[:n]
    ok = matches & (coh >= s.min_coherence) & (n_ev >= s.min_blob_events)
    return {
        "xy": np.asarray(stats.weighted_centroid_xy)[:n], "area_px": np.asarray(stats.area_px)[:n],
        "n_events": n_ev, "freq_hz": freq, "snr": np.asarray(snr)[rows, best],
        "led_id": np.where(ok, led, -1), "overflow": bool(lab.overflow) or bool(counts.overflow),
    }


def assign_leds(blobs: dict, merge_radius_px: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """One centroid per LED from blobs with an identity.

    Blobs claiming one LED within ``merge_radius_px`` of the strongest (highest SNR) claimant are
    parts of one LED image (e.g. the two LEDs of an arm group) and are merged by event-weighted
    centroid; a claimant farther away loses its identity (-1) and the window is flagged ambiguous.

    Returns (led_id per blob after resolution, (L_found, 2) centroid per found LED in ascending id
    order, ambiguous).
    """
    led = blobs["led_id"].copy()
    xy, w = blobs["xy"], blobs["n_events"].astype(np.float64)
    ambiguous = False
    centroids = []
    for lid in np.unique(led[led >= 0]):
        claim = np.flatnonzero(led == lid)
        strongest = claim[np.lexsort((claim, -blobs["snr"][claim]))[0]]
        near = np.linalg.norm(xy[claim] - xy[strongest], axis=1) <= merge_radius_px
        if not near.all():
            ambiguous = True
            led[claim[~near]] = -1
        members = claim[near]
        centroids.append(np.average(xy[members], axis=0, weights=w[members]))
    return led, np.array(centroids).reshape(-1, 2), ambiguous


def process_chunk(events: Events, *, t0_us: int, n_windows: int, settings: ConstellationSettings,
                  model: ConstellationModel) -> dict[str, np.ndarray]:
    """Poses and blobs of the windows ``t0_us + k * step_us``, k < n_windows (a chunk table)."""
    window_us, step_us = window_us_step(settings)
    pose_rows, blob_rows = [], []
    for _, t0, ev in iter_window_events(events, t0_us=t0_us, n_windows=n_windows, window_us=window_us,
                                        step_us=step_us):
        row = empty_pose_row(t0, window_us)
        pose_rows.append(row)
        if len(ev) == 0:
            continue
        blobs = detect_blobs(ev, t0, settings, model)
        led, centroids, ambiguous = assign_leds(blobs, settings.merge_radius_px)
        for i in range(led.size):
            blob_rows.append(dict(t_us=row["t_us"], window=t0 // step_us, cam=0, x_px=blobs["xy"][i, 0],
                                  y_px=blobs["xy"][i, 1], area_px=blobs["area_px"][i],
                                  n_events=blobs["n_events"][i], freq_hz=blobs["freq_hz"][i],
                                  snr=blobs["snr"][i], led_id=led[i]))
        found = np.unique(led[led >= 0])
        if found.size >= 3:
            rows = np.searchsorted(model.led_ids, found)
            pose = solve_constellation(model.camera, centroids, model.led_positions_m[rows],
                                       model.led_normals[rows], settings.pose)
            if pose is not None:
                row.update(pose.as_row())
                row["leds_used"] = ",".join(str(i) for i in found.tolist())
                if ambiguous:
                    row["flags"] = int(row["flags"]) | int(FLAG_AMBIGUOUS)
    return build_table(pose_rows, blob_rows)


def model_from_marker(camera: Camera, marker) -> ConstellationModel:
    """The constellation of a ``leds`` marker (evproc.sim.marker.Marker) seen by ``camera``."""
    leds = sorted(marker.leds, key=lambda led: led.id)
    return ConstellationModel(
        camera=camera,
        led_ids=np.array([led.id for led in leds], dtype=np.int64),
        led_positions_m=np.array([led.position_m for led in leds], dtype=np.float64),
        led_normals=np.array([led.normal for led in leds], dtype=np.float64),
        led_freqs_hz=np.array([led.freq_hz for led in leds], dtype=np.float64),
    )
