"""What the camera sees of each LED: image position, blob size, brightness, visibility.

Brightness model (thesis section 4.1): the irradiance of an LED falls with the inverse square of
its distance (eq. 4.2) and with the cosine of the angle from its emission axis (Lambertian, eq.
4.3). An arm's LED group is two LEDs at +-``lobe_deg`` about the arm normal (turned about body z),
whose lobes add (thesis Fig. 4.6). The image is a Gaussian blob: the optics' PSF convolved with the
LED's own angular size, so that a resolved LED keeps its surface brightness (peak independent of
distance) while an unresolved one dims as 1/d^2. Intensities are in units of the background pixel
intensity (the sky through the UV filter), so ``peak`` is a contrast ratio.

The airframe is a sphere about the body origin: an LED whose line of sight to the camera passes
through it is occluded (the thesis's "only three arms visible from the front").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import SimulationError
from evproc.kernels.camera import Camera, project
from evproc.sim.marker import Marker

MIRROR_Z = np.diag([1.0, 1.0, -1.0])


@dataclass(frozen=True)
class OpticsSettings:
    """Lens, LED and airframe parameters of the image model."""

    psf_sigma_px: float = 0.8
    """Standard deviation of the lens PSF (defocus, diffraction), px."""
    led_size_m: float = 0.015
    """Apparent diameter of an arm LED group (two LEDs and their glow), m (blob size when resolved)."""
    flux_1m: float = 20000.0
    """Blob integral at 1 m on the emission axis, background-pixel intensity x px^2."""
    ring_flux_1m: float = 5000.0
    """Blob integral of one ring LED at 1 m (ring LEDs are isotropic), background x px^2."""
    lobe_deg: float = 45.0
    """Half-angle between the two LEDs of an arm group (thesis: orthogonal LEDs -> 45), deg."""
    body_radius_m: float = 0.11
    """Radius of the airframe sphere that occludes LEDs, m."""
    reflectance: float = 0.12
    """Fraction of LED light mirrored by the ground plane (0 disables reflections)."""
    ground_z_m: float = 0.0
    """Height of the reflecting ground plane in ENU, m."""

    def __post_init__(self) -> None:
        for name in ("psf_sigma_px", "led_size_m", "flux_1m", "ring_flux_1m", "body_radius_m"):
            if not (getattr(self, name) > 0):
                raise SimulationError(f"optics {name} must be > 0, got {getattr(self, name)}")
        if not (0.0 <= self.reflectance < 1.0):
            raise SimulationError(f"optics reflectance must be in [0, 1), got {self.reflectance}")


@dataclass(frozen=True, eq=False)
class Emitters:
    """The point sources of a marker, shapes (E,) / (E, 3)."""

    position_b: np.ndarray
    """Body-frame positions, (E, 3), m."""
    normal_b: np.ndarray
    """Body-frame emission axes, (E, 3) unit."""
    freq_hz: np.ndarray
    """Blink frequency, (E,), Hz."""
    duty: np.ndarray
    """ON fraction of a period, (E,)."""
    phase: np.ndarray
    """Phase of the rising edge, fraction of a period, (E,)."""
    led_id: np.ndarray
    """Marker LED id (LED groups) or ring LED index (ring), (E,) int64."""
    isotropic: np.ndarray
    """True where emission ignores the normal (ring LEDs), (E,) bool."""
    flux_1m: np.ndarray
    """Blob integral at 1 m on axis, (E,), background x px^2."""

    def __len__(self) -> int:
        return int(self.freq_hz.shape[0])


def emitters_from_marker(marker: Marker, settings: OpticsSettings) -> Emitters:
    """One emitter per LED group (type 'leds') or per ring LED (type 'ring')."""
    if marker.type == "leds":
        leds = marker.leds
        return Emitters(
            position_b=np.array([led.position_m for led in leds]),
            normal_b=np.array([led.normal for led in leds]),
            freq_hz=np.array([led.freq_hz for led in leds]),
            duty=np.array([led.duty for led in leds]),
            phase=np.array([led.phase for led in leds]),
            led_id=np.array([led.id for led in leds], dtype=np.int64),
            isotropic=np.zeros(len(leds), dtype=bool),
            flux_1m=np.full(len(leds), settings.flux_1m),
        )
    ring = marker.ring
    if ring is None:
        raise SimulationError(f"marker {marker.name!r} of type 'ring' has no ring")
    n = ring.n_leds
    return Emitters(
        position_b=ring.led_positions_m(),
        normal_b=np.tile(ring.normal, (n, 1)),
        freq_hz=np.full(n, ring.freq_hz),
        duty=np.full(n, ring.duty),
        phase=np.zeros(n),
        led_id=np.arange(n, dtype=np.int64),
        isotropic=np.ones(n, dtype=bool),
        flux_1m=np.full(n, settings.ring_flux_1m),
    )


def _rot_z(v: np.ndarray, ang_rad: float) -> np.ndarray:
    c, s = np.cos(ang_rad), np.sin(ang_rad)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], axis=-1)


def emission_factor(normal_b: np.ndarray, dir_b: np.ndarray, isotropic: np.ndarray, lobe_deg: float) -> np.ndarray:
    """Relative intensity towards unit directions ``dir_b`` (*, 3), 1 on the group's axis, (*,).

    Two Lambertian lobes (eq. 4.3) at +-lobe_deg about body z, normalised by their on-axis sum
    2 cos(lobe) (thesis Fig. 4.6).
    """
    lobe = np.deg2rad(lobe_deg)
    n1, n2 = _rot_z(normal_b, lobe), _rot_z(normal_b, -lobe)
    c1 = np.maximum(np.sum(n1 * dir_b, axis=-1), 0.0)
    c2 = np.maximum(np.sum(n2 * dir_b, axis=-1), 0.0)
    on_axis = np.maximum(np.sum(n1 * normal_b, axis=-1), 0.0) + np.maximum(np.sum(n2 * normal_b, axis=-1), 0.0)
    lambert = (c1 + c2) / np.maximum(on_axis, 1e-12)
    return np.where(isotropic, 1.0, lambert)


_PROJECT_CHUNK = 4096  # one fixed shape, so the jitted projection compiles once


def project_np(camera: Camera, points_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``evproc.kernels.camera.project`` on numpy points (N, 3) -> (uv (N, 2), valid (N,))."""
    n = points_c.shape[0]
    n_pad = -(-max(n, 1) // _PROJECT_CHUNK) * _PROJECT_CHUNK
    padded = np.zeros((n_pad, 3))
    padded[:, 2] = 1.0
    padded[:n] = points_c
    uv, valid = [], []
    for i in range(0, n_pad, _PROJECT_CHUNK):
        u, v = project(camera, padded[i:i + _PROJECT_CHUNK])
        uv.append(np.asarray(u))
        valid.append(np.asarray(v))
    return np.concatenate(uv)[:n], np.concatenate(valid)[:n]


@dataclass(frozen=True, eq=False)
class LedImages:
    """Images of N (emitter, time) pairs, shapes (N,) / (N, 2)."""

    uv: np.ndarray
    """Blob centre (u = column, v = row), (N, 2), px; NaN where not projectable."""
    in_sensor: np.ndarray
    """Projectable, in front of the lens model's limit, and inside the sensor, (N,) bool."""
    occluded: np.ndarray
    """Line of sight blocked by the airframe sphere, (N,) bool."""
    sigma_px: np.ndarray
    """Blob standard deviation, (N,), px."""
    peak: np.ndarray
    """Blob peak contrast over background (0 where invisible), (N,)."""
    distance_m: np.ndarray
    """Camera-to-LED distance, (N,), m."""


def led_images(
    camera: Camera,
    R_cam_enu: np.ndarray,
    p_enu_cam: np.ndarray,
    R_enu_body: np.ndarray,
    p_enu_body: np.ndarray,
    emitters: Emitters,
    index: np.ndarray,
    settings: OpticsSettings,
    *,
    mirror: bool = False,
) -> LedImages:
    """Image of emitter ``index[i]`` at body pose ``(R_enu_body[i], p_enu_body[i])``.

    R_cam_enu (3, 3) and p_enu_cam (3,) place the static camera; R_enu_body (N, 3, 3), p_enu_body
    (N, 3), index (N,). ``mirror`` images the LEDs' reflection in the ground plane (a virtual
    LED mirrored through z = ground_z_m, dimmed by the reflectance).
    """
    if mirror:
        # Reflect the whole body (an improper transform) through the ground plane.
        p_enu_body = p_enu_body.copy()
        p_enu_body[:, 2] = 2.0 * settings.ground_z_m - p_enu_body[:, 2]
        R_enu_body = MIRROR_Z @ R_enu_body
    pos_b = emitters.position_b[index]
    led_enu = p_enu_body + np.einsum("nij,nj->ni", R_enu_body, pos_b)
    led_cam = (led_enu - p_enu_cam) @ R_cam_enu.T
    uv, valid = project_np(camera, led_cam)
    dist = np.linalg.norm(led_cam, axis=1)
    inside = valid & (uv[:, 0] > -0.5) & (uv[:, 0] < camera.width - 0.5)
    inside &= (uv[:, 1] > -0.5) & (uv[:, 1] < camera.height - 0.5)
    # Direction from the LED to the camera in the body frame (R^-1 = R^T also for the mirror).
    cam_b = np.einsum("nji,nj->ni", R_enu_body, p_enu_cam - p_enu_body)
    d_b = cam_b - pos_b
    d_b /= np.maximum(np.linalg.norm(d_b, axis=1, keepdims=True), 1e-12)
    # Closest approach of the segment LED -> camera to the body centre (sphere occlusion).
    seg = cam_b - pos_b
    s = np.clip(-np.sum(pos_b * seg, axis=1) / np.maximum(np.sum(seg * seg, axis=1), 1e-12), 0.0, 1.0)
    closest = np.linalg.norm(pos_b + s[:, None] * seg, axis=1)
    occluded = closest < settings.body_radius_m
    factor = emission_factor(emitters.normal_b[index], d_b, emitters.isotropic[index], settings.lobe_deg)
    if mirror:
        factor = factor * settings.reflectance
    fx = float(np.asarray(camera.params)[0])
    sigma = np.sqrt(settings.psf_sigma_px**2 + (0.5 * fx * settings.led_size_m / np.maximum(dist, 1e-3)) ** 2)
    flux = emitters.flux_1m[index] * factor / np.maximum(dist, 1e-3) ** 2  # eq. 4.2, 4.3
    peak = np.where(inside & ~occluded, flux / (2.0 * np.pi * sigma**2), 0.0)
    return LedImages(
        uv=np.where(valid[:, None], uv, np.nan),
        in_sensor=inside,
        occluded=occluded,
        sigma_px=sigma,
        peak=peak,
        distance_m=dist,
    )
