"""Blink frequency: per-pixel from inter-event intervals, per blob from a spectrum or a tone bank.

Per pixel (Metavision FrequencyEstimation style): a blinking LED gives each pixel a burst of ON
events at every rising edge and of OFF events at every falling edge, one period apart. Events of
one pixel and polarity closer than half the shortest accepted period belong to one burst; the
intervals between consecutive burst starts are the period samples. A pixel's frequency is
1e6 / median(period samples in [1e6/max_freq_hz, 1e6/min_freq_hz]) when at least ``min_periods``
samples agree with that median within ``tolerance``.

Per blob: the thesis (event-led-relative-pose-thesis.txt Eq. 4.1) bins the events of a source
into ``S[k] = sum_{t_k <= t_i < t_k + dt} p_i``. With signed polarity (+1 ON, -1 OFF) a square
wave of frequency f gives impulses of alternating sign once per half period: no line at 2 f (as
plain event counts give) but equal lines at f, 3 f, 5 f, ... Their running sum is the LED's on/off
state, a square wave whose harmonics fall as 1/k^2 in power, so the spectrum used is that of the
circular running sum, ``|rfft(S - mean S)[k]|^2 / (2 sin(pi k / n))^2`` (k >= 1), to pick the
peak, refined by a parabola through the log power of its neighbours. For a few candidate marker
frequencies, :func:`tone_bank` evaluates the Fourier sum exactly at the event times instead (a
non-uniform DFT), and :func:`goertzel_power` is the Goertzel recurrence on binned signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ._static import EventChunk, check_chunk, gather_1d, prefix_count, scatter_1d
from .counting import bit_rank, rank_table


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class IntervalSettings:
    """Per-pixel interval estimator; numeric fields (jax leaves)."""

    min_freq_hz: float = 10.0
    """Lowest reported frequency, Hz (longer periods are ignored)."""
    max_freq_hz: float = 30_000.0
    """Highest reported frequency, Hz; events closer than half its period form one burst."""
    tolerance: float = 0.1
    """Relative deviation from the median period still counted as agreeing."""
    min_periods: int = 3
    """Agreeing period samples needed to report a frequency."""


def pixel_frequency(chunk: EventChunk, slot: jax.Array, settings: IntervalSettings, *, max_pixels: int,
                    span_us: int | None = None, cell_us: int | None = None):
    """Frequency of each active pixel from same-polarity inter-burst intervals.

    Args:
        chunk: padded events (any time order).
        slot: ``(N,)`` int32 index of each event's pixel in the active list (``P`` = skip), from
            :func:`evproc.kernels.counting.event_slots`.
        settings: interval limits.
        max_pixels: static active-list capacity ``P`` (``CountSettings.max_pixels``).
        span_us, cell_us: static, both or neither. Given, the events are grouped by (pixel,
            polarity, cell of ``cell_us``) instead of sorted (see :func:`_cells`): exact when every
            kept event has ``0 <= t_rel < span_us`` and ``cell_us - 1 <= 0.5e6 / max_freq_hz`` (no
            burst starts inside a cell), which the program checks, sorting the events otherwise.

    Returns:
        ``(freq_hz (P,) float64, 0 where undetermined; n_agree (P,) int32 agreeing periods)``.
    """
    check_chunk("pixel_frequency", chunk, slot=jnp.asarray(slot))
    if (span_us is None) != (cell_us is None) or (cell_us is not None and (int(cell_us) < 1 or int(span_us) < 1)):
        raise ValueError(f"pixel_frequency: span_us and cell_us must be given together, both >= 1 "
                         f"(got {span_us!r}, {cell_us!r})")
    cells = None if span_us is None else (int(span_us), int(cell_us))
    return _pixel_frequency(chunk, jnp.asarray(slot, jnp.int32), settings, max_pixels, cells)


@partial(jax.jit, static_argnums=(3, 4))
def _pixel_frequency(chunk, slot, settings, max_pixels, cells):
    P = max_pixels
    keep = chunk.valid & (slot < P)
    key = jnp.where(keep, slot * 2 + (chunk.p != 0).astype(jnp.int32), 2 * P)
    t32 = chunk.t_rel.astype(jnp.int32)
    n = t32.shape[0]
    if cells is None or 2 * P * -(-cells[0] // cells[1]) > 16 * n:
        return _interval_median(*_sorted_events(key, t32), P, settings)
    span_us, cell_us = cells
    fits = ~jnp.any(keep & ((t32 < 0) | (t32 >= span_us))) & (cell_us - 1 <= 0.5 * (1e6 / settings.max_freq_hz))
    n_occupied, cell_list = _cells(key, t32, P, span_us, cell_us)
    half = max(n // 2, 1)

    def compact():
        return _interval_median(*cell_list(half), P, settings)

    def full():
        listed = jax.lax.cond(fits, lambda: cell_list(n), lambda: _sorted_events(key, t32))
        return _interval_median(*listed, P, settings)

    # Two list sizes (n/2 holds an LED-dense window's cells), each analysed once: every branch
    # is compiled, so a third size would add ~1 CPU-s of compilation per layout for little gain.
    return jax.lax.cond(fits & (n_occupied <= half), compact, full)


def _sorted_events(key, t32):
    """(key, first time, last time) of each event sorted by (key, time); the key 2P (skip) sorts last."""
    # One int64 key (pixel-polarity high, time low) sorts ~6x faster on CPU than two int32 keys.
    bias = jnp.int64(1 << 31)  # t_rel may be negative (halo events): shift it into [0, 2**32)
    packed = jax.lax.sort((key.astype(jnp.int64) << 32) | (t32.astype(jnp.int64) + bias))
    ts = ((packed & 0xFFFFFFFF) - bias).astype(jnp.int32)
    return (packed >> 32).astype(jnp.int32), ts, ts


def _cells(key, t32, P, span_us, cell_us):
    """The events grouped by (key, cell) instead of sorted: (occupied cells, ``size -> (key, first
    time, last time)`` of each occupied cell in (key, cell) order, ``size`` entries).

    Within a cell of ``cell_us`` consecutive microseconds two events of one pixel and polarity
    are at most ``cell_us - 1 <= 0.5 * min period`` apart, so only a cell's first event can start
    a burst, and it does when the last event of the key's previous occupied cell is more than
    half a period earlier. The occupied cells, ranked in (key, cell) order through a bit table
    (a counting sort: no comparison sort), carry their first and last event time; the result of
    :func:`_interval_median` on them is that on every event sorted (LED-dense windows hold ~2.7
    events per occupied cell). Exact for kept events in ``[0, span_us)``.
    """
    n_time = -(-span_us // cell_us)
    n_cells = 2 * P * n_time
    n_words = -(-n_cells // 32)
    ok = key < 2 * P
    cell = jnp.where(ok, key * n_time + jnp.clip(t32, 0, span_us - 1) // cell_us, n_words * 32)
    occupied = scatter_1d(jnp.zeros(n_words * 32, jnp.bool_), cell, ok)
    words, before, n_occupied = rank_table(occupied)
    rank, _ = bit_rank(words, before, jnp.minimum(cell, n_cells - 1), n_cells)
    # (key, time) in one int64: the minimum of a cell is its first event, the maximum its last.
    packed = (key.astype(jnp.int64) << 32) | jnp.maximum(t32, 0).astype(jnp.int64)

    def listed(size):
        dest = jnp.where(ok, rank, size)
        lo = scatter_1d(jnp.full(size, jnp.int64(2 * P) << 32, jnp.int64), dest, packed, op="min")
        hi = scatter_1d(jnp.zeros(size, jnp.int64), dest, packed, op="max")
        return (lo >> 32).astype(jnp.int32), (lo & 0xFFFFFFFF).astype(jnp.int32), (hi & 0xFFFFFFFF).astype(jnp.int32)

    return n_occupied, listed


def _interval_median(ks, ts, te, P, settings):
    """Frequency per pixel from (n,) burst groups sorted by (key, time): key ``ks`` (pixel * 2 +
    polarity; 2P = none), first event time ``ts`` and last ``te`` (a single event: ts = te)."""
    s = settings
    n = ks.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    first = jnp.concatenate([jnp.ones(1, bool), ks[1:] != ks[:-1]])
    gap = jnp.concatenate([jnp.zeros(1, jnp.int32), ts[1:] - te[:-1]])
    min_period_us = 1e6 / s.max_freq_hz
    start = (ks < 2 * P) & (first | (gap > 0.5 * min_period_us))
    # Previous burst start of the same key: exclusive running max of start indices, built as "the
    # k-th start" for k = starts so far (a blocked prefix count, a scatter and a gather: 0.5 ms at
    # 131 k events where XLA CPU's cummax takes 2.6 ms).
    n_start = prefix_count(start)
    kth = scatter_1d(jnp.zeros(n, jnp.int32), jnp.where(start, n_start - 1, n), idx)
    last_start = jnp.where(n_start > 0, gather_1d(kth, n_start - 1), -1)
    prev = jnp.concatenate([jnp.full(1, -1, jnp.int32), last_start[:-1]])
    prev0 = jnp.maximum(prev, 0)
    has_prev = start & ~first & (prev >= 0) & (gather_1d(ks, prev0) == ks)
    per_us = ts - gather_1d(ts, prev0)
    period = per_us.astype(jnp.float64)
    ok = has_prev & (period >= min_period_us) & (period <= 1e6 / s.min_freq_hz)
    pix = jnp.where(ok, ks // 2, P)
    # Segmented median: sort the samples by (pixel, period); pixel p's samples start at off[p].
    # Periods are whole microseconds below 2**31: pack (pixel, period) into one int64 key as above.
    # Only the samples are sorted (burst starts after another: 21-27 % of the events of an LED-
    # or noise-dense window), compacted in order into the smallest of n/4, n/2 or n entries that
    # holds them. They arrive grouped by pixel (ks is sorted), unsorted only within a pixel.
    group = jnp.minimum(ks // 2, P)
    cnt = jax.ops.segment_sum(ok.astype(jnp.int32), pix, num_segments=P + 1)[:P]
    off = jnp.cumsum(cnt) - cnt
    n_ok = jnp.sum(ok, dtype=jnp.int32)
    dest = jnp.where(ok, prefix_count(ok) - 1, n)
    value = (group.astype(jnp.int64) << 32) | per_us.astype(jnp.int64)

    def median_ends(cap):
        def run():
            sentinel = (jnp.int64(P) << 32) | jnp.iinfo(jnp.int32).max
            buf = scatter_1d(jnp.full(cap, sentinel, jnp.int64), jnp.where(dest < cap, dest, cap), value)
            per = (jax.lax.sort(buf) & 0xFFFFFFFF).astype(jnp.float64)
            return per[jnp.clip(off + (cnt - 1) // 2, 0, cap - 1)], per[jnp.clip(off + cnt // 2, 0, cap - 1)]
        return run

    caps = sorted({max(n // 4, 1), max(n // 2, 1), n})
    tier = sum((n_ok > c).astype(jnp.int32) for c in caps[:-1])
    lo, hi = jax.lax.switch(tier, [median_ends(c) for c in caps])
    med = jnp.where(cnt > 0, 0.5 * (lo + hi), jnp.nan)
    med_ev = jnp.concatenate([med, jnp.full(1, jnp.nan)])[pix]
    agree = ok & (jnp.abs(period - med_ev) <= s.tolerance * med_ev)
    n_agree = jax.ops.segment_sum(agree.astype(jnp.int32), pix, num_segments=P + 1)[:P]
    freq = jnp.where((n_agree >= s.min_periods) & (cnt > 0), 1e6 / med, 0.0)
    return freq, n_agree


@dataclass(frozen=True)
class SpectrumSettings:
    """Binned blob spectrum; static fields (they shape the program)."""

    bin_us: int = 10
    """Bin width of S[k], us (Nyquist 1e6 / (2 bin_us) Hz must exceed the highest frequency)."""
    n_bins: int = 8192
    """Bins from t_rel = 0; events at t_rel >= bin_us * n_bins are ignored (resolution 1e6/(bin_us n_bins) Hz)."""
    max_blobs: int = 64
    """Segments 1..max_blobs are analysed; 0 is background."""
    min_freq_hz: float = 5.0
    """Lowest frequency searched for the peak, Hz."""
    max_freq_hz: float = 50_000.0
    """Highest frequency searched for the peak, Hz."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class BlobFrequency:
    """Dominant frequency per blob; row ``k - 1`` is segment ``k``; B = max_blobs."""

    freq_hz: jax.Array
    """(B,) float64 peak frequency, Hz (NaN without events)."""
    power: jax.Array
    """(B,) float64 power of the signed spectrum |rfft(S - mean S)|^2 at the peak, events^2."""
    snr: jax.Array
    """(B,) float64 that power over the median in-band power of the signed spectrum (~1 for noise)."""
    n_events: jax.Array
    """(B,) int32 events of the blob inside the binned span."""
    settings: SpectrumSettings = field(metadata=dict(static=True))
    """The settings used."""


