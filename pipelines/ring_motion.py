"""The ring's image motion within a window, and its events moved to the window's mid time.

A window holds ``window_frames x frame_us`` (80 ms) of events: at 3.8 m and 1.5 m/s the ring's image
moves ~20 px in it, so the union of its positions is ~20 px wider along the motion than the ring at
any instant, and the papers' extreme points and the conic see that union. Event cameras time each
event to the microsecond, so the usual remedy (motion compensation, as in contrast maximisation,
Gallego et al., CVPR 2018) applies: move each event along the image velocity to a common time,
``x' = x - v (t - t_mid)``, and build the ring's image from the moved events.

Velocity: the ring blinks, so its events come in one burst per edge (every half period). The burst
centroids of all events of the ring's cleaned region (not only its band-passed pixels: the band-pass
keeps a pixel only when the ring covered it for most of the window's edges, i.e. it drops the ends
of the motion, and the centroid of a fixed pixel set then runs ~3x too fast) follow the ring's image
centre; a straight line through them over time is the velocity (the drone's acceleration changes it
by < 1 px over a window). Each burst counts once, so the ON and OFF edges' unequal event counts do
not weigh the fit.
"""

from __future__ import annotations

import numpy as np


def burst_index(t_us: np.ndarray, freq_hz: float) -> np.ndarray:
    """(n,) index of the blink edge (burst) each event belongs to, from 0.

    Edges come every half period; their phase is the circular mean of the event times modulo the
    half period, and each event joins the edge nearest before or after it."""
    half_us = 0.5e6 / freq_hz
    phase_us = np.angle(np.mean(np.exp(2j * np.pi * t_us / half_us))) / (2 * np.pi) * half_us
    k = np.floor((t_us - phase_us) / half_us + 0.5).astype(np.int64)
    return k - k.min()


def burst_velocity(t_us: np.ndarray, x: np.ndarray, y: np.ndarray, freq_hz: float,
                   min_burst_fraction: float = 0.2) -> np.ndarray | None:
    """(2,) image velocity of the ring (px/us) from its events' burst centroids; None with < 3 bursts.

    A burst with fewer events than ``min_burst_fraction`` of the median burst (an edge cut by the
    window's start or end, stray events between edges) is left out."""
    if t_us.size < 10:
        return None
    t = t_us.astype(np.float64)
    k = burst_index(t, freq_hz)
    n = np.bincount(k)
    ok = n > min_burst_fraction * np.median(n[n > 0])
    if ok.sum() < 3:
        return None
    tb = np.bincount(k, t)[ok] / n[ok]
    tb = tb - tb.mean()
    den = float(tb @ tb)
    if not den > 0:
        return None
    xb = np.bincount(k, x.astype(np.float64))[ok] / n[ok]
    yb = np.bincount(k, y.astype(np.float64))[ok] / n[ok]
    return np.array([tb @ (xb - xb.mean()), tb @ (yb - yb.mean())]) / den


def compensated_image(t_us: np.ndarray, x: np.ndarray, y: np.ndarray, velocity: np.ndarray, t_mid_us: float,
                      width: int, height: int, min_events: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (m, 2) (x column, y row) of the events moved to ``t_mid_us`` along ``velocity`` (px/us),
    and their event counts (m,); a pixel needs ``min_events`` moved events.

    Each moved event lands on the pixel nearest its moved position; positions outside the sensor are
    dropped."""
    dt = t_us.astype(np.float64) - t_mid_us
    u = np.rint(x - velocity[0] * dt).astype(np.int64)
    v = np.rint(y - velocity[1] * dt).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    counts = np.bincount(v[inside] * width + u[inside], minlength=width * height)
    ids = np.flatnonzero(counts >= min_events)
    return np.stack([ids % width, ids // width], axis=1).astype(np.float64), counts[ids].astype(np.float64)
