"""Lights in a scene that blink but are not the marker: mains lamps, static beacons, moving strobes.

- ``Lamp``: a mains-flicker lamp (intensity ``1 + m cos(2 pi f t)``, f = 100 or 120 Hz, twice the
  mains frequency, or slightly off it as the grid drifts), events from
  :func:`evproc.sim.noise.flicker_lamp` with the lamp's own seed; with ``threshold_noise`` a shallow
  flicker fires its pixels on some half-cycles only and aliases into the ring's frame band.
- ``Beacon``: a static light blinking as a square wave (e.g. an obstruction beacon or a second
  ring-like signal at 43 Hz), imaged as a Gaussian blob through the same photoreceptor model as
  the marker's LEDs (:func:`evproc.sim.events.edges_to_events`).
- ``Mover``: a blinking light travelling back and forth between two image points (another UAV's
  strobe), same event model; position ``xy0 + (xy1 - xy0) (1 - cos(2 pi f_move t)) / 2``.

Positions are fractions of (width, height). Randomness is keyed by (seed, distractor kind and
index, edge number), so the output does not depend on the slicing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from evproc.errors import SimulationError
from evproc.events import Events
from evproc.sim.events import SensorSettings, edge_keys, edges_to_events
from evproc.sim.noise import NoiseSettings, flicker_lamp

_STREAM = 40  # edge_keys stream of the distractors (the marker uses 0 and 1)
_EMITTER_BASE = 1 << 12  # emitter ids of the distractors, above any marker LED index


@dataclass(frozen=True)
class Lamp:
    """A mains-flicker lamp."""

    xy: tuple[float, float]
    """Centre, fraction of (width, height)."""
    freq_hz: float = 100.0
    """Flicker frequency (100 for 50 Hz mains, 120 for 60 Hz), Hz."""
    sigma_px: float = 2.0
    """Gaussian sigma of its image, px (the active disc is ~3 sigma in radius)."""
    peak: float = 20.0
    """Mean contrast of its centre over background."""
    modulation: float = 0.3
    """Relative flicker depth m."""
    threshold_noise: float = 0.0
    """Cycle-to-cycle noise of its pixels' contrast threshold, relative (``NoiseSettings.lamp_threshold_noise``):
    with a shallow flicker whose log swing is near the threshold, a pixel fires on some half-cycles
    only, so 4 ms binary frames count it at 30-55 Hz, inside the ring's band, 1."""


@dataclass(frozen=True)
class Beacon:
    """A static square-wave blinking light."""

    xy: tuple[float, float]
    """Centre, fraction of (width, height)."""
    freq_hz: float = 43.0
    """Blink frequency, Hz."""
    sigma_px: float = 2.5
    """Gaussian sigma of its image, px."""
    peak: float = 8.0
    """Peak contrast over background while ON."""
    duty: float = 0.5
    """ON fraction of a period."""


@dataclass(frozen=True)
class Mover:
    """A square-wave blinking light moving back and forth across the image."""

    xy0: tuple[float, float]
    """One end of its path, fraction of (width, height)."""
    xy1: tuple[float, float]
    """Other end of its path, fraction of (width, height)."""
    move_hz: float = 0.25
    """Back-and-forth cycles per second, Hz."""
    freq_hz: float = 33.0
    """Blink frequency, Hz."""
    sigma_px: float = 1.5
    """Gaussian sigma of its image, px."""
    peak: float = 8.0
    """Peak contrast over background while ON."""
    duty: float = 0.5
    """ON fraction of a period."""


@dataclass(frozen=True)
class DistractorSettings:
    """The blinking non-marker lights of a scene (none by default)."""

    lamps: tuple[Lamp, ...] = ()
    """Mains-flicker lamps."""
    beacons: tuple[Beacon, ...] = ()
    """Static blinking beacons."""
    movers: tuple[Mover, ...] = ()
    """Moving blinking lights."""

    def __post_init__(self) -> None:
        for kind in ("lamps", "beacons", "movers"):
            for i, d in enumerate(getattr(self, kind)):
                if not (d.freq_hz > 0 and d.sigma_px > 0 and d.peak > 0):
                    raise SimulationError(f"distractors.{kind}[{i}]: freq_hz, sigma_px and peak must be > 0")
                if not 0 < getattr(d, "duty", getattr(d, "modulation", 0.5)) < 1:
                    raise SimulationError(f"distractors.{kind}[{i}]: duty/modulation must be in (0, 1)")


