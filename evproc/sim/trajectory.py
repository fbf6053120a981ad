"""UAV flight paths in the local ENU frame, sampled analytically at any time.

Each path gives the body origin ``p(t)`` in closed form; velocity and acceleration come from
central differences of that closed form (step ``DIFF_S``, error ~1e-7 m/s^2 for these smooth
paths). Attitude follows quadrotor differential flatness (Mellinger & Kumar 2011): the thrust
axis (body z) is aligned with ``a + g e_z`` and the heading (body x projected on the horizontal)
follows the yaw law of the path, so roll and pitch are consistent with the motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from evproc.errors import SimulationError

TrajectoryKind = Literal["hover", "pass", "circle", "figure8", "land"]
TRAJECTORY_KINDS: tuple[str, ...] = ("hover", "pass", "circle", "figure8", "land")
GRAVITY_MPS2 = 9.80665
DIFF_S = 1e-3


@dataclass(frozen=True)
class TrajectorySettings:
    """A flight path about ``center_enu_m`` (the point the camera looks at)."""

    kind: TrajectoryKind = "circle"
    """'hover', 'pass' (straight, across the view), 'circle', 'figure8', 'land' (approach-and-land)."""
    center_enu_m: tuple[float, float, float] = (0.0, 8.0, 3.0)
    """Centre of the path in ENU, m."""
    speed_mps: float = 2.0
    """Nominal ground speed, m/s (0-5; hover uses it as the wobble speed scale)."""
    size_m: float = 2.0
    """Radius (circle), half-width (figure8), half-length of the approach (land); hover wobbles 2 % of it, m."""
    heading_deg: float = 0.0
    """Yaw of the body x axis from ENU east, counter-clockwise, deg (hover, land, and the pass direction)."""
    yaw_rate_dps: float = 0.0
    """Extra yaw rate for hover and land, deg/s (turns the arms so that some get occluded)."""
    duration_s: float = 2.0
    """Flight duration the path is laid out for (pass and land span it), s."""
    yaw_swing_deg: float = 0.0
    """Amplitude of a slow sinusoidal yaw swing added to every path's heading (a pilot turning the
    airframe: arms swing behind it and their LEDs stay hidden for long stretches), deg."""
    yaw_swing_period_s: float = 6.0
    """Period of the yaw swing, s."""
    view_dir_enu: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Horizontal direction from the camera to the centre (sets 'across' and 'towards' the camera)."""

    def __post_init__(self) -> None:
        if self.kind not in TRAJECTORY_KINDS:
            raise SimulationError(f"trajectory kind must be one of {TRAJECTORY_KINDS}, got {self.kind!r}")
        if not (0.0 <= self.speed_mps <= 20.0):
            raise SimulationError(f"trajectory speed_mps must be in [0, 20], got {self.speed_mps}")
        if not (self.size_m > 0.0):
            raise SimulationError(f"trajectory size_m must be > 0, got {self.size_m}")
        if not (self.duration_s > 0.0):
            raise SimulationError(f"trajectory duration_s must be > 0, got {self.duration_s}")
        if not (0.0 <= self.yaw_swing_deg <= 180.0 and self.yaw_swing_period_s > 0.0):
            raise SimulationError(f"trajectory yaw swing {self.yaw_swing_deg} deg / {self.yaw_swing_period_s} s: "
                                  "need 0-180 deg and a period > 0 s")


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 on [0, 1] (zero velocity/acceleration at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


class Trajectory:
    """Closed-form body pose ``T_enu_body(t)``; all methods take times ``t_s`` of shape (N,)."""

    def __init__(self, settings: TrajectorySettings) -> None:
        self.settings = settings
        view = np.asarray(settings.view_dir_enu, dtype=np.float64)
        view[2] = 0.0
        if np.linalg.norm(view) < 1e-9:
            raise SimulationError("trajectory view_dir_enu must have a horizontal component")
        self._toward = view / np.linalg.norm(view)  # from camera to centre
        self._across = np.array([self._toward[1], -self._toward[0], 0.0])  # to the camera's right
        self._center = np.asarray(settings.center_enu_m, dtype=np.float64)

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """Body origin in ENU, (N, 3), m."""
        st = self.settings
        t = np.asarray(t_s, dtype=np.float64)[:, None]
        c, v, size = self._center, max(st.speed_mps, 1e-6), st.size_m
        if st.kind == "hover":
            # Gentle wobble of a few cm on incommensurate frequencies: a real hover is never still.
            amp = 0.02 * size
            w = 2.0 * np.pi * np.array([0.23, 0.31, 0.17])
            return c + amp * np.sin(w * t + np.array([0.0, 1.0, 2.0]))
        if st.kind == "pass":
            return c + self._across * v * (t - 0.5 * st.duration_s)
        if st.kind == "circle":
            ang = v / size * t
            return c + size * (np.cos(ang) * self._across + np.sin(ang) * self._toward)
        if st.kind == "figure8":
            # Lemniscate of Gerono: x = A sin(wt), y = A/2 sin(2wt); its speed never vanishes.
            w = v / (1.2 * size)
            ph = w * t
            return c + size * (np.sin(ph) * self._across + 0.5 * np.sin(2.0 * ph) * self._toward)
        # land: approach towards the camera for 70 % of the flight, then descend to the ground.
        s1 = _min_jerk(t / (0.7 * st.duration_s))
        s2 = _min_jerk((t - 0.7 * st.duration_s) / (0.3 * st.duration_s))
        horiz = c + self._toward * size * (1.0 - 2.0 * s1)
        horiz[:, 2] = c[2] * (1.0 - s2[:, 0]) + 0.1 * s2[:, 0]
        return horiz

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        """ENU velocity, (N, 3), m/s."""
        t = np.asarray(t_s, dtype=np.float64)
        return (self.position(t + DIFF_S) - self.position(t - DIFF_S)) / (2.0 * DIFF_S)

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        """ENU acceleration, (N, 3), m/s^2."""
        t = np.asarray(t_s, dtype=np.float64)
        p0, pm, pp = self.position(t), self.position(t - DIFF_S), self.position(t + DIFF_S)
        return (pp - 2.0 * p0 + pm) / (DIFF_S * DIFF_S)

    def yaw_rad(self, t_s: np.ndarray) -> np.ndarray:
        """Heading of body x from east, counter-clockwise, (N,), rad."""
        st = self.settings
        t = np.asarray(t_s, dtype=np.float64)
        swing = np.deg2rad(st.yaw_swing_deg) * np.sin(2.0 * np.pi * t / st.yaw_swing_period_s)
        base = np.deg2rad(st.heading_deg) + swing
        if st.kind in ("hover", "land"):
            return base + np.deg2rad(st.yaw_rate_dps) * t
        if st.kind == "pass":
            return np.full_like(t, np.arctan2(self._across[1], self._across[0]) + base)
        vel = self.velocity(t)
        return np.arctan2(vel[:, 1], vel[:, 0]) + base

    def rotation(self, t_s: np.ndarray) -> np.ndarray:
        """R_enu_body (body FLU vectors -> ENU), (N, 3, 3)."""
        t = np.asarray(t_s, dtype=np.float64)
        thrust = self.acceleration(t) + np.array([0.0, 0.0, GRAVITY_MPS2])
        b3 = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
        yaw = self.yaw_rad(t)
        xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
        b2 = np.cross(b3, xc)
        b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
        b1 = np.cross(b2, b3)
        return np.stack([b1, b2, b3], axis=2)

    def pose(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_enu_body (N, 3, 3), p_enu_body (N, 3) m)."""
        return self.rotation(t_s), self.position(t_s)