def binned_signal(chunk: EventChunk, segment: jax.Array, settings: SpectrumSettings) -> jax.Array:
    """Thesis Eq. 4.1 with signed polarity: ``(B, n_bins)`` float64 sums of +1 (ON) / -1 (OFF).

    Args:
        chunk: padded events (``t_rel`` us).
        segment: ``(N,)`` int32 blob id per event, 1..B (0 or out of range = ignored).
        settings: bin layout.
    """
    check_chunk("binned_signal", chunk, segment=jnp.asarray(segment))
    return _binned(chunk, jnp.asarray(segment, jnp.int32), settings)


@jax.jit(static_argnames=("settings",))
def _binned(chunk, segment, settings):
    s = settings
    b = chunk.t_rel.astype(jnp.int32) // s.bin_us
    ok = chunk.valid & (segment >= 1) & (segment <= s.max_blobs) & (chunk.t_rel >= 0) & (b < s.n_bins)
    flat = jnp.where(ok, (segment - 1) * s.n_bins + b, s.max_blobs * s.n_bins)
    sign = jnp.where(chunk.p != 0, 1.0, -1.0)
    sig = jnp.zeros(s.max_blobs * s.n_bins, jnp.float64).at[flat].add(sign, mode="drop")
    return sig.reshape(s.max_blobs, s.n_bins)


