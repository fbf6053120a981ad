"""Padding to bucketed static sizes, so chunks of any length reuse a few compiled programs.

XLA compiles one program per input shape. Event chunks are padded to the next size of the form
``2**k`` or ``3 * 2**(k-1)`` (at most 50 % padding, about two buckets per octave) and carry a
``valid`` mask; every kernel ignores padded entries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

MIN_BUCKET = 1024
"""Smallest bucket, events: tiny chunks all share one program."""


def bucket_size(n: int, *, min_size: int = MIN_BUCKET) -> int:
    """Smallest ``2**k`` or ``3 * 2**(k-1)`` that is >= ``max(n, min_size)``."""
    if n < 0:
        raise ValueError(f"bucket_size: n must be >= 0, got {n}")
    n = max(int(n), int(min_size), 1)
    p = 1 << (n - 1).bit_length()  # next power of two >= n
    three_quarter = 3 * (p >> 2)
    return three_quarter if p >= 4 and three_quarter >= n else p


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class EventChunk:
    """One chunk of events padded to a static length ``N``; all fields have shape ``(N,)``."""

    t_rel: jax.Array
    """int32 time offset from the chunk start, us (padding: 0)."""
    x: jax.Array
    """int32 column, px (padding: 0)."""
    y: jax.Array
    """int32 row, px (padding: 0)."""
    p: jax.Array
    """int32 polarity, 0 = OFF, 1 = ON (padding: 0)."""
    valid: jax.Array
    """bool, False on padding."""

    @property
    def size(self) -> int:
        """Static padded length ``N``."""
        return int(self.t_rel.shape[0])


def pad_events(t_rel, x, y, p, *, size: int | None = None, min_size: int = MIN_BUCKET) -> EventChunk:
    """Pad host arrays of one chunk to a bucketed static length.

    Args:
        t_rel: ``(n,)`` integer us offsets from the chunk start, ``0 <= t_rel < 2**31``.
        x, y: ``(n,)`` integer pixel coordinates (non-negative).
        p: ``(n,)`` polarity, 0 = OFF, 1 = ON (any integer dtype or bool).
        size: padded length ``N``; default ``bucket_size(n, min_size=min_size)``.
        min_size: smallest bucket when ``size`` is not given.

    Returns:
        :class:`EventChunk` of numpy arrays (int32 / bool), shape ``(N,)`` each; jax converts them
        on the first kernel call.
    """
    arrays = [np.asarray(a) for a in (t_rel, x, y, p)]
    n = arrays[0].shape[0] if arrays[0].ndim == 1 else -1
    for name, a in zip(("t_rel", "x", "y", "p"), arrays):
        if a.ndim != 1 or a.shape[0] != n:
            raise ValueError(f"pad_events: {name} has shape {a.shape}, expected ({max(n, 0)},) like t_rel")
    size = bucket_size(n, min_size=min_size) if size is None else int(size)
    if size < n:
        raise ValueError(f"pad_events: size {size} is smaller than the chunk ({n} events)")
    if n:
        t = arrays[0]
        if int(t.min()) < 0 or int(t.max()) >= 2**31:
            raise ValueError(f"pad_events: t_rel must lie in [0, 2**31) us, got [{t.min()}, {t.max()}]")
        if int(arrays[1].min()) < 0 or int(arrays[2].min()) < 0:
            raise ValueError("pad_events: x and y must be non-negative")
    out = []
    for a in arrays:
        buf = np.zeros(size, np.int32)
        buf[:n] = a
        out.append(buf)
    valid = np.zeros(size, bool)
    valid[:n] = True
    return EventChunk(out[0], out[1], out[2], out[3], valid)


_BLOCK = 16


@jax.jit
def prefix_count(mask: jax.Array) -> jax.Array:
    """Inclusive running count of True along the last axis: ``(*, n)`` bool -> ``(*, n)`` int32.

    XLA's CPU cumsum is several times slower than a blocked form: within blocks of 16 the prefix
    sum is a matmul with an upper-triangular ones matrix (exact in float32, block sums <= 16), and
    the block totals are prefix-summed the same way, recursively.
    """
    n = mask.shape[-1]
    if n >= 2**24:
        return jnp.cumsum(mask, axis=-1, dtype=jnp.int32)
    return _blocked_cumsum(mask.astype(jnp.float32))


def _blocked_cumsum(v: jax.Array) -> jax.Array:
    n = v.shape[-1]
    if n <= _BLOCK:
        return jnp.cumsum(v, axis=-1).astype(jnp.int32)
    pad = (-n) % _BLOCK
    r = jnp.pad(v, [(0, 0)] * (v.ndim - 1) + [(0, pad)]).reshape(v.shape[:-1] + (-1, _BLOCK))
    inner = r @ jnp.triu(jnp.ones((_BLOCK, _BLOCK), jnp.float32))
    totals = inner[..., -1]
    # Totals of a row stay < 2**24, so the float32 matmuls of the next level are exact too.
    before = _blocked_cumsum(totals) - totals.astype(jnp.int32)
    out = inner.astype(jnp.int32) + before[..., None]
    return out.reshape(v.shape[:-1] + (-1,))[..., :n]


def exclusive_prefix(v: jax.Array) -> jax.Array:
    """Exclusive running sum along the last axis of ``(*, n)`` int32 with row totals < 2**24.

    Two float32 matmuls, exact below 2**24, for tables that gathers read: a blocked prefix sum
    whose levels are combined by adds gets those adds fused into every gather (XLA CPU recomputes
    them per gathered element), while a matmul result is always materialized. With blocks of
    ``b ~ sqrt(n)`` the second matmul ``[v_blocks | block_offsets] @ [[strict triu], [ones]]``
    yields the prefix directly, in ``n * b`` multiply-adds.
    """
    n = v.shape[-1]
    lead = v.shape[:-1]
    if n >= 2**24 or n < 2:
        return jnp.cumsum(v, axis=-1, dtype=jnp.int32) - v
    b = -(-math.isqrt(n - 1) // 8) * 8 + 8
    m = -(-n // b)
    a = jnp.pad(v.astype(jnp.float32), [(0, 0)] * len(lead) + [(0, m * b - n)]).reshape(lead + (m, b))
    block_before = a.sum(axis=-1) @ jnp.triu(jnp.ones((m, m), jnp.float32), k=1)
    upper = jnp.concatenate([jnp.triu(jnp.ones((b, b), jnp.float32), k=1), jnp.ones((1, b), jnp.float32)])
    out = jnp.concatenate([a, block_before[..., None]], axis=-1) @ upper
    return out.reshape(lead + (m * b,))[..., :n].astype(jnp.int32)


def pack_bits(mask: jax.Array) -> jax.Array:
    """``(*, n)`` bool -> ``(*, ceil(n / 32))`` uint32 words, bit ``j`` of word ``w`` = entry ``32 w + j``."""
    n = mask.shape[-1]
    lead = mask.shape[:-1]
    n_words = -(-n // 32)
    m = jnp.pad(mask, [(0, 0)] * len(lead) + [(0, n_words * 32 - n)]).reshape(lead + (n_words, 32))
    bits = jnp.left_shift(jnp.uint32(1), jnp.arange(32, dtype=jnp.uint32))
    return jnp.sum(jnp.where(m, bits, jnp.uint32(0)), axis=-1, dtype=jnp.uint32)


def popcount_below(words: jax.Array, bit: jax.Array) -> jax.Array:
    """Set bits of ``words`` (uint32) strictly below position ``bit`` (0..31), int32."""
    below = jnp.left_shift(jnp.uint32(1), bit.astype(jnp.uint32)) - jnp.uint32(1)
    return jax.lax.population_count(words & below).astype(jnp.int32)


def select_bit(word: jax.Array, r: jax.Array) -> jax.Array:
    """Position (0..31) of the ``r``-th (0-based) set bit of uint32 ``word``, for ``r < popcount``:
    a binary search over positions by popcount of the bits below."""
    pos = jnp.zeros(jnp.shape(r), jnp.int32)
    for k in (16, 8, 4, 2, 1):
        pos = jnp.where(popcount_below(word, pos + k) <= r, pos + k, pos)
    return pos


@partial(jax.jit, static_argnums=(1,))
def compact_indices(mask: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """Positions of True along the last axis, in order: a fast ``nonzero(size=...)``.

    Args:
        mask: ``(*, n)`` bool.
        size: static number of output slots.

    Returns:
        ``(index (*, size) int32 ascending, padded with n; count (*,) int32 number of True)``.
        Past the capacity (``count > size``) the index holds the first ``size`` True positions.
    """
    n = mask.shape[-1]
    if 8 * size <= n and n < 2**24:
        return _compact_words(mask, size)
    rank = prefix_count(mask)
    count = rank[..., -1] if n else jnp.zeros(mask.shape[:-1], jnp.int32)
    # Slot `size` of each row is a sink for False entries and for True ones past the capacity.
    dest = jnp.where(mask & (rank <= size), rank - 1, size)
    lead = mask.shape[:-1]
    rows = int(np.prod(lead, dtype=int))
    flat_dest = dest.reshape(-1, n) + (jnp.arange(rows, dtype=jnp.int32) * (size + 1))[:, None]
    src = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), flat_dest.shape)
    out = scatter_1d(jnp.full(flat_dest.shape[0] * (size + 1), n, jnp.int32), flat_dest.reshape(-1), src.reshape(-1))
    return out.reshape(lead + (size + 1,))[..., :size], count


def _compact_words(mask: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
    """Sparse capacity (``size <= n / 8``): one pass packs the mask into 32-bit words; the rest
    works per output slot. Slot ``s`` lies in the last word whose exclusive popcount prefix is
    ``<= s`` (a binary search over words), at the ``r``-th set bit of that word (a binary search
    by popcount over bit positions): ``O(n + size log n)`` instead of a prefix sum over ``n``."""
    n = mask.shape[-1]
    words = pack_bits(mask)
    pop = jax.lax.population_count(words).astype(jnp.int32)
    before = exclusive_prefix(pop)
    n_words = words.shape[-1]
    count = before[..., -1] + pop[..., -1]
    lead = mask.shape[:-1]
    rows = int(np.prod(lead, dtype=int))
    # Flat 1-D gathers with a row offset: XLA CPU runs batched take_along_axis gathers several
    # times slower, and the flat ones fuse the whole search into one loop.
    base = (jnp.arange(rows, dtype=jnp.int32) * n_words).reshape(lead + (1,))
    before_flat, words_flat = before.reshape(-1), words.reshape(-1)
    s = jnp.broadcast_to(jnp.arange(size, dtype=jnp.int32), lead + (size,))
    w = jnp.zeros_like(s)
    step = 1 << max(n_words - 1, 0).bit_length()
    while step >= 1:
        cand = jnp.minimum(w + step, n_words - 1)
        w = jnp.where(gather_1d(before_flat, base + cand) <= s, cand, w)
        step //= 2
    pos = select_bit(gather_1d(words_flat, base + w), s - gather_1d(before_flat, base + w))
    return jnp.where(s < count[..., None], w * 32 + pos, n).astype(jnp.int32), count


_SCALAR_SCATTER = jax.lax.ScatterDimensionNumbers(update_window_dims=(), inserted_window_dims=(0,),
                                                  scatter_dims_to_operand_dims=(0,))


def scatter_1d(table: jax.Array, index: jax.Array, updates, *, op: str = "set") -> jax.Array:
    """``table.at[index].set(updates, mode="drop")`` (or ``.add`` / ``.min`` / ``.max`` with ``op``) for a 1-D
    table and an index array of any shape.

    ``jnp``'s ``.at[]`` lowers to a scatter of ``(N, 1)`` windows; a scatter of scalars (the index
    dimension inserted) runs its per-element loop ~30 % faster on XLA CPU (measured at 0.8 M
    random int32 indices: set 4.3 -> 3.2 ms, add 3.0 -> 2.1 ms). Out-of-range indices are dropped.
    """
    updates = jnp.broadcast_to(jnp.asarray(updates, table.dtype), index.shape)
    scatter = {"set": jax.lax.scatter, "add": jax.lax.scatter_add, "min": jax.lax.scatter_min,
               "max": jax.lax.scatter_max}[op]
    return scatter(table, index[..., None], updates, _SCALAR_SCATTER, mode=jax.lax.GatherScatterMode.FILL_OR_DROP)


_SCALAR_GATHER = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))


def gather_1d(table: jax.Array, index: jax.Array) -> jax.Array:
    """``table[index]`` for a 1-D table and an index array of any shape (clipped into range).

    The scalar form of the gather (slice dimension collapsed) instead of ``jnp`` indexing's
    ``(N, 1)`` windows: about 2x faster on XLA CPU (measured: 0.8 M random int32 lookups in a
    28,800-entry int64 table, 1.35 -> 0.64 ms).
    """
    return jax.lax.gather(table, index[..., None], _SCALAR_GATHER, (1,), mode=jax.lax.GatherScatterMode.CLIP)


def check_chunk(where: str, chunk: EventChunk, **per_event) -> None:
    """ValueError unless all chunk fields and the named per-event arrays are ``(N,)``."""
    n = chunk.t_rel.shape
    arrays = dict(x=chunk.x, y=chunk.y, p=chunk.p, valid=chunk.valid, **per_event)
    if len(n) != 1:
        raise ValueError(f"{where}: chunk.t_rel must have shape (N,), got {n}")
    for name, a in arrays.items():
        if a.shape != n:
            raise ValueError(f"{where}: {name} has shape {a.shape}, expected {n} like chunk.t_rel")
