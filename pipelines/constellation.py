"""LED-constellation pipeline (thesis, UVDAR): blinking blobs -> LED identity by frequency -> pose.

Per output window (see :mod:`evproc.pipelines.windows`):
0. an exact pre-filter drops the events of pixels too sparse to get a frequency in step 1 (most
   of the events at EVK4 rates are such background noise; see :func:`_pixel_filter`);
1. per-pixel blink frequency from same-polarity inter-burst intervals (``pixel_frequency``, on
   the window's (pixel, polarity, cell) groups rather than its sorted events), and the band-pass
   around each LED frequency: a pixel is kept when its frequency is within ``band_tolerance`` of
   one of the marker's LED frequencies;
2. 8-connected components of the kept pixels, with event-weighted centroids;
3. per-blob dominant frequency (signed-polarity spectrum, thesis eq. 4.1) and the exact Fourier
   power at each LED frequency (the tone bank), both from one per-blob signal at 1 us
   (:mod:`evproc.kernels.tones`); the blob takes the identity of the LED whose
   frequency holds the most power, if the dominant frequency agrees with it. This replaces the
   thesis's manual labelling of the four arms. Blobs matching no LED are rejected; when two blobs
   claim one LED the stronger keeps it and the window is flagged ambiguous;
4. centroids -> bearings (camera model) -> P3P with 3 LEDs, PnP with 4+ (see
   :mod:`evproc.pipelines.pose`) -> pose of the body in the camera frame, distance, residual.
An occluded LED simply leaves fewer blobs; the pose is solved from those left (>= 3).

Stages 1-3 of all windows of a chunk that share an event bucket run as one jitted program over
a (windows, events) layout (each window's row through the kernels that choose their sizes at run
time); Python only touches the small per-blob results.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from evproc.errors import PipelineError
from evproc.events import Events
from evproc.kernels._static import EventChunk, bucket_size, gather_1d, pad_events, scatter_1d
from evproc.kernels.camera import Camera
from evproc.kernels.components import LabelSettings, component_stats, label_pixels
from evproc.kernels.counting import CountSettings, count_windows_slots, event_slots
from evproc.kernels.frequency import (IntervalSettings, SpectrumSettings, binned_signal, blob_events, blob_frequency,
                                      pixel_frequency, signal_blob_frequency, tone_bank)
from evproc.kernels.tones import blob_signal, signal_tone_bank
from evproc.pipelines.pose import solve_constellation
from evproc.pipelines.programs import program
from evproc.pipelines.settings import ConstellationSettings
from evproc.pipelines.temporal import FLAG_AMBIGUOUS, FLAG_OVERFLOW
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
    if not isinstance(s.batch_windows, int) or s.batch_windows < 1:
        raise PipelineError(f"constellation.batch_windows must be an integer >= 1, got {s.batch_windows!r}")
    if not 0 < s.band_tolerance < 1:
        # 0 Hz (no frequency) must lie outside every LED band, or every active pixel would pass.
        raise PipelineError(f"constellation.band_tolerance must be in (0, 1), got {s.band_tolerance!r}")
    if not isinstance(s.min_periods, int) or not 0 <= s.min_periods < 0xFFFF:
        # The pre-filter's 16-bit counts (saturated on a recount) decide min_periods samples exactly below that.
        raise PipelineError(f"constellation.min_periods must be an integer in [0, 65534], got {s.min_periods!r}")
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


@dataclass(frozen=True)
class _Stages:
    """Static kernel settings of the detection stages (one compiled program per value and layout)."""

    count: CountSettings
    interval: IntervalSettings
    label: LabelSettings
    spectrum: SpectrumSettings
    band_tolerance: float
    cell_us: int
    """pixel_frequency's cell: the widest with no burst start inside (cell_us - 1 <= half the shortest period)."""


