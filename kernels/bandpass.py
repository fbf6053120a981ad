"""Temporal band-pass: keep pixels whose window count implies a blink rate in a band.

ring-marker-localization.txt Sec. III-A and ring-marker-localization-and-attitude.txt Sec. III-B
(Algorithm 1, lines 4-8): at N frames/s, a pixel with n events in a window of W frames blinks at
``f = N * n / (2 W)`` Hz (one ON and one OFF event per period). With the window given in us,
``N / W = 1e6 / window_us``, so ``f_hz = n * 1e6 / (2 * window_us)`` and the band
``[f_lo_hz, f_hi_hz]`` becomes the count band ``[2 f_lo window_us / 1e6, 2 f_hi window_us / 1e6]``.
The alternative, Metavision's blinking-frame idea, keeps pixels whose ON and OFF counts both
reach a floor. Both work on any ``(*, P)`` (sparse) or ``(*, H, W)`` (dense) count arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class BandpassSettings:
    """Blink-rate band of Algorithm 1; numeric fields (jax leaves: changing them does not recompile)."""

    f_lo_hz: float = 30.0
    """Lowest accepted blink rate, Hz (papers: band around the 40 Hz ring)."""
    f_hi_hz: float = 50.0
    """Highest accepted blink rate, Hz."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class OnOffSettings:
    """Metavision-style blinking test; numeric field (a jax leaf)."""

    min_each: int = 1
    """Both the ON and the OFF count of a pixel in the window must reach this, events."""


def blink_rate_hz(counts: jax.Array, window_us) -> jax.Array:
    """Blink rate implied by a window count, Hz: ``f = n * 1e6 / (2 * window_us)`` (papers' N*n/(2W)).

    Args:
        counts: ``(*,)`` integer events per pixel in the window.
        window_us: window length, us (scalar or broadcastable to ``counts``).

    Returns:
        ``(*,)`` float64 rate, Hz.
    """
    return jnp.asarray(counts, jnp.float64) * 1e6 / (2.0 * jnp.asarray(window_us, jnp.float64))


@jax.jit
def band_pass(counts: jax.Array, window_us, settings: BandpassSettings) -> jax.Array:
    """Algorithm 1 lines 4-8: True where ``f_lo_hz <= blink_rate_hz(counts) <= f_hi_hz``.

    Args:
        counts: ``(*,)`` integer counts of either polarity per pixel (and window).
        window_us: window length, us (scalar, or broadcastable: one per window).
        settings: the rate band.

    Returns:
        ``(*,)`` bool mask; zero counts never pass (even with ``f_lo_hz <= 0``).
    """
    f = blink_rate_hz(counts, window_us)
    return (counts > 0) & (f >= settings.f_lo_hz) & (f <= settings.f_hi_hz)


@jax.jit
def on_off_pass(on: jax.Array, off: jax.Array, settings: OnOffSettings) -> jax.Array:
    """True where both ``on >= min_each`` and ``off >= min_each`` (and at least one event).

    Args:
        on, off: ``(*,)`` integer ON and OFF counts of the same pixels and windows.
        settings: the floor.

    Returns:
        ``(*,)`` bool mask.
    """
    floor = jnp.maximum(settings.min_each, 1)
    return (on >= floor) & (off >= floor)
