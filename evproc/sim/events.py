"""Event generation from LED edges: a first-order photoreceptor and a per-pixel contrast threshold.

Model (assumptions in docs/simulator.md). A pixel sees log intensity ``L = ln(1 + I)`` with ``I``
the LED's contrast over the background (Gaussian blob, see optics). The photoreceptor is a
first-order low-pass whose time constant grows as light gets dimmer,
``tau = tau_min_us + tau_bg_us / (1 + I)`` (bandwidth ~ photocurrent). Driven by a square wave
(ON for ``T_on``, OFF for ``T_off``) it settles to a periodic swing between

    x_hi = dL (1 - e^-a) / (1 - e^-(a+b)),   x_lo = x_hi e^-b,   a = T_on / tau, b = T_off / tau,

so a pixel too dim for the pulse length swings less than ``dL`` and makes fewer or no events at
high frequency (the thesis's Fig. 4.2 effect). A rising edge emits ON events where the response
``dL - (dL - x_lo) e^(-t/tau)`` crosses ``x_lo + j C`` (j = 1..floor(S / C), ``S = x_hi - x_lo``):
``t_j = -tau ln(1 - j C / (dL - x_lo))``; a falling edge emits OFF events at
``t_j = -tau ln(1 - j C / x_hi)``. ``C`` is the pixel's threshold (mismatch map). Each event gets a
fixed latency plus near-Gaussian jitter proportional to ``tau`` (dim pixels jitter more), a refractory
gap to the previous event of the burst, and is clamped to 1 us before the next edge, so a pixel
fires the same n events on both edges and polarities alternate per pixel for a static LED.

Randomness comes from a counter-based hash (splitmix64) of (seed, emitter, edge number, pixel,
event number): the output does not depend on how time is sliced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from evproc.errors import SimulationError

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
MAX_SLOTS = 1 << 23  # event slots one kernel call may allocate (~90 MB)


@dataclass(frozen=True)
class SensorSettings:
    """Pixel parameters of the event sensor (EVK4-like defaults)."""

    contrast_threshold: float = 0.25
    """Mean log-intensity step per event (ON and OFF)."""
    threshold_mismatch: float = 0.06
    """Relative standard deviation of the per-pixel threshold (fixed-pattern)."""
    tau_bg_us: float = 400.0
    """Photoreceptor time constant at background illumination, us."""
    tau_min_us: float = 4.0
    """Photoreceptor time constant in bright light, us."""
    latency_us: float = 15.0
    """Fixed readout latency added to every LED event, us."""
    jitter_frac: float = 0.08
    """Timestamp jitter standard deviation as a fraction of tau."""
    refractory_us: float = 3.0
    """Minimum gap between two events of one pixel in a burst, us."""
    max_events_per_edge: int = 12
    """Cap on events one pixel emits for one edge."""
    min_contrast: float = 0.05
    """Pixels whose contrast over background is below this are skipped (cost bound)."""

    def __post_init__(self) -> None:
        if not (self.contrast_threshold > 0):
            raise SimulationError(f"sensor contrast_threshold must be > 0, got {self.contrast_threshold}")
        if not (0 <= self.threshold_mismatch < 0.5):
            raise SimulationError(f"sensor threshold_mismatch must be in [0, 0.5), got {self.threshold_mismatch}")
        for name in ("tau_bg_us", "tau_min_us"):
            if not (getattr(self, name) > 0):
                raise SimulationError(f"sensor {name} must be > 0, got {getattr(self, name)}")
        if self.max_events_per_edge < 1:
            raise SimulationError(f"sensor max_events_per_edge must be >= 1, got {self.max_events_per_edge}")


def threshold_map(seed: int, width: int, height: int, settings: SensorSettings) -> np.ndarray:
    """Per-pixel contrast thresholds, (height, width) float64, fixed for a seed."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x7E5])))
    rel = 1.0 + settings.threshold_mismatch * rng.standard_normal((height, width))
    return settings.contrast_threshold * np.clip(rel, 0.3, None)


@nb.njit(cache=True, inline="always")
def _mix(z):
    # splitmix64 finaliser (Steele et al. 2014): a bijective avalanche on uint64.
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True, inline="always")
def _normal(key):
    # Irwin-Hall: the sum of four 16-bit uniforms from one hash, centred and scaled to unit
    # variance; a near-Gaussian (bounded at +-3.46 sigma) at a fraction of Box-Muller's cost.
    h = _mix(key)
    m = np.uint64(0xFFFF)
    acc = float(h & m) + float((h >> np.uint64(16)) & m) + float((h >> np.uint64(32)) & m) + float(h >> np.uint64(48))
    return (acc * (1.0 / 65536.0) - 2.0) * 1.7320508075688772


