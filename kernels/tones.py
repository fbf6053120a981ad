"""Per-blob signed signals at the time quantum, and the exact tone bank computed from them.

:func:`evproc.kernels.frequency.tone_bank` evaluates ``S_b(f) = sum_{i in b} s_i exp(-2 pi i f t_i)``
(``s_i`` = +1 ON, -1 OFF) per event and frequency: N x F phases and 2 N x F scatter-adds, so its cost
grows with the events. Event times are whole microseconds, so the same sum is, without any
approximation, one over the per-blob signal ``C_b[t] = sum_{i in b, t_i = t} s_i`` (thesis Eq. 4.1
with a 1 us bin, event-led-relative-pose-thesis.txt): ``S_b(f) = sum_t C_b[t] e(f t)``. Splitting
``t = q R + r`` (``0 <= r < R``), ``e(f t) = e(f q R) e(f r)``, so

    S_b(f) = sum_q e(f q R) * sum_r C_b[q R + r] e(f r)

is one matmul of ``C`` reshaped ``(B Q, R)`` by the ``(R, 2F)`` table of ``e(f r)`` and a Q-term complex
sum: ``B T 2F`` multiply-adds after one scatter of the events, whatever their number (an LED-dense
window's 8-16 blobs over 20 ms cost under a tenth of the per-event sum). The binned signal of
:func:`evproc.kernels.frequency.blob_frequency` (bins of ``bin_us``) is a reshape-sum of the same ``C``.

Preconditions: every event of blobs ``1..rows`` has ``0 <= t_rel < span_us`` (callers check; events
outside would be dropped from ``C``).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp

from ._static import EventChunk, check_chunk, scatter_1d
from .frequency import cos_sin_turns


def blob_signal(chunk: EventChunk, segment: jax.Array, rows: int, span_us: int) -> jax.Array:
    """``(rows, span_us)`` float64 per-blob signed event sums per microsecond.

    Args:
        chunk: padded events (``t_rel`` us).
        segment: ``(N,)`` int32 blob id per event; ids ``1..rows`` are kept (row ``id - 1``), others
            and events outside ``[0, span_us)`` ignored.
        rows, span_us: static table shape.
    """
    check_chunk("blob_signal", chunk, segment=jnp.asarray(segment))
    return _blob_signal(chunk, jnp.asarray(segment, jnp.int32), int(rows), int(span_us))


@partial(jax.jit, static_argnums=(2, 3))
def _blob_signal(chunk, segment, rows, span_us):
    t = chunk.t_rel.astype(jnp.int32)
    ok = chunk.valid & (segment >= 1) & (segment <= rows) & (t >= 0) & (t < span_us)
    flat = jnp.where(ok, (segment - 1) * span_us + t, rows * span_us)
    sign = jnp.where(chunk.p != 0, 1.0, -1.0)
    return scatter_1d(jnp.zeros(rows * span_us, jnp.float64), flat, sign, op="add").reshape(rows, span_us)


def signal_tone_bank(signal: jax.Array, n_events: jax.Array, freqs_hz: jax.Array):
    """:func:`evproc.kernels.frequency.tone_bank` from per-blob signals at 1 us.

    Args:
        signal: ``(B, T)`` float64 signed sums per microsecond from :func:`blob_signal` (t = 0 at column 0).
        n_events: ``(B,)`` events of each blob (the denominators of coherence and snr).
        freqs_hz: ``(F,)`` candidate frequencies, Hz.

    Returns:
        ``(best (B,) int32, coherence (B, F), snr (B, F))`` as ``tone_bank`` defines them; equal to
        its per-event sums up to float64 rounding (summation order and phase reduction: ~1e-13 of
        ``n`` in ``|S|``).
    """
    signal = jnp.asarray(signal, jnp.float64)
    freqs_hz = jnp.asarray(freqs_hz, jnp.float64)
    if signal.ndim != 2 or freqs_hz.ndim != 1 or jnp.shape(n_events) != signal.shape[:1]:
        raise ValueError(f"signal_tone_bank: need signal (B, T), n_events (B,), freqs_hz (F,); got "
                         f"{signal.shape}, {jnp.shape(n_events)}, {freqs_hz.shape}")
    return _signal_tone_bank(signal, jnp.asarray(n_events, jnp.float64), freqs_hz)


@jax.jit
def _signal_tone_bank(signal, n_events, freqs_hz):
    B, T = signal.shape
    R = 1 << max((math.isqrt(max(T - 1, 1)) + 1).bit_length() - 1, 0)  # power of two near sqrt(T)
    Q = -(-T // R)
    c = jnp.pad(signal, ((0, 0), (0, Q * R - T))).reshape(B * Q, R)
    f_us = freqs_hz * 1e-6
    # Phases in turns reduced modulo 1 in float64 before the trig, as tone_bank does.
    cos_r, sin_r = cos_sin_turns(jnp.mod(jnp.arange(R, dtype=jnp.float64)[:, None] * f_us, 1.0))
    cos_q, sin_q = cos_sin_turns(jnp.mod((jnp.arange(Q, dtype=jnp.float64) * R)[:, None] * f_us, 1.0))
    F = freqs_hz.shape[0]
    g = jnp.matmul(c, jnp.concatenate([cos_r, sin_r], axis=1), precision=jax.lax.Precision.HIGHEST)
    g = g.reshape(B, Q, 2 * F)
    gc, gs = g[..., :F], g[..., F:]
    re = jnp.sum(gc * cos_q - gs * sin_q, axis=1)
    im = jnp.sum(gs * cos_q + gc * sin_q, axis=1)
    pw = re * re + im * im
    nn = jnp.maximum(n_events, 1.0)[:, None]
    return jnp.argmax(pw, axis=-1).astype(jnp.int32), pw / (nn * nn), pw / nn
