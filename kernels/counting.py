"""Per-pixel event counts over sliding time windows, stored sparsely on the active pixels.

The ring-marker papers (ring-marker-localization.txt Sec. III-A; ring-marker-localization-and-
attitude.txt Algorithm 1, lines 1-3) sum W binary event frames of frame time 1/N s in a FIFO
buffer. Here window ``k`` covers ``[k * step_us, k * step_us + window_us)`` of the chunk. Events
are first scatter-added into bins of width ``gcd(window_us, step_us)`` (the frame, when built
with :meth:`CountSettings.from_frames`) on the list of active pixels only (a 1280x720 sensor
with LED blobs has well under 1 % active pixels), then every window is a difference of a
cumulative sum over bins: one pass over the events whatever the window overlap, never one
frame per event. :func:`dense_counts` / :func:`dense_mask` scatter to ``(n_windows, H, W)``
when a full-sensor image is needed (morphology, display).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from ._static import (EventChunk, check_chunk, exclusive_prefix, gather_1d, pack_bits, popcount_below,
                      scatter_1d)


@dataclass(frozen=True)
class CountSettings:
    """Window layout of one chunk; every field is static (it shapes the compiled program)."""

    width: int
    """Sensor width, px."""
    height: int
    """Sensor height, px."""
    window_us: int = 80_000
    """Window length, us (papers: 20 frames of 4 ms)."""
    step_us: int = 4_000
    """Shift between consecutive windows, us (papers: one 4 ms frame)."""
    n_windows: int = 1
    """Number of windows in the chunk; window k starts at k * step_us."""
    max_pixels: int = 65_536
    """Capacity of the active-pixel list; more active pixels set the overflow flag."""
    frame_binary: bool = False
    """Count each pixel at most once per bin of gcd(window_us, step_us) us (the papers' binary frames)."""
    frame_runs: bool = False
    """With ``frame_binary``: count a pixel's bin only where its previous bin had no event (of that
    polarity count), so a run of consecutive frames with events is one count: one change of the
    pixel, whose events may straddle a frame boundary (the window's first bin counts if it has any)."""

    def __post_init__(self) -> None:
        for name in ("width", "height", "window_us", "step_us", "n_windows", "max_pixels"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"CountSettings.{name} must be > 0, got {getattr(self, name)}")

    @staticmethod
    def from_frames(width: int, height: int, *, frame_us: int = 4_000, window_frames: int = 20,
                    step_frames: int = 1, n_windows: int = 1, max_pixels: int = 65_536,
                    frame_binary: bool = True, frame_runs: bool = False) -> "CountSettings":
        """The papers' layout: ``window_frames`` binary frames of ``frame_us`` per window."""
        return CountSettings(width, height, window_us=frame_us * window_frames, step_us=frame_us * step_frames,
                             n_windows=n_windows, max_pixels=max_pixels, frame_binary=frame_binary,
                             frame_runs=frame_runs)

    @property
    def bin_us(self) -> int:
        """Bin width, us: gcd of window and step, so windows are whole numbers of bins."""
        return math.gcd(self.window_us, self.step_us)

    @property
    def n_bins(self) -> int:
        """Bins spanned by all windows of the chunk."""
        return ((self.n_windows - 1) * self.step_us + self.window_us) // self.bin_us

    @property
    def span_us(self) -> int:
        """Time covered by all windows, us: events at t_rel >= span_us are ignored."""
        return self.n_bins * self.bin_us


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SparseCounts:
    """Window counts on the active pixels of a chunk. ``P = settings.max_pixels``."""

    pixel_ids: jax.Array
    """(P,) int32 ``y * width + x`` of active pixels, ascending; padding = ``width * height``."""
    n_pixels: jax.Array
    """() int32 number of active pixels (may exceed P when ``overflow``)."""
    on: jax.Array
    """(n_windows, P) int32 ON counts per window."""
    off: jax.Array
    """(n_windows, P) int32 OFF counts per window."""
    both: jax.Array
    """(n_windows, P) int32 counts of either polarity (with frame_binary: bins with any event)."""
    overflow: jax.Array
    """() bool, True when more than P pixels were active (events of the extra pixels dropped)."""
    width: int = field(metadata=dict(static=True))
    """Sensor width, px."""
    height: int = field(metadata=dict(static=True))
    """Sensor height, px."""

    @property
    def valid(self) -> jax.Array:
        """(P,) bool, True on real active pixels."""
        return self.pixel_ids < self.width * self.height


def active_pixels(pix: jax.Array, keep: jax.Array, n_pix: int, max_pixels: int):
    """Compact the set of pixel ids that occur in ``pix`` where ``keep``.

    Args:
        pix: ``(N,)`` int32 pixel ids in ``[0, n_pix)``.
        keep: ``(N,)`` bool, entries to consider.
        n_pix: static number of pixel ids (``width * height``).
        max_pixels: static capacity ``P``.

    Returns:
        ``(ids (P,) int32 ascending, padded with n_pix; slot (N,) int32 index of each entry's
        pixel in ids, P where not kept or overflowed; n_active () int32)``.
    """
    n_words = -(-n_pix // 32)
    target = jnp.where(keep, pix, n_words * 32)  # out of range: dropped
    occupied = scatter_1d(jnp.zeros(n_words * 32, jnp.bool_), target, keep)  # keep: no (N,) True array
    words, before, n_active = rank_table(occupied)
    rank, _ = bit_rank(words, before, pix, n_pix)
    slot = jnp.where(keep & (rank < max_pixels), rank, max_pixels).astype(jnp.int32)
    if pix.shape[0] >= 2 * n_pix:
        # Dense chunks: write each active pixel's id once, from the set bits of the words (n_pix
        # writes in ascending order, under half the N random writes of the per-event scatter;
        # measured 1.3x faster for count_windows at 4.2 M events on 1280x720).
        bit = jnp.arange(32, dtype=jnp.int32)
        dest = before[:, None] + popcount_below(words[:, None], bit)
        is_set = (words[:, None] >> bit.astype(jnp.uint32)) & 1 == 1
        dest = jnp.where(is_set & (dest < max_pixels), dest, max_pixels)
        src = jnp.arange(n_words * 32, dtype=jnp.int32).reshape(n_words, 32)
        ids = scatter_1d(jnp.full(max_pixels, n_pix, jnp.int32), dest, src)
    else:
        # One write per event (duplicates write the same id), touching N entries, not all H*W.
        # The values are ``target`` (pix wherever slot < P), the occupancy scatter's indices.
        ids = scatter_1d(jnp.full(max_pixels, n_pix, jnp.int32), slot, target.astype(jnp.int32))
    return ids, slot, n_active


def rank_table(occupied: jax.Array):
    """``(n_words * 32,)`` bool -> (words (n_words,) uint32, before (n_words,) int32 set bits in
    earlier words, total () int32)."""
    words = pack_bits(occupied)
    per_word = jax.lax.population_count(words).astype(jnp.int32)
    before = exclusive_prefix(per_word)
    return words, before, before[-1] + per_word[-1]


def bit_rank(words, before, pix, n_pix):
    """Set bits before position ``pix`` and whether ``pix`` itself is set, per ``(N,)`` entry.

    The rank of an active pixel is the number of active pixels before it. Packing the occupancy
    into 32-bit words makes the per-event lookup a gather from a small table (n_pix / 32 words
    and their prefix counts, ~0.2 MB for 1280x720, cache-resident) plus a popcount, instead of
    a gather from an (n_pix,) prefix count (or a binary search) that misses the cache per event.
    """
    # One int64 gather fetches both halves: the word's prefix count (high) and its bits (low).
    table = (before.astype(jnp.int64) << 32) | words.astype(jnp.int64)
    entry = gather_1d(table, jnp.minimum(pix, n_pix - 1) >> 5)
    word = entry.astype(jnp.uint32)
    bit = (pix & 31).astype(jnp.uint32)
    rank = (entry >> 32).astype(jnp.int32) + popcount_below(word, bit)
    return rank, (word >> bit) & 1 == 1


def count_windows(chunk: EventChunk, settings: CountSettings) -> SparseCounts:
    """Count events per active pixel and sliding window.

    Args:
        chunk: padded events (``t_rel`` us from the chunk start); events outside the sensor or
            at ``t_rel >= settings.span_us`` are ignored.
        settings: static window layout.

    Returns:
        :class:`SparseCounts` with ``(n_windows, P)`` ON, OFF and either-polarity counts.
    """
    check_chunk("count_windows", chunk)
    return _count_windows(chunk, settings)[0]


def count_windows_slots(chunk: EventChunk, settings: CountSettings) -> tuple[SparseCounts, jax.Array]:
    """:func:`count_windows` and the ``(N,)`` int32 slot of each counted event's pixel in
    ``pixel_ids`` (``P`` for events not counted or of overflowed pixels), which the counting
    computes anyway: for events inside the sensor and ``[0, span_us)`` it equals
    :func:`event_slots` on the returned ids, without that second pass over the events."""
    check_chunk("count_windows_slots", chunk)
    return _count_windows(chunk, settings)


@jax.jit(static_argnames=("settings",))
def _count_windows(chunk: EventChunk, settings: CountSettings) -> tuple[SparseCounts, jax.Array]:
    s = settings
    n_pix = s.width * s.height
    t = chunk.t_rel.astype(jnp.int32)
    x = chunk.x.astype(jnp.int32)
    y = chunk.y.astype(jnp.int32)
    # The span test instead of bin_idx < n_bins lets XLA fuse the division into the scatter index
    # (one fewer (N,) array written and read). Truncating division: t < 0 is dropped by keep.
    keep = (chunk.valid & (t >= 0) & (t < s.span_us) & (x >= 0) & (x < s.width) & (y >= 0) & (y < s.height))
    bin_idx = jax.lax.div(t, jnp.int32(s.bin_us))
    pix = jnp.where(keep, y * s.width + x, 0)
    ids, slot, n_active = active_pixels(pix, keep, n_pix, s.max_pixels)
    on = chunk.p != 0
    P = s.max_pixels
    # Two (bin, slot) scatter-adds, all events and ON events (OFF = all - ON), rather than one
    # over (bin, polarity, slot): a caller using only ``both`` lets XLA drop the ON table, which
    # halves the zero-filled table (its fill costs more than the scatter on CPU). Overflowed /
    # ignored events have slot == P and fall outside the flat range (mode="drop").
    flat = jnp.where(slot < P, bin_idx * P + slot, s.n_bins * P)
    zeros = jnp.zeros(s.n_bins * P, jnp.int32)
    per_bin_all = scatter_1d(zeros, flat, 1, op="add").reshape(s.n_bins, P)
    per_bin_on = scatter_1d(zeros, jnp.where(on, flat, s.n_bins * P), 1, op="add").reshape(s.n_bins, P)
    per_bin_off = per_bin_all - per_bin_on
    if s.frame_binary:
        per_bin_all, per_bin_on, per_bin_off = ((a > 0).astype(jnp.int32)
                                                for a in (per_bin_all, per_bin_on, per_bin_off))
    sums = _run_sums if s.frame_binary and s.frame_runs else _window_sums
    on_w, off_w = sums(per_bin_on, s), sums(per_bin_off, s)
    counts = SparseCounts(ids, n_active, on_w, off_w, sums(per_bin_all, s), n_active > P, s.width, s.height)
    return counts, slot


def _window_sums(per_bin: jax.Array, s: CountSettings) -> jax.Array:
    """(n_bins, P) -> (n_windows, P): window k sums bins [k*b, k*b + a)."""
    a = s.window_us // s.bin_us
    b = s.step_us // s.bin_us
    if a <= 8:
        # Few bins per window: a strided slices beat a prefix sum over all bins.
        return sum(per_bin[j: j + b * (s.n_windows - 1) + 1: b] for j in range(a))
    csum = jnp.concatenate([jnp.zeros_like(per_bin[:1]), jnp.cumsum(per_bin, axis=0, dtype=per_bin.dtype)], axis=0)
    start = jnp.arange(s.n_windows) * b
    return csum[start + a] - csum[start]


def _run_sums(active: jax.Array, s: CountSettings) -> jax.Array:
    """(n_bins, P) 0/1 -> (n_windows, P): runs of consecutive set bins within each window, i.e. its
    set bins whose previous bin is unset, the window's first bin counted when set."""
    onset = active - jnp.concatenate([jnp.zeros_like(active[:1]), jnp.minimum(active[:-1], active[1:])], axis=0)
    first = jnp.arange(s.n_windows) * (s.step_us // s.bin_us)
    return _window_sums(onset, s) + active[first] - onset[first]


def dense_counts(counts: jax.Array, pixel_ids: jax.Array, width: int, height: int) -> jax.Array:
    """Scatter sparse per-pixel values to full frames.

    Args:
        counts: ``(*, P)`` values per active pixel (any dtype; bool for masks).
        pixel_ids: ``(P,)`` int32 pixel ids ``y * width + x``; ids ``>= width * height`` are padding.
        width, height: static sensor size, px.

    Returns:
        ``(*, height, width)`` array of ``counts.dtype``, zero (False) off the active pixels.
    """
    return _dense(counts, pixel_ids, width, height)


@jax.jit(static_argnames=("width", "height"))
def _dense(counts, pixel_ids, width, height):
    lead = counts.shape[:-1]
    flat = counts.reshape(-1, counts.shape[-1])
    out = jnp.zeros((flat.shape[0], width * height), counts.dtype)
    out = out.at[:, pixel_ids].set(flat, mode="drop")
    return out.reshape(*lead, height, width)


def dense_mask(mask: jax.Array, pixel_ids: jax.Array, width: int, height: int) -> jax.Array:
    """``(*, P)`` bool per active pixel -> ``(*, height, width)`` bool frames (see :func:`dense_counts`)."""
    return dense_counts(mask.astype(jnp.bool_), pixel_ids, width, height)


@partial(jax.jit, static_argnames=("width", "height"))
def event_slots(chunk: EventChunk, pixel_ids: jax.Array, width: int, height: int) -> jax.Array:
    """Index of each event's pixel in an active-pixel list (to give events their blob label).

    Args:
        chunk: padded events.
        pixel_ids: ``(P,)`` int32 strictly ascending active pixel ids (padding ``>= width * height``
            after them), as :func:`count_windows` returns them.
        width, height: static sensor size, px.

    Returns:
        ``(N,)`` int32 slot in ``[0, P)``, or ``P`` for padding, off-sensor or inactive pixels;
        e.g. ``labels[jnp.minimum(slot, P - 1)] * (slot < P)`` labels the events.
    """
    P = pixel_ids.shape[0]
    n_pix = width * height
    n_words = -(-n_pix // 32)
    x, y = chunk.x.astype(jnp.int32), chunk.y.astype(jnp.int32)
    inside = chunk.valid & (x >= 0) & (x < width) & (y >= 0) & (y < height)
    pix = jnp.where(inside, y * width + x, 0)
    # Unique ascending ids: an id's index in the list is its rank among the set bits (O(N + P)
    # instead of a binary search per event).
    listed = jnp.where(pixel_ids < n_pix, pixel_ids, n_words * 32)
    occupied = scatter_1d(jnp.zeros(n_words * 32, jnp.bool_), listed, True)
    words, before, _ = rank_table(occupied)
    rank, present = bit_rank(words, before, pix, n_pix)
    return jnp.where(inside & present & (rank < P), rank, P).astype(jnp.int32)