@nb.njit(cache=True)
def _pixel_swing(peak, d2, sigma, t_on, t_off, tau_bg, tau_min):
    contrast = peak * math.exp(-0.5 * d2 / (sigma * sigma))
    dl = math.log1p(contrast)
    tau = tau_min + tau_bg / (1.0 + contrast)
    ea, eb = math.exp(-t_on / tau), math.exp(-t_off / tau)
    x_hi = dl * (1.0 - ea) / (1.0 - ea * eb)
    return contrast, dl, tau, x_hi, x_hi * eb


@nb.njit(cache=True)
def _reach_px(peak, sigma, min_contrast):
    # Radius where the Gaussian blob falls to min_contrast: peak exp(-r^2 / 2 sigma^2) = min_contrast.
    if peak <= min_contrast:
        return -1
    return math.ceil(sigma * math.sqrt(2.0 * math.log(peak / min_contrast)))


@nb.njit(cache=True)
def _edge_events(i, t_edge, u, v, sigma, peak, rising, t_on, t_off, key, thr, tau_bg, tau_min, latency,
                 jitter_frac, refractory, max_n, min_contrast, out_t, out_x, out_y, out_p, start):
    height, width = thr.shape
    radius = _reach_px(peak[i], sigma[i], min_contrast)
    cx, cy = round(u[i]), round(v[i])
    x0, x1 = max(cx - radius, 0), min(cx + radius, width - 1)
    y0, y1 = max(cy - radius, 0), min(cy + radius, height - 1)
    pulse = t_on[i] if rising[i] else t_off[i]
    pol = 1 if rising[i] else 0
    k = start
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            d2 = (x - u[i]) ** 2 + (y - v[i]) ** 2
            contrast, dl, tau, x_hi, x_lo = _pixel_swing(peak[i], d2, sigma[i], t_on[i], t_off[i], tau_bg, tau_min)
            if contrast < min_contrast:
                continue
            c = thr[y, x]
            n = min(int((x_hi - x_lo) / c), max_n)
            if n <= 0:
                continue
            pkey = key[i] ^ _mix(np.uint64(y * width + x) + _GOLDEN)
            span = dl - x_lo if rising[i] else x_hi
            prev = -1e300
            for j in range(1, n + 1):
                dt = -tau * math.log(1.0 - j * c / span)
                dt += latency + jitter_frac * tau * _normal(pkey + np.uint64(j) * _GOLDEN)
                # Keep the burst inside its half period: a pixel that fired n ON events fires n OFF
                # events, so polarities alternate even where latency rivals the pulse length.
                dt = min(max(dt, prev + refractory, 0.0), pulse - 1.0)
                prev = dt
                out_t[k] = math.floor(t_edge[i] + dt)
                out_x[k] = x
                out_y[k] = y
                out_p[k] = pol
                k += 1
    return k - start


@nb.njit(cache=True)
def _edges_to_events(t_edge, u, v, sigma, peak, rising, t_on, t_off, key, thr,
                     tau_bg, tau_min, latency, jitter_frac, refractory, max_n, min_contrast):
    # One pass into per-edge slots sized by the bound (2 r + 1)^2 max_n, then compaction: cheaper
    # than counting first, since the per-pixel exp/log work dominates.
    n_edges = t_edge.shape[0]
    bound = np.zeros(n_edges + 1, dtype=np.int64)
    for i in range(n_edges):
        r = _reach_px(peak[i], sigma[i], min_contrast)
        bound[i + 1] = bound[i] + ((2 * r + 1) ** 2 * max_n if r >= 0 else 0)
    tmp_t = np.empty(bound[n_edges], dtype=np.int64)
    tmp_x = np.empty(bound[n_edges], dtype=np.uint16)
    tmp_y = np.empty(bound[n_edges], dtype=np.uint16)
    tmp_p = np.empty(bound[n_edges], dtype=np.uint8)
    counts = np.zeros(n_edges, dtype=np.int64)
    for i in range(n_edges):
        counts[i] = _edge_events(i, t_edge, u, v, sigma, peak, rising, t_on, t_off, key, thr, tau_bg, tau_min,
                                 latency, jitter_frac, refractory, max_n, min_contrast,
                                 tmp_t, tmp_x, tmp_y, tmp_p, bound[i])
    total = counts.sum()
    out_t = np.empty(total, dtype=np.int64)
    out_x = np.empty(total, dtype=np.uint16)
    out_y = np.empty(total, dtype=np.uint16)
    out_p = np.empty(total, dtype=np.uint8)
    k = 0
    for i in range(n_edges):
        b = bound[i]
        for j in range(counts[i]):
            out_t[k] = tmp_t[b + j]
            out_x[k] = tmp_x[b + j]
            out_y[k] = tmp_y[b + j]
            out_p[k] = tmp_p[b + j]
            k += 1
    return out_t, out_x, out_y, out_p


