"""Everything in a recording that is not the marker: sensor noise and distractors.

- Background activity: Poisson events, uniform over pixels and time, random polarity.
- Hot pixels: a few fixed pixels firing Poisson at a high rate.
- Static bright light: a disc whose pixels have a raised noise rate (shot noise) but no signal.
- Mains flicker lamp: a blob whose intensity follows ``1 + m cos(2 pi f t)`` (f = 100/120 Hz,
  twice the mains frequency); events at the analytic crossings of log-intensity levels.
- Waving branch: a dark vertical bar oscillating sideways; each pixel it sweeps emits an OFF burst
  when the leading edge darkens it and an ON burst when the trailing edge clears it.

Randomness is drawn per fixed time block (``block_us``) or per lamp/branch period from
``SeedSequence([seed, stream, block])``, and results are clipped to the requested slice, so the
output does not depend on the slice length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import SimulationError
from evproc.events import Events

_S_BA, _S_HOT, _S_STATIC, _S_LAMP, _S_BRANCH, _S_LAYOUT = 11, 12, 13, 14, 15, 16


@dataclass(frozen=True)
class NoiseSettings:
    """Sensor noise and distractor scene elements (positions as fractions of width/height)."""

    ba_rate_hz: float = 0.5
    """Background-activity rate per pixel, Hz."""
    hot_pixels: int = 16
    """Number of hot pixels."""
    hot_rate_hz: float = 400.0
    """Event rate of each hot pixel, Hz."""
    static_light_xy: tuple[float, float] | None = (0.15, 0.25)
    """Centre of a static bright light (None: none), fraction of (width, height)."""
    static_light_radius_px: float = 6.0
    """Radius of the static light's disc, px."""
    static_light_rate_hz: float = 60.0
    """Noise rate of each pixel inside the static light, Hz."""
    lamp_xy: tuple[float, float] | None = (0.85, 0.2)
    """Centre of the mains-flicker lamp (None: none), fraction of (width, height)."""
    lamp_freq_hz: float = 100.0
    """Flicker frequency (twice the mains frequency: 100 or 120), Hz."""
    lamp_radius_px: float = 5.0
    """Gaussian sigma of the lamp's image, px."""
    lamp_peak: float = 20.0
    """Mean contrast of the lamp's centre over background."""
    lamp_modulation: float = 0.3
    """Relative flicker depth m of the lamp intensity."""
    lamp_threshold_noise: float = 0.0
    """Cycle-to-cycle noise of the lamp pixels' contrast threshold, relative (0: each pixel fires the
    same crossings every half-cycle). A pixel whose log swing is near its threshold then fires on
    some half-cycles only, as a real sensor's pixels do on a shallow mains flicker, 1."""
    branch: bool = True
    """Whether a waving branch crosses the view."""
    branch_x: float = 0.08
    """Rest position of the branch's left edge, fraction of width."""
    branch_rows: tuple[float, float] = (0.55, 1.0)
    """Rows the branch covers, fractions of height."""
    branch_width_px: float = 10.0
    """Width of the branch bar, px."""
    branch_amplitude_px: float = 25.0
    """Sideways swing amplitude, px."""
    branch_freq_hz: float = 0.7
    """Swing frequency, Hz."""
    branch_events: int = 3
    """Events per pixel per edge crossing (log contrast of the branch / threshold)."""
    jitter_us: float = 30.0
    """Timestamp jitter of lamp and branch events, us."""
    block_us: int = 10_000
    """Length of the fixed time blocks noise is drawn in, us (< 2^24)."""

    def __post_init__(self) -> None:
        for name in ("ba_rate_hz", "hot_rate_hz", "static_light_rate_hz", "jitter_us"):
            if getattr(self, name) < 0:
                raise SimulationError(f"noise {name} must be >= 0, got {getattr(self, name)}")
        if self.hot_pixels < 0 or not (0 < self.block_us < 1 << 24):
            raise SimulationError(f"noise hot_pixels must be >= 0 and block_us in (0, 2^24), got {self.hot_pixels}, "
                                  f"{self.block_us}")
        if not (0 < self.lamp_modulation < 1):
            raise SimulationError(f"noise lamp_modulation must be in (0, 1), got {self.lamp_modulation}")
        if not (0 <= self.lamp_threshold_noise < 1):
            raise SimulationError(f"noise lamp_threshold_noise must be in [0, 1), got {self.lamp_threshold_noise}")


def _rng(seed: int, stream: int, block: int) -> np.random.Generator:
    # Blocks can be -1 (the period before t = 0), so shift them into SeedSequence's non-negative range.
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, stream, block + (1 << 40)])))


def _clip(t: np.ndarray, x, y, p, t0_us: int, t1_us: int) -> Events:
    keep = (t >= t0_us) & (t < t1_us)
    return Events.from_arrays(t[keep], np.asarray(x)[keep], np.asarray(y)[keep], np.asarray(p)[keep])