def _stages(settings: ConstellationSettings, model: ConstellationModel, max_pixels: int) -> _Stages:
    s, cam = settings, model.camera
    f_lo, f_hi = float(model.led_freqs_hz.min()), float(model.led_freqs_hz.max())
    n_bins = 1 << int(np.ceil(np.log2(max(s.window_us // s.spectrum_bin_us, 2))))
    return _Stages(
        count=CountSettings(cam.width, cam.height, window_us=s.window_us, step_us=s.window_us, n_windows=1,
                            max_pixels=max_pixels),
        interval=IntervalSettings(min_freq_hz=f_lo * (1 - s.band_tolerance), max_freq_hz=f_hi * (1 + s.band_tolerance),
                                  tolerance=s.freq_tolerance, min_periods=s.min_periods),
        label=LabelSettings(connectivity=8, max_components=s.max_blobs),
        spectrum=SpectrumSettings(bin_us=s.spectrum_bin_us, n_bins=n_bins, max_blobs=s.max_blobs,
                                  min_freq_hz=f_lo * 0.5, max_freq_hz=f_hi * 1.5),
        band_tolerance=s.band_tolerance,
        cell_us=int(0.5 * (1e6 / (f_hi * (1 + s.band_tolerance)))) + 1,
    )


FILTER_BLOCK = 1 << 14
"""Events per step of the pre-filter's loops: a window's events are counted and looked up in
blocks of this many, only as many blocks as it has events, so the filter's work follows the
window's event count while its compiled program depends only on the capacity."""


@program(static_argnames=("width", "height", "min_samples", "prefilter"))
def _pixel_filter(x, y, p, n, *, width: int, height: int, min_samples: int, prefilter: bool):
    """Which of (C,) events (first n real, C a multiple of FILTER_BLOCK) sit on a pixel that can
    pass ``pixel_frequency``.

    ``pixel_frequency`` pools the period samples of a pixel's ON and OFF bursts; each sample is a
    burst start preceded by a burst start of the same pixel and polarity, so a pixel with c_on ON
    and c_off OFF events has at most (c_on - 1)+ + (c_off - 1)+ samples and needs min_samples =
    max(min_periods, 1) of them to get a frequency. Every other pixel gets 0 Hz, which no LED band
    holds (band_tolerance < 1), so it is never labelled: its events only ever reach seg = 0 and
    a count weight of an unkept pixel, and dropping them changes no output.

    Both counts of a pixel share one uint32 entry (OFF in the low 16 bits, ON in the high 16):
    one scatter-add per event (1 or 2**16), and each event's pixel decided from one gathered
    entry, so no full-sensor boolean table is built (an EVK4 table is 3.7 MB, as the uint16
    (pixel, polarity) table before it). A count of 2**16 or more wraps (an OFF count into the ON
    half, an ON count out of the entry); either makes the table's sum fall short of the events
    counted, and only then (a hot pixel with >= 65 536 events of one polarity in one window) is
    the window counted again in int32, saturated at 2**16 - 1 into the same packing (a saturated
    count passes as the true count does, since min_samples < 2**16 - 1).

    Events are counted and looked up in ceil(n / FILTER_BLOCK) blocks (a loop with a trip count
    known only at run time): entries past n are never read, whatever they hold, and one program
    serves every window up to the capacity C (one per power of two, see :func:`_filter_capacity`).

    Returns ``(keep (C,) bool, n_pixels () int32)``: the pixels that can pass (``prefilter``) or
    that have events (not ``prefilter``).
    """
    if not 0 < min_samples < 0xFFFF:
        raise ValueError(f"min_samples must be in [1, 65534], got {min_samples}")
    n_pix = width * height
    block = min(FILTER_BLOCK, x.shape[0])
    n_blocks = (n + block - 1) // block

    def pixels(i):
        """(inside (B,) bool, pixel (B,) int32 (n_pix outside), on (B,) bool) of block i."""
        sl = [jax.lax.dynamic_slice_in_dim(a, i * block, block) for a in (x, y, p)]
        xi, yi = sl[0].astype(jnp.int32), sl[1].astype(jnp.int32)
        inside = (i * block + jnp.arange(block) < n) & (xi < width) & (yi < height)
        return inside, jnp.where(inside, yi * width + xi, n_pix), sl[2] != 0

    def passes(entry):
        """Whether the pixels of packed uint32 entries can pass (or have events)."""
        if not prefilter:
            return entry > 0
        c_off, c_on = (entry & 0xFFFF).astype(jnp.int32), (entry >> 16).astype(jnp.int32)
        return jnp.maximum(c_off - 1, 0) + jnp.maximum(c_on - 1, 0) >= min_samples

    def packed(i, carry):
        table, n_in = carry
        inside, pix, on = pixels(i)
        step = jnp.where(on, jnp.uint32(1 << 16), jnp.uint32(1))
        return scatter_1d(table, pix, step, op="add"), n_in + jnp.sum(inside, dtype=jnp.int32)

    def wide():
        def count(i, cnt):
            _, pix, on = pixels(i)
            return scatter_1d(cnt, jnp.where(pix < n_pix, pix * 2 + on, 2 * n_pix), jnp.ones((), jnp.int32), op="add")

        cnt = jax.lax.fori_loop(0, n_blocks, count, jnp.zeros(2 * n_pix, jnp.int32)).reshape(n_pix, 2)
        c_off, c_on = (jnp.minimum(cnt[:, k], 0xFFFF).astype(jnp.uint32) for k in (0, 1))
        table = c_off | (c_on << 16)
        return table, jnp.sum(passes(table), dtype=jnp.int32)

    table, n_in = jax.lax.fori_loop(0, n_blocks, packed, (jnp.zeros(n_pix, jnp.uint32), jnp.zeros((), jnp.int32)))
    # The two sums over the table (as one int64 reduction they were no faster: bench/RESULTS.md).
    counted = jnp.sum((table & 0xFFFF) + (table >> 16), dtype=jnp.int32)
    narrow = (table, jnp.sum(passes(table), dtype=jnp.int32))
    table, n_pixels = jax.lax.cond(counted != n_in, wide, lambda: narrow)

    def look_up(i, keep):
        inside, pix, _ = pixels(i)
        inside &= passes(gather_1d(table, jnp.minimum(pix, n_pix - 1)))
        return jax.lax.dynamic_update_slice_in_dim(keep, inside, i * block, 0)

    return jax.lax.fori_loop(0, n_blocks, look_up, jnp.zeros(x.shape[0], bool)), n_pixels


def _filter_capacity(n: int, min_size: int) -> int:
    """Length of the pre-filter's input for a window of n events: the power of two >= n (and >=
    min_size, FILTER_BLOCK). The filter's loops stop at the last block holding events, so the
    capacity costs only the host copy of the window into it; with one program per power of two a
    20 s uvdar flight (windows of 34-123 k events) needs 2 pre-filter programs instead of the 8 of
    lengths padded to 1/4 octave, each of which costs every process ~0.15 CPU-s to load
    (bench/RESULTS.md)."""
    n = max(int(n), int(min_size), FILTER_BLOCK)
    return 1 << (n - 1).bit_length()


def _plan(ev: Events, s: ConstellationSettings, width: int, height: int, prefilter: bool) -> tuple[Events, int]:
    """(events detection needs, pixel capacity that holds all of their pixels) of one window."""
    n = len(ev)
    size = _filter_capacity(n, s.min_bucket_events)
    # Entries past n are never read by the filter: no need to clear them.
    x, y, p = (np.empty(size, a.dtype) for a in (ev.x, ev.y, ev.p))
    x[:n], y[:n], p[:n] = ev.x, ev.y, ev.p
    keep, n_pixels = jax.device_get(_pixel_filter(x, y, p, n, width=width, height=height,
                                                  min_samples=max(s.min_periods, 1), prefilter=prefilter))
    if prefilter:
        ev = ev.take(np.flatnonzero(keep[:n]))
    # Capacity from the exact pixel count: a window never overflows the pixel list, it only runs
    # in a larger compiled layout (settings.max_pixels is the smallest one).
    return ev, bucket_size(int(n_pixels), min_size=s.max_pixels)


@program(static_argnames=("st",))
def _detect_batch(chunks: EventChunk, led_f: jax.Array, st: _Stages) -> dict[str, jax.Array]:
    """Detection stages 1-3 on (W, N) padded windows in one program; (W, M) per-blob results."""
    w, h, P, M = st.count.width, st.count.height, st.count.max_pixels, st.label.max_components
    counts, counted = jax.vmap(lambda c: count_windows_slots(c, st.count))(chunks)
    ids = counts.pixel_ids
    # One call per row, not vmap: the kernels below pick sizes with lax.switch / lax.cond, which
    # vmap would turn into running every branch (the LED-dense window then cost 5 ms more).
    rows = [jax.tree.map(lambda a: a[i], chunks) for i in range(ids.shape[0])]
    # The counting's slots are event_slots' for the events in [0, span_us): a detection window's
    # all (iter_window_events cuts [t0, t0 + window_us)); any other window looks its slots up.
    slot = jnp.stack([jax.lax.cond(jnp.any(c.valid & ((c.t_rel < 0) | (c.t_rel >= st.count.span_us))),
                                   lambda c=c, i=i: event_slots(c, ids[i], w, h), lambda i=i: counted[i])
                      for i, c in enumerate(rows)])
    pix_f = jnp.stack([pixel_frequency(c, slot[i], st.interval, max_pixels=P, span_us=st.count.span_us,
                                       cell_us=st.cell_us)[0] for i, c in enumerate(rows)])
    near = jnp.abs(pix_f[..., None] - led_f) <= st.band_tolerance * led_f
    keep = counts.valid & jnp.any(near, axis=-1)
    # Labelling and statistics take the window axis natively (one graph, flat scatters).
    lab = label_pixels(ids, keep, w, h, st.label)
    stats = component_stats(ids, lab.labels, counts.both[:, 0], w, h, M, jnp.float64)
    seg = jnp.where(slot < P, jnp.take_along_axis(lab.labels, jnp.minimum(slot, P - 1), axis=1), 0)
    blobs = [_blob_frequencies(c, seg[i], led_f, st) for i, c in enumerate(rows)]
    best, coherence, snr, freq_hz, n_events = (jnp.stack(a) for a in zip(*blobs))
    return {
        "n": jnp.minimum(lab.n_components, M), "overflow": lab.overflow | counts.overflow.reshape(-1),
        "xy": stats.weighted_centroid_xy, "area_px": stats.area_px, "n_events": n_events,
        "freq_hz": freq_hz, "best": best, "coherence": coherence, "snr": snr,
    }


def _blob_frequencies(chunk: EventChunk, seg: jax.Array, led_f: jax.Array, st: _Stages):
    """Stage 3 of one window: (best LED, coherence and snr there, dominant frequency, events), (M,) each.

    Both run on the smallest of M/4, M/2 or M rows that holds the window's blobs: the tone bank
    as one matmul over a per-blob signal at 1 us (:mod:`evproc.kernels.tones`) over the spectrum's
    span instead of N x F phases (exact up to float64 rounding, ~1e-13 of n), the binned spectrum
    from the events scattered into its bins (identical sums to that signal's bins, 0.29 CPU-ms less
    per noise-dense window than summing them: bench/RESULTS.md). A window with a blob event outside that
    span (none in a detection window, whose events lie in [0, window_us)) takes the per-event tone bank.
    """
    M, s = st.label.max_components, st.spectrum
    span_us = s.n_bins * s.bin_us
    t = chunk.t_rel.astype(jnp.int32)
    in_blob = chunk.valid & (seg >= 1) & (seg <= M)
    n_tone = jax.ops.segment_sum(in_blob.astype(jnp.float64), jnp.where(in_blob, seg, 0), num_segments=M + 1)[1:]
    n_spec = blob_events(chunk, seg, s)
    used = jnp.max(jnp.where(in_blob, seg, 0))
    outside = jnp.any(in_blob & ((t < 0) | (t >= span_us)))

    def picked(best, coherence, snr):
        pick = best[..., None]
        return (best, jnp.take_along_axis(coherence, pick, axis=-1)[..., 0],
                jnp.take_along_axis(snr, pick, axis=-1)[..., 0])

    def dense(rows):
        def run():
            sig = blob_signal(chunk, seg, rows, span_us)
            if rows < M:
                tone = signal_tone_bank(sig, n_tone[:rows], led_f)
            else:  # the branch a window with blob events outside the span takes
                tone = jax.lax.cond(outside, lambda: tone_bank(chunk, seg, led_f, M),
                                    lambda: signal_tone_bank(sig, n_tone, led_f))
            # The binned spectrum's bins scattered from the events (blob_frequency's own signal on
            # these rows; events outside the span dropped as in the 1 us signal): the same integer
            # sums as the 1 us signal's reshape-sum, without reading that (rows, span_us) table again.
            binned = binned_signal(chunk, seg, replace(s, max_blobs=rows))
            spec = signal_blob_frequency(binned, n_spec[:rows], s)
            pad = M - rows
            return (*(jnp.pad(a, (0, pad)) for a in picked(*tone)),
                    jnp.pad(spec.freq_hz, (0, pad), constant_values=jnp.nan))
        return run

    # Every branch is compiled: three row counts (M/8 would save ~0.1 ms on a window of <= 8 blobs
    # and cost ~0.6 CPU-s of compilation per layout).
    tiers = sorted({max(M // 4, 1), max(M // 2, 1), M})
    index = jnp.where(outside, len(tiers) - 1, sum((used > r).astype(jnp.int32) for r in tiers[:-1]))
    return (*jax.lax.switch(index, [dense(r) for r in tiers]), n_spec)


def detect_blobs_batch(windows: list[tuple[Events, int]], settings: ConstellationSettings,
                       model: ConstellationModel, *, prefilter: bool = True) -> list[dict]:
    """Blobs of each ``(events, t0_us)`` window with their LED identity (see :func:`detect_blobs`).

    With ``prefilter`` (exact, see :func:`_pixel_filter`) only the events of pixels that can
    pass the interval test are detected on. Each window is padded to the bucket of its own event
    count and pixel capacity, so its result is the same in any batch; windows sharing a layout
    run together, ``settings.batch_windows`` at a time, each batch padded with empty windows to
    that many rows (one compiled layout per bucket; a lone window runs as one row).
    """
    s = settings
    # numpy, not jnp.asarray: converting on the host compiled a copy program in every process.
    led_f = np.asarray(model.led_freqs_hz, np.float64)
    plans = [_plan(ev, s, model.camera.width, model.camera.height, prefilter) + (t0,) for ev, t0 in windows]
    layouts = [(bucket_size(len(ev), min_size=s.min_bucket_events), cap) for ev, cap, _ in plans]
    out: list[dict] = [_window_blobs(None, s, model)] * len(windows)
    busy = [k for k, (ev, _, _) in enumerate(plans) if len(ev)]
    rows = s.batch_windows if len(busy) > 1 else 1
    for size, cap in sorted({layouts[k] for k in busy}):
        st = _stages(s, model, cap)
        members = [k for k in busy if layouts[k] == (size, cap)]
        for first in range(0, len(members), rows):
            batch = members[first:first + rows]
            padded = [pad_events(ev.t - t0, ev.x, ev.y, ev.p, size=size) for ev, _, t0 in (plans[k] for k in batch)]
            padded += [pad_events(*(np.zeros(0, np.int32),) * 4, size=size)] * (rows - len(batch))
            chunks = jax.tree.map(lambda *a: np.stack(a), *padded)
            res = jax.device_get(_detect_batch(chunks, led_f, st=st))
            for row, k in enumerate(batch):
                out[k] = _window_blobs({name: a[row] for name, a in res.items()}, s, model)
    return out


def _window_blobs(res: dict[str, np.ndarray] | None, s: ConstellationSettings, model: ConstellationModel) -> dict:
    """Real blobs of one result row; ``None``: a window without candidate pixels (no blobs)."""
    if res is None:
        res = {"n": 0, "overflow": False, "xy": np.zeros((0, 2)), "area_px": np.zeros(0, np.int32),
               "n_events": np.zeros(0, np.int32), "freq_hz": np.zeros(0), "best": np.zeros(0, np.int32),
               "coherence": np.zeros(0), "snr": np.zeros(0)}
    n = int(res["n"])
    best = res["best"][:n]
    freq = res["freq_hz"][:n]
    led_f = model.led_freqs_hz[best]
    n_ev = res["n_events"][:n]
    ok = (np.abs(freq - led_f) <= s.freq_tolerance * led_f) & (res["coherence"][:n] >= s.min_coherence) \
        & (n_ev >= s.min_blob_events)
    return {
        "xy": res["xy"][:n], "area_px": res["area_px"][:n], "n_events": n_ev, "freq_hz": freq,
        "snr": res["snr"][:n], "led_id": np.where(ok, model.led_ids[best], -1), "overflow": bool(res["overflow"]),
    }


def detect_blobs(ev: Events, t0_us: int, settings: ConstellationSettings, model: ConstellationModel) -> dict:
    """Blobs of one window with their LED identity: dict of (B,) arrays (only real blobs)."""
    return detect_blobs_batch([(ev, t0_us)], settings, model)[0]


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
                  model: ConstellationModel, prefilter: bool = True) -> dict[str, np.ndarray]:
    """Poses and blobs of the windows ``t0_us + k * step_us``, k < n_windows (a chunk table).

    ``prefilter=False`` detects on every event (same result, slower; for checks).
    """
    window_us, step_us = window_us_step(settings)
    windows = [(ev, t0) for _, t0, ev in iter_window_events(events, t0_us=t0_us, n_windows=n_windows,
                                                           window_us=window_us, step_us=step_us)]
    busy = [k for k, (ev, _) in enumerate(windows) if len(ev)]
    detected = dict(zip(busy, detect_blobs_batch([windows[k] for k in busy], settings, model,
                                                       prefilter=prefilter)))
    pose_rows, blob_rows = [], []
    for k, (ev, t0) in enumerate(windows):
        row = empty_pose_row(t0, window_us)
        pose_rows.append(row)
        if k not in detected:
            continue
        blobs = detected[k]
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
                                       model.led_normals[rows], settings.pose, pad_to=len(model.led_ids))
            if pose is not None:
                row.update(pose.as_row())
                row["leds_used"] = ",".join(str(i) for i in found.tolist())
                if ambiguous:
                    row["flags"] = int(row["flags"]) | int(FLAG_AMBIGUOUS)
        if blobs["overflow"]:
            row["flags"] = int(row["flags"]) | int(FLAG_OVERFLOW)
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
