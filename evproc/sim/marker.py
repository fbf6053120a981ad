"""The marker a UAV carries: LED groups (one per arm) or an LED ring, and ``marker.yaml``.

``marker.yaml`` (format ``evproc-marker/1``, described in docs/formats.md) is written by the
simulator and read by the pipelines. Positions and normals are in the UAV body frame (FLU,
metres); ``phase`` is a fraction of a period; ``duty`` the ON fraction of a period.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from evproc.errors import ConfigError
from evproc.yamlsafe import load_yaml

MARKER_FORMAT = "evproc-marker/1"
MIN_LED_SEPARATION_M = 1e-3
"""LED groups of one marker closer than this are refused as one position, m."""
MarkerType = Literal["leds", "ring"]


def _vec3(value: Any, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{what} must be 3 numbers, got {value!r}") from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be 3 finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


def _unit3(value: Any, what: str) -> np.ndarray:
    arr = _vec3(value, what)
    norm = float(np.linalg.norm(arr))
    if norm < 1e-9:
        raise ConfigError(f"{what} must be a non-zero direction, got {value!r}")
    out = arr / norm
    out.setflags(write=False)
    return out


def _check_blink(freq_hz: float, duty: float, what: str) -> None:
    if not (np.isfinite(freq_hz) and freq_hz > 0):
        raise ConfigError(f"{what}.freq_hz must be > 0, got {freq_hz!r}")
    if not (0.0 < duty < 1.0):
        raise ConfigError(f"{what}.duty must be in (0, 1), got {duty!r}")


@dataclass(frozen=True, eq=False)
class Led:
    """One LED group (e.g. the two orthogonal UV LEDs at the end of an arm), blinking as a square wave."""

    id: int
    """Unique LED id (written to visibility.csv and poses.parquet leds_used)."""
    name: str
    """Human-readable name, e.g. 'arm_front_left'."""
    position_m: np.ndarray
    """Position in the body frame (FLU), (3,), m."""
    normal: np.ndarray
    """Unit emission axis in the body frame, (3,); emission is Lambertian about it."""
    freq_hz: float
    """Blink frequency, Hz."""
    duty: float = 0.5
    """Fraction of a period the LED is ON, in (0, 1)."""
    phase: float = 0.0
    """Phase of the rising edge, fraction of a period in [0, 1)."""

    def __post_init__(self) -> None:
        what = f"led {self.id}"
        object.__setattr__(self, "position_m", _vec3(self.position_m, f"{what}.position_m"))
        object.__setattr__(self, "normal", _unit3(self.normal, f"{what}.normal"))
        object.__setattr__(self, "freq_hz", float(self.freq_hz))
        object.__setattr__(self, "duty", float(self.duty))
        object.__setattr__(self, "phase", float(self.phase) % 1.0)
        _check_blink(self.freq_hz, self.duty, what)


@dataclass(frozen=True, eq=False)
class Ring:
    """A ring of ``n_leds`` LEDs blinking together (the ring-marker papers: 0.61 m, 40 Hz)."""

    diameter_m: float
    """Ring diameter, m."""
    center_m: np.ndarray
    """Ring centre in the body frame (FLU), (3,), m."""
    normal: np.ndarray
    """Unit ring-plane normal in the body frame, (3,)."""
    freq_hz: float
    """Blink frequency of all ring LEDs, Hz."""
    duty: float = 0.5
    """Fraction of a period the ring is ON, in (0, 1)."""
    n_leds: int = 24
    """Number of LEDs evenly spaced on the ring."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _vec3(self.center_m, "ring.center_m"))
        object.__setattr__(self, "normal", _unit3(self.normal, "ring.normal"))
        object.__setattr__(self, "diameter_m", float(self.diameter_m))
        object.__setattr__(self, "freq_hz", float(self.freq_hz))
        object.__setattr__(self, "duty", float(self.duty))
        if not (np.isfinite(self.diameter_m) and self.diameter_m > 0):
            raise ConfigError(f"ring.diameter_m must be > 0, got {self.diameter_m!r}")
        if int(self.n_leds) != self.n_leds or self.n_leds < 3:
            raise ConfigError(f"ring.n_leds must be an integer >= 3, got {self.n_leds!r}")
        object.__setattr__(self, "n_leds", int(self.n_leds))
        _check_blink(self.freq_hz, self.duty, "ring")

    def led_positions_m(self) -> np.ndarray:
        """Body-frame positions of the ring LEDs, (n_leds, 3), m."""
        a = np.cross(self.normal, [1.0, 0.0, 0.0])
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(self.normal, [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(self.normal, a)
        ang = 2.0 * np.pi * np.arange(self.n_leds) / self.n_leds
        r = 0.5 * self.diameter_m
        return self.center_m + r * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)


@dataclass(frozen=True, eq=False)
class Marker:
    """What the UAV carries: ``type == 'leds'`` (``leds`` non-empty) or ``'ring'`` (``ring`` set)."""

    type: MarkerType
    """'leds' (one LED group per arm) or 'ring'."""
    name: str
    """Marker name, e.g. 'x500-uvdar'."""
    leds: tuple[Led, ...] = ()
    """LED groups (type 'leds'); ids unique."""
    ring: Ring | None = None
    """The ring (type 'ring')."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "leds", tuple(self.leds))
        if self.type == "leds":
            if not self.leds:
                raise ConfigError("marker of type 'leds' needs at least one entry under 'leds'")
            ids = [led.id for led in self.leds]
            if len(set(ids)) != len(ids):
                raise ConfigError(f"marker LED ids must be unique, got {ids}")
            # Two LEDs at one point make P3P/PnP degenerate and their identities interchangeable.
            pos = np.array([led.position_m for led in self.leds])
            dist = np.where(np.eye(len(pos), dtype=bool), np.inf, np.linalg.norm(pos[:, None] - pos[None, :], axis=-1))
            i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
            if dist[i, j] < MIN_LED_SEPARATION_M:
                raise ConfigError(f"marker LEDs {ids[min(i, j)]} and {ids[max(i, j)]} are at one position "
                                  f"({dist[i, j] * 1e3:.2f} mm apart, at least {MIN_LED_SEPARATION_M * 1e3:g} mm needed)")
        elif self.type == "ring":
            if self.ring is None:
                raise ConfigError("marker of type 'ring' needs a 'ring' section")
        else:
            raise ConfigError(f"marker type must be 'leds' or 'ring', got {self.type!r}")

    def led_by_id(self, led_id: int) -> Led:
        """The LED group with this id (ConfigError if absent)."""
        for led in self.leds:
            if led.id == led_id:
                return led
        raise ConfigError(f"marker {self.name!r} has no LED with id {led_id}")


def marker_to_dict(marker: Marker) -> dict[str, Any]:
    """The ``marker.yaml`` mapping of a marker (plain Python types)."""
    out: dict[str, Any] = {"format": MARKER_FORMAT, "type": marker.type, "name": marker.name}
    if marker.type == "leds":
        out["leds"] = [
            {
                "id": int(led.id),
                "name": led.name,
                "position_m": [float(v) for v in led.position_m],
                "normal": [float(v) for v in led.normal],
                "freq_hz": float(led.freq_hz),
                "duty": float(led.duty),
                "phase": float(led.phase),
            }
            for led in marker.leds
        ]
    elif marker.ring is not None:
        ring = marker.ring
        out["ring"] = {
            "diameter_m": ring.diameter_m,
            "center_m": [float(v) for v in ring.center_m],
            "normal": [float(v) for v in ring.normal],
            "freq_hz": ring.freq_hz,
            "duty": ring.duty,
            "n_leds": ring.n_leds,
        }
    return out


def _get(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise ConfigError(f"{where}: missing key '{key}'")
    return d[key]


def marker_from_dict(data: Any, where: str = "marker") -> Marker:
    """Parse a ``marker.yaml`` mapping; ConfigError naming the key and ``where`` on bad input."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping at top level")
    fmt = data.get("format", MARKER_FORMAT)
    if fmt != MARKER_FORMAT:
        raise ConfigError(f"{where}: format {fmt!r} is not {MARKER_FORMAT!r}")
    mtype = _get(data, "type", where)
    name = str(data.get("name", ""))
    try:
        if mtype == "leds":
            entries = _get(data, "leds", where)
            if not isinstance(entries, list):
                raise ConfigError(f"{where}: 'leds' must be a list")
            leds = []
            for i, e in enumerate(entries):
                w = f"{where}: leds[{i}]"
                if not isinstance(e, dict):
                    raise ConfigError(f"{w} must be a mapping")
                leds.append(
                    Led(
                        id=int(_get(e, "id", w)),
                        name=str(e.get("name", f"led{i}")),
                        position_m=_vec3(_get(e, "position_m", w), f"{w}.position_m"),
                        normal=_get(e, "normal", w),
                        freq_hz=float(_get(e, "freq_hz", w)),
                        duty=float(e.get("duty", 0.5)),
                        phase=float(e.get("phase", 0.0)),
                    )
                )
            return Marker(type="leds", name=name, leds=tuple(leds))
        if mtype == "ring":
            r = _get(data, "ring", where)
            w = f"{where}: ring"
            if not isinstance(r, dict):
                raise ConfigError(f"{w} must be a mapping")
            ring = Ring(
                diameter_m=float(_get(r, "diameter_m", w)),
                center_m=r.get("center_m", [0.0, 0.0, 0.0]),
                normal=r.get("normal", [0.0, 0.0, 1.0]),
                freq_hz=float(_get(r, "freq_hz", w)),
                duty=float(r.get("duty", 0.5)),
                n_leds=r.get("n_leds", 24),
            )
            return Marker(type="ring", name=name, ring=ring)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    raise ConfigError(f"{where}: type must be 'leds' or 'ring', got {mtype!r}")


def load_marker(path: str | Path) -> Marker:
    """Read ``marker.yaml`` (ConfigError naming the file on a missing/invalid file)."""
    path = Path(path)
    return marker_from_dict(load_yaml(path, ConfigError, mapping=False), where=str(path))


def save_marker(marker: Marker, path: str | Path) -> Path:
    """Write ``marker.yaml``; returns the path."""
    path = Path(path)
    path.write_text(yaml.safe_dump(marker_to_dict(marker), sort_keys=False))
    return path