def sort_slice(t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray, t0_us: int, t1_us: int):
    """Events (N,) with t0_us <= t < t1_us, sorted by (t, y, p, x) (the EVT 3.0 writer's order); x, y < 2048.

    Packs each event into one int64 key (t << 23 | y << 12 | p << 11 | x) and sorts the keys: numpy's
    SIMD sort beat a numba counting sort here (30 vs 60 ms per M events), and unpacking needs no gather.
    """
    keep = (t >= t0_us) & (t < t1_us)
    key = (t[keep].astype(np.int64) << 23) | (y[keep].astype(np.int64) << 12)
    key |= (p[keep].astype(np.int64) << 11) | x[keep].astype(np.int64)
    key.sort()
    return (key >> 23, (key & 0x7FF).astype(np.uint16), ((key >> 12) & 0x7FF).astype(np.uint16),
            ((key >> 11) & 1).astype(np.uint8))


def edge_keys(seed: int, emitter: np.ndarray, edge_number: np.ndarray, rising: np.ndarray, stream: int = 0) -> np.ndarray:
    """Hash keys (N,) uint64 naming each edge globally: (seed, stream, emitter, edge number, polarity)."""
    with np.errstate(over="ignore"):
        k = np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GOLDEN
        k = k ^ (np.uint64(stream) << np.uint64(56))
        k = k + (emitter.astype(np.uint64) << np.uint64(40))
        k = k + (edge_number.astype(np.int64).astype(np.uint64) << np.uint64(1)) + rising.astype(np.uint64)
        for _ in range(2):
            k = (k ^ (k >> np.uint64(31))) * np.uint64(0xBF58476D1CE4E5B9)
    return k


def edges_to_events(
    *,
    t_edge_us: np.ndarray,
    uv: np.ndarray,
    sigma_px: np.ndarray,
    peak: np.ndarray,
    rising: np.ndarray,
    t_on_us: np.ndarray,
    t_off_us: np.ndarray,
    key: np.ndarray,
    thresholds: np.ndarray,
    settings: SensorSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Events (t int64 us, x, y uint16, p uint8), unsorted, of N LED edges.

    t_edge_us (N,) float64 edge times; uv (N, 2) blob centres px; sigma_px, peak (N,); rising (N,)
    bool; t_on_us / t_off_us (N,) the square wave's ON / OFF durations; key (N,) uint64 from
    :func:`edge_keys`; thresholds (H, W) from :func:`threshold_map`. Edges with a peak below
    ``min_contrast`` or a non-finite centre make no events.
    """
    s = settings
    ok = (peak > s.min_contrast) & np.all(np.isfinite(uv), axis=1)
    cols = [np.ascontiguousarray(a[ok], dtype=dt) for a, dt in (
        (t_edge_us, np.float64), (uv[:, 0], np.float64), (uv[:, 1], np.float64), (sigma_px, np.float64),
        (peak, np.float64), (rising, np.bool_), (t_on_us, np.float64), (t_off_us, np.float64), (key, np.uint64))]
    thr = np.ascontiguousarray(thresholds, dtype=np.float64)
    # The kernel allocates (2 r + 1)^2 max_n slots per edge; batch the edges so that close, large
    # blobs cannot make one call allocate gigabytes (memory stays bounded whatever the range).
    reach = np.ceil(cols[3] * np.sqrt(2.0 * np.log(cols[4] / s.min_contrast)))
    slots = np.cumsum((2 * reach + 1) ** 2 * s.max_events_per_edge)
    cuts = np.searchsorted(slots, np.arange(1, int(slots[-1] // MAX_SLOTS) + 1) * MAX_SLOTS) if slots.size else []
    bounds = [0, *[int(c) + 1 for c in cuts], len(slots)]
    parts = []
    for i0, i1 in zip(bounds[:-1], bounds[1:]):
        if i1 > i0:
            parts.append(_edges_to_events(*(c[i0:i1] for c in cols), thr, float(s.tau_bg_us), float(s.tau_min_us),
                                          float(s.latency_us), float(s.jitter_frac), float(s.refractory_us),
                                          int(s.max_events_per_edge), float(s.min_contrast)))
    if not parts:
        return (np.empty(0, np.int64), np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))