def _poisson_pixels(seed: int, stream: int, t0_us: int, t1_us: int, pix_x: np.ndarray, pix_y: np.ndarray,
                    rate_hz: float, block_us: int) -> Events:
    """Poisson events at ``rate_hz`` on each of the given pixels, random polarity."""
    if rate_hz <= 0 or pix_x.size == 0 or t1_us <= t0_us:
        return Events.empty()
    out = []
    for b in range(t0_us // block_us, (t1_us - 1) // block_us + 1):
        rng = _rng(seed, stream, b)
        n = rng.poisson(rate_hz * pix_x.size * block_us * 1e-6)
        which = rng.integers(0, pix_x.size, n)
        t = b * block_us + rng.integers(0, block_us, n)
        out.append(_clip(t, pix_x[which], pix_y[which], rng.integers(0, 2, n), t0_us, t1_us))
    return Events.concatenate(out)


def background_activity(seed: int, t0_us: int, t1_us: int, width: int, height: int, rate_hz: float,
                        block_us: int) -> Events:
    """Uniform background activity over the whole sensor, [t0_us, t1_us)."""
    if rate_hz <= 0 or t1_us <= t0_us:
        return Events.empty()
    out = []
    for b in range(t0_us // block_us, (t1_us - 1) // block_us + 1):
        rng = _rng(seed, _S_BA, b)
        n = rng.poisson(rate_hz * width * height * block_us * 1e-6)
        # One 64-bit draw per event: time offset, pixel index and polarity from disjoint bit fields.
        bits = rng.integers(0, 1 << 62, n, dtype=np.int64)
        t = b * block_us + (bits & 0xFFFFFF) % block_us
        pix = ((bits >> 24) & ((1 << 37) - 1)) % (width * height)
        ev = Events.from_arrays(t, pix % width, pix // width, bits >> 61)
        inside = b * block_us >= t0_us and (b + 1) * block_us <= t1_us
        out.append(ev if inside else ev.take((ev.t >= t0_us) & (ev.t < t1_us)))
    return Events.concatenate(out)


def hot_pixel_positions(seed: int, width: int, height: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The fixed hot pixels of a sensor, ((n,), (n,)) columns and rows."""
    rng = _rng(seed, _S_LAYOUT, 0)
    return rng.integers(0, width, n), rng.integers(0, height, n)


def _disc(cx: float, cy: float, r: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.mgrid[max(0, int(cy - r)):min(height, int(cy + r) + 1), max(0, int(cx - r)):min(width, int(cx + r) + 1)]
    inside = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
    return xs[inside], ys[inside]


def flicker_lamp(seed: int, t0_us: int, t1_us: int, width: int, height: int, thresholds: np.ndarray,
                 s: NoiseSettings) -> Events:
    """Events of the mains-flicker lamp: ON while its log intensity rises through levels, OFF while it falls."""
    if s.lamp_xy is None or t1_us <= t0_us:
        return Events.empty()
    cx, cy = s.lamp_xy[0] * width, s.lamp_xy[1] * height
    xs, ys = _disc(cx, cy, 3.0 * s.lamp_radius_px, width, height)
    mean = s.lamp_peak * np.exp(-0.5 * ((xs - cx) ** 2 + (ys - cy) ** 2) / s.lamp_radius_px**2)
    m = s.lamp_modulation
    l_lo, l_hi = np.log1p(mean * (1 - m)), np.log1p(mean * (1 + m))
    c = thresholds[ys, xs]
    # With threshold noise, levels are laid out for the lowest threshold drawn (-3 sigma) and each
    # half-cycle keeps the crossings its own threshold allows.
    c_min = c * max(1.0 - 3.0 * s.lamp_threshold_noise, 0.05)
    n = np.floor((l_hi - l_lo) / (c_min if s.lamp_threshold_noise > 0 else c)).astype(np.int64)
    pix = np.repeat(np.arange(xs.size), n)
    j = np.arange(pix.size) - np.repeat(np.cumsum(n) - n, n) + 1
    period_us = 1e6 / s.lamp_freq_hz
    # cos(phi) at each level: I(phi) = mean (1 + m cos phi) = e^L - 1 (the inverse of L = ln(1 + I)).
    cos_up = np.clip((np.expm1(l_lo[pix] + j * c[pix]) / mean[pix] - 1.0) / m, -1, 1)
    cos_dn = np.clip((np.expm1(l_hi[pix] - j * c[pix]) / mean[pix] - 1.0) / m, -1, 1)
    phase_up = 1.0 - np.arccos(cos_up) / (2 * np.pi)  # rising half: phi in (pi, 2 pi)
    phase_dn = np.arccos(cos_dn) / (2 * np.pi)  # falling half: phi in (0, pi)
    out = []
    for k in range(int(np.floor(t0_us / period_us)) - 1, int(np.ceil(t1_us / period_us)) + 1):
        rng = _rng(seed, _S_LAMP, k)
        for ph, pol in ((phase_up, 1), (phase_dn, 0)):
            t = np.floor((k + ph) * period_us + s.jitter_us * rng.standard_normal(ph.size)).astype(np.int64)
            if s.lamp_threshold_noise > 0:
                # This half-cycle's threshold per pixel: it fires the crossings its swing reaches.
                c_k = c * np.maximum(1.0 + s.lamp_threshold_noise * rng.standard_normal(xs.size), 0.05)
                fire = j <= np.floor((l_hi - l_lo) / c_k)[pix]
                out.append(_clip(t[fire], xs[pix][fire], ys[pix][fire], np.full(int(fire.sum()), pol), t0_us, t1_us))
                continue
            out.append(_clip(t, xs[pix], ys[pix], np.full(ph.size, pol), t0_us, t1_us))
    return Events.concatenate(out)


def waving_branch(seed: int, t0_us: int, t1_us: int, width: int, height: int, s: NoiseSettings) -> Events:
    """Events of a dark bar whose left edge is at ``x0 + A sin(2 pi f t)``: OFF where it arrives, ON where it leaves."""
    if not s.branch or t1_us <= t0_us:
        return Events.empty()
    x0, amp, w = s.branch_x * width, s.branch_amplitude_px, s.branch_width_px
    rows = np.arange(int(s.branch_rows[0] * height), min(height, int(s.branch_rows[1] * height)))
    cols = np.arange(max(0, int(x0 - amp)), min(width, int(np.ceil(x0 + amp + w)) + 1))
    period_us = 1e6 / s.branch_freq_hz
    out = []
    for edge_off, is_right in ((0.0, False), (w, True)):
        # The edge at x0 + edge_off + A sin(phi) crosses column c at sin(phi) = (c - x0 - edge_off) / A.
        r = (cols - x0 - edge_off) / amp
        ok = np.abs(r) < 1
        col, a = cols[ok], np.arcsin(r[ok])
        for phi, moving_right in ((a % (2 * np.pi), True), (np.pi - a, False)):
            # Moving right, the right edge darkens pixels (OFF) and the left edge clears them (ON).
            pol = 0 if is_right == moving_right else 1
            frac = phi / (2 * np.pi)
            for k in range(int(np.floor(t0_us / period_us)) - 1, int(np.ceil(t1_us / period_us)) + 1):
                t_c = (k + frac) * period_us
                near = (t_c >= t0_us - 5 * s.jitter_us - 1) & (t_c < t1_us + 5 * s.jitter_us + 1)
                if not near.any():
                    continue
                rng = _rng(seed, _S_BRANCH, k * 4 + int(is_right) * 2 + int(moving_right))
                n_pix = col.size * rows.size
                jit = s.jitter_us * rng.standard_normal((s.branch_events, n_pix))
                cc, rr = np.meshgrid(col, rows, indexing="xy")
                tt = np.broadcast_to(np.tile(t_c, rows.size), (s.branch_events, n_pix)) + jit
                sel = np.broadcast_to(np.tile(near, rows.size), (s.branch_events, n_pix))
                t = np.floor(tt[sel]).astype(np.int64)
                xx = np.broadcast_to(cc.ravel(), (s.branch_events, n_pix))[sel]
                yy = np.broadcast_to(rr.ravel(), (s.branch_events, n_pix))[sel]
                out.append(_clip(t, xx, yy, np.full(t.size, pol), t0_us, t1_us))
    return Events.concatenate(out)


def noise_events(seed: int, t0_us: int, t1_us: int, width: int, height: int, thresholds: np.ndarray,
                 s: NoiseSettings) -> Events:
    """All noise and distractor events in [t0_us, t1_us), unsorted."""
    parts = [background_activity(seed, t0_us, t1_us, width, height, s.ba_rate_hz, s.block_us)]
    hx, hy = hot_pixel_positions(seed, width, height, s.hot_pixels)
    parts.append(_poisson_pixels(seed, _S_HOT, t0_us, t1_us, hx, hy, s.hot_rate_hz, s.block_us))
    if s.static_light_xy is not None:
        sx, sy = _disc(s.static_light_xy[0] * width, s.static_light_xy[1] * height, s.static_light_radius_px,
                       width, height)
        parts.append(_poisson_pixels(seed, _S_STATIC, t0_us, t1_us, sx, sy, s.static_light_rate_hz, s.block_us))
    parts.append(flicker_lamp(seed, t0_us, t1_us, width, height, thresholds, s))
    parts.append(waving_branch(seed, t0_us, t1_us, width, height, s))
    return Events.concatenate(parts)
