"""The event model shared by readers, the store, the simulator and the pipelines.

Events are a struct of arrays: ``t`` int64 microseconds of the sensor clock (absolute, never
shifted), ``x``/``y`` uint16 pixel coordinates, ``p`` uint8 polarity (0 = OFF, 1 = ON).
External triggers (EVT 3.0 / EVT 2.0 EXT_TRIGGER) are ``t`` int64 us, ``id`` uint8 channel,
``value`` uint8 edge (0 falling, 1 rising).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

T_DTYPE = np.dtype("<i8")
XY_DTYPE = np.dtype("<u2")
P_DTYPE = np.dtype("u1")


@dataclass(frozen=True, slots=True)
class Events:
    """A batch of events, shapes ``(N,)`` each."""

    t: np.ndarray
    """int64 timestamps, us, sensor clock."""
    x: np.ndarray
    """uint16 column, px."""
    y: np.ndarray
    """uint16 row, px."""
    p: np.ndarray
    """uint8 polarity, 0 = OFF, 1 = ON."""

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for name in ("x", "y", "p"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"Events.{name} has shape {getattr(self, name).shape}, expected ({n},)")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def empty() -> "Events":
        return Events(
            np.empty(0, T_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, XY_DTYPE), np.empty(0, P_DTYPE)
        )

    @staticmethod
    def from_arrays(t, x, y, p) -> "Events":
        """Build a batch, converting to the canonical dtypes (copies only where needed)."""
        return Events(
            np.ascontiguousarray(t, dtype=T_DTYPE),
            np.ascontiguousarray(x, dtype=XY_DTYPE),
            np.ascontiguousarray(y, dtype=XY_DTYPE),
            np.ascontiguousarray(p, dtype=P_DTYPE),
        )

    @staticmethod
    def concatenate(batches: "list[Events]") -> "Events":
        if not batches:
            return Events.empty()
        return Events(
            np.concatenate([b.t for b in batches]),
            np.concatenate([b.x for b in batches]),
            np.concatenate([b.y for b in batches]),
            np.concatenate([b.p for b in batches]),
        )

    def slice(self, start: int, stop: int) -> "Events":
        return Events(self.t[start:stop], self.x[start:stop], self.y[start:stop], self.p[start:stop])

    def take(self, mask_or_index: np.ndarray) -> "Events":
        return Events(self.t[mask_or_index], self.x[mask_or_index], self.y[mask_or_index], self.p[mask_or_index])


@dataclass(frozen=True, slots=True)
class Triggers:
    """External trigger events, shapes ``(M,)`` each."""

    t: np.ndarray
    """int64 timestamps, us, sensor clock."""
    id: np.ndarray
    """uint8 trigger channel."""
    value: np.ndarray
    """uint8 edge: 0 falling, 1 rising."""

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def empty() -> "Triggers":
        return Triggers(np.empty(0, T_DTYPE), np.empty(0, P_DTYPE), np.empty(0, P_DTYPE))

    @staticmethod
    def from_arrays(t, id, value) -> "Triggers":
        return Triggers(
            np.ascontiguousarray(t, dtype=T_DTYPE),
            np.ascontiguousarray(id, dtype=P_DTYPE),
            np.ascontiguousarray(value, dtype=P_DTYPE),
        )

    @staticmethod
    def concatenate(batches: "list[Triggers]") -> "Triggers":
        if not batches:
            return Triggers.empty()
        return Triggers(
            np.concatenate([b.t for b in batches]),
            np.concatenate([b.id for b in batches]),
            np.concatenate([b.value for b in batches]),
        )