def blob_frequency(chunk: EventChunk, segment: jax.Array, settings: SpectrumSettings) -> BlobFrequency:
    """Dominant blink frequency of each blob from the spectrum of its binned signed events.

    Args:
        chunk: padded events (``t_rel`` us).
        segment: ``(N,)`` int32 blob id per event, 1..B (0 = background).
        settings: static bin layout and search band.

    Returns:
        :class:`BlobFrequency`.
    """
    check_chunk("blob_frequency", chunk, segment=jnp.asarray(segment))
    return _blob_frequency(chunk, jnp.asarray(segment, jnp.int32), settings)


@jax.jit(static_argnames=("settings",))
def _blob_frequency(chunk, segment, settings):
    s = settings
    return _spectrum_peak(_binned(chunk, segment, s), blob_events(chunk, segment, s), s)


def blob_events(chunk: EventChunk, segment: jax.Array, settings: SpectrumSettings) -> jax.Array:
    """``(max_blobs,)`` int32 events of each blob with ``t_rel // bin_us < n_bins`` (BlobFrequency.n_events)."""
    s = settings
    return jax.ops.segment_sum((chunk.valid & (chunk.t_rel // s.bin_us < s.n_bins)).astype(jnp.int32),
                               jnp.clip(segment, 0, s.max_blobs + 1), num_segments=s.max_blobs + 2)[1:-1]


def signal_blob_frequency(signal: jax.Array, n_events: jax.Array, settings: SpectrumSettings) -> BlobFrequency:
    """:func:`blob_frequency` from ``(B, n_bins)`` binned signals (:func:`binned_signal`'s rows, or
    fewer of them) and their ``(B,)`` event counts (:func:`blob_events`); the same arithmetic."""
    if signal.ndim != 2 or signal.shape[1] != settings.n_bins or jnp.shape(n_events) != signal.shape[:1]:
        raise ValueError(f"signal_blob_frequency: need signal (B, {settings.n_bins}) and n_events (B,), got "
                         f"{signal.shape}, {jnp.shape(n_events)}")
    return _spectrum_peak(jnp.asarray(signal, jnp.float64), jnp.asarray(n_events, jnp.int32), settings)


@jax.jit(static_argnames=("s",))
def _spectrum_peak(sig, n_ev, s):
    spec = jnp.abs(jnp.fft.rfft(sig - sig.mean(axis=-1, keepdims=True), axis=-1)) ** 2
    # Spectrum of the circular running sum of S (the on/off state): |S_k|^2 / (2 sin(pi k / n))^2.
    kk = jnp.arange(spec.shape[-1])
    gain = 4.0 * jnp.sin(jnp.pi * kk / s.n_bins) ** 2
    power = jnp.where(kk > 0, spec / jnp.where(kk > 0, gain, 1.0), 0.0)
    df = 1e6 / (s.bin_us * s.n_bins)
    nb = power.shape[-1]
    # The search band is static: a constant mask, and below a constant slice of bins.
    freqs = np.arange(nb) * df
    band = (freqs >= s.min_freq_hz) & (freqs <= s.max_freq_hz)
    k = jnp.argmax(jnp.where(band, power, -1.0), axis=-1)
    peak = jnp.take_along_axis(power, k[:, None], -1)[:, 0]
    left = jnp.take_along_axis(power, jnp.maximum(k - 1, 0)[:, None], -1)[:, 0]
    right = jnp.take_along_axis(power, jnp.minimum(k + 1, nb - 1)[:, None], -1)[:, 0]
    # Quadratic interpolation of log power (Gaussian-peak estimator) for a sub-bin frequency.
    la, lb, lc = (jnp.log(jnp.maximum(v, 1e-300)) for v in (left, peak, right))
    denom = la - 2 * lb + lc
    inner = (k > 0) & (k < nb - 1)
    delta = jnp.where(inner & (denom < 0), 0.5 * (la - lc) / jnp.where(denom < 0, denom, -1.0), 0.0)
    # Power and SNR come from the signed spectrum itself, which is white for random event times
    # (the running-sum spectrum is not: it rises as 1/f^2 for noise, fine to pick but not to judge).
    line = jnp.take_along_axis(spec, k[:, None], -1)[:, 0]
    # The band is a run of bins: the median over that slice equals nanmedian over the masked
    # spectrum at a fifth of the cost (XLA sorts 143 bins per blob instead of 1025).
    in_band = np.flatnonzero(band)
    if in_band.size:
        noise = jnp.median(spec[:, int(in_band[0]) : int(in_band[-1]) + 1], axis=-1)
    else:
        noise = jnp.full(spec.shape[:-1], jnp.nan)
    has = n_ev > 0
    freq = jnp.where(has, (k + jnp.clip(delta, -0.5, 0.5)) * df, jnp.nan)
    snr = jnp.where(has, line / jnp.maximum(noise, 1e-300), jnp.nan)
    return BlobFrequency(freq, jnp.where(has, line, jnp.nan), snr, n_ev, s)


@jax.jit
def goertzel_power(signal: jax.Array, bin_us, freqs_hz: jax.Array) -> jax.Array:
    """Goertzel recurrence: power of binned signals at given frequencies.

    ``s[n] = x[n] + 2 cos(w) s[n-1] - s[n-2]``, ``P = s1^2 + s2^2 - 2 cos(w) s1 s2`` with
    ``w = 2 pi f bin_us 1e-6``; equals ``|sum_n x[n] exp(-i w n)|^2``.

    Args:
        signal: ``(*, T)`` float binned signals (float64 advised for long T).
        bin_us: bin width, us.
        freqs_hz: ``(F,)`` frequencies, Hz.

    Returns:
        ``(*, F)`` power, in signal units squared.
    """
    w = 2.0 * jnp.pi * jnp.asarray(freqs_hz) * (jnp.asarray(bin_us) * 1e-6)
    coef = (2.0 * jnp.cos(w)).astype(signal.dtype)
    x = jnp.moveaxis(signal, -1, 0)[..., None]  # (T, *, 1)

    def step(carry, xn):
        s1, s2 = carry
        s0 = xn + coef * s1 - s2
        return (s0, s1), None

    zero = jnp.zeros(signal.shape[:-1] + coef.shape, signal.dtype)
    (s1, s2), _ = jax.lax.scan(step, (zero, zero), x)
    return s1 * s1 + s2 * s2 - coef * s1 * s2


def tone_bank(chunk: EventChunk, segment: jax.Array, freqs_hz: jax.Array, max_blobs: int):
    """Exact Fourier power of each blob's signed events at candidate frequencies.

    ``S_b(f) = sum_{i in b} s_i exp(-2 pi i f t_i)`` with ``s_i = +1`` (ON) / ``-1`` (OFF) over
    the event times themselves (no binning, so tens of kHz cost no more than 10 Hz).

    Args:
        chunk: padded events (``t_rel`` us).
        segment: ``(N,)`` int32 blob id per event, 1..max_blobs (0 = background).
        freqs_hz: ``(F,)`` candidate frequencies, Hz (e.g. the marker's LED frequencies).
        max_blobs: static number of blobs B.

    Returns:
        ``(best (B,) int32 index into freqs_hz, coherence (B, F) = |S|^2 / n^2 in [0, 1],
        snr (B, F) = |S|^2 / n)`` with n the blob's events; ``snr`` is about 1 for random
        timing and n for a perfect square wave. Rows without events are 0 (best 0).
    """
    check_chunk("tone_bank", chunk, segment=jnp.asarray(segment))
    freqs_hz = jnp.asarray(freqs_hz, jnp.float64)
    if freqs_hz.ndim != 1:
        raise ValueError(f"tone_bank: freqs_hz must have shape (F,), got {freqs_hz.shape}")
    return _tone_bank(chunk, jnp.asarray(segment, jnp.int32), freqs_hz, int(max_blobs))


# Taylor coefficients of sin, x^1 .. x^21: on |x| <= pi/2 the first omitted term is below 2e-18,
# so the series is exact to float64 rounding.
_SIN_TAYLOR = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(11))


def _sin_turns(turns: jax.Array) -> jax.Array:
    """``sin(2 pi a)`` of float64 turns a: the nearest half turn h is split off exactly (a - h/2 in
    [-1/4, 1/4]), the rest is one odd polynomial, and h's parity the sign; no selects, so XLA
    vectorises the loop."""
    h = jnp.round(2.0 * turns)
    x = (2.0 * jnp.pi) * (turns - 0.5 * h)
    x2 = x * x
    s = _SIN_TAYLOR[-1]
    for a in reversed(_SIN_TAYLOR[:-1]):
        s = s * x2 + a
    parity = h - 2.0 * jnp.floor(0.5 * h)
    return (1.0 - 2.0 * parity) * (s * x)


def cos_sin_turns(turns: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(cos(2 pi a), sin(2 pi a))`` of float64 ``turns`` a in [0, 1] (cos as a quarter turn on).

    XLA CPU lowers float64 cos and sin to a scalar call per element; one branch-free polynomial
    per output is a vectorised loop: 131 k events x 4 frequencies on one core take 4.0 ms against
    22.5 ms for ``jnp.cos`` + ``jnp.sin``, and agree with libm within 2e-15.
    """
    return _sin_turns(turns + 0.25), _sin_turns(turns)


@partial(jax.jit, static_argnums=(3,))
def _tone_bank(chunk, segment, freqs_hz, max_blobs):
    ok = chunk.valid & (segment >= 1) & (segment <= max_blobs)
    seg = jnp.where(ok, segment, 0)
    sign = jnp.where(ok, jnp.where(chunk.p != 0, 1.0, -1.0), 0.0)
    # Phase in cycles reduced modulo 1 in float64 before the trig (t up to 2^31 us).
    cycles = jnp.mod(chunk.t_rel.astype(jnp.float64)[:, None] * (jnp.asarray(freqs_hz, jnp.float64) * 1e-6), 1.0)
    cos, sin = cos_sin_turns(cycles)
    re = jax.ops.segment_sum(sign[:, None] * cos, seg, num_segments=max_blobs + 1)[1:]
    im = jax.ops.segment_sum(sign[:, None] * sin, seg, num_segments=max_blobs + 1)[1:]
    n = jax.ops.segment_sum(ok.astype(jnp.float64), seg, num_segments=max_blobs + 1)[1:, None]
    pw = re * re + im * im
    nn = jnp.maximum(n, 1.0)
    return jnp.argmax(pw, axis=-1).astype(jnp.int32), pw / (nn * nn), pw / nn