def _square_wave_edges(freq_hz: float, duty: float, t0_us: int, t1_us: int):
    """(edge number, rising, t_us, t_on_us, t_off_us) of every edge whose burst can reach [t0, t1)."""
    period = 1e6 / freq_hz
    t_on = duty * period
    parts = []
    for rising, offset, length in ((True, 0.0, t_on), (False, duty, period - t_on)):
        k = np.arange(np.floor((t0_us - length) / period - offset), np.ceil(t1_us / period - offset) + 1)
        t = (k + offset) * period
        keep = (t + length > t0_us) & (t < t1_us)
        parts.append((k[keep].astype(np.int64), np.full(int(keep.sum()), rising), t[keep]))
    k, rising, t = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return k, rising, t, np.full(t.size, t_on), np.full(t.size, period - t_on)


def _blinker_events(seed: int, emitter: int, uv_of_t, freq_hz: float, duty: float, sigma_px: float, peak: float,
                    t0_us: int, t1_us: int, thresholds: np.ndarray, sensor: SensorSettings) -> Events:
    k, rising, t, t_on, t_off = _square_wave_edges(freq_hz, duty, t0_us, t1_us)
    if t.size == 0:
        return Events.empty()
    key = edge_keys(seed, np.full(t.size, emitter), k, rising, stream=_STREAM)
    ev = edges_to_events(t_edge_us=t, uv=uv_of_t(t), sigma_px=np.full(t.size, sigma_px), peak=np.full(t.size, peak),
                         rising=rising, t_on_us=t_on, t_off_us=t_off, key=key, thresholds=thresholds, settings=sensor)
    t_ev, x, y, p = ev
    keep = (t_ev >= t0_us) & (t_ev < t1_us)
    return Events.from_arrays(t_ev[keep], x[keep], y[keep], p[keep])


def distractor_events(seed: int, t0_us: int, t1_us: int, width: int, height: int, thresholds: np.ndarray,
                      s: DistractorSettings, noise: NoiseSettings, sensor: SensorSettings) -> Events:
    """All distractor events in [t0_us, t1_us), unsorted."""
    size = np.array([width, height], np.float64)
    parts = []
    for i, lamp in enumerate(s.lamps):
        one = dataclasses.replace(noise, lamp_xy=lamp.xy, lamp_freq_hz=lamp.freq_hz, lamp_radius_px=lamp.sigma_px,
                                  lamp_peak=lamp.peak, lamp_modulation=lamp.modulation,
                                  lamp_threshold_noise=lamp.threshold_noise)
        # Each lamp its own seed, so lamps of one frequency do not share their jitter.
        lamp_seed = int(np.random.SeedSequence([seed, _STREAM, i]).generate_state(1, np.uint64)[0] >> np.uint64(2))
        parts.append(flicker_lamp(lamp_seed, t0_us, t1_us, width, height, thresholds, one))
    for i, b in enumerate(s.beacons):
        centre = np.asarray(b.xy) * size
        parts.append(_blinker_events(seed, _EMITTER_BASE + i, lambda t, c=centre: np.tile(c, (t.size, 1)), b.freq_hz,
                                     b.duty, b.sigma_px, b.peak, t0_us, t1_us, thresholds, sensor))
    for i, m in enumerate(s.movers):
        a, b_ = np.asarray(m.xy0) * size, np.asarray(m.xy1) * size

        def path(t, a=a, b_=b_, f=m.move_hz):
            w = 0.5 * (1.0 - np.cos(2.0 * np.pi * f * t * 1e-6))
            return a + w[:, None] * (b_ - a)

        parts.append(_blinker_events(seed, 2 * _EMITTER_BASE + i, path, m.freq_hz, m.duty, m.sigma_px, m.peak,
                                     t0_us, t1_us, thresholds, sensor))
    return Events.concatenate(parts) if parts else Events.empty()
