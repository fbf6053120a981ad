"""Scene presets (ring, uvdar, stereo) and the settings of one simulated recording.

Geometry: a static camera stands at ``(0, 0, camera_height_m)`` in the local ENU frame and looks
north-ish at the centre of the UAV's path, ``(0, range_m, altitude_m)``. Stereo adds a second,
identical camera ``baseline_m`` to the right of the first (parallel optical axes, as in
stereo-indoor-positioning).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from evproc.errors import SimulationError
from evproc.kernels.camera import Camera
from evproc.sim import SCENES
from evproc.sim.distractors import Beacon, DistractorSettings, Lamp, Mover
from evproc.sim.events import SensorSettings
from evproc.sim.gnss import GnssSettings
from evproc.sim.marker import Led, Marker, Ring
from evproc.sim.noise import NoiseSettings
from evproc.sim.optics import OpticsSettings
from evproc.sim.trajectory import TrajectorySettings

LensKind = Literal["pinhole", "fisheye"]


@dataclass(frozen=True)
class CameraSettings:
    """Sensor size and lens of one camera."""

    width: int = 1280
    """Sensor width, px."""
    height: int = 720
    """Sensor height, px."""
    lens: LensKind = "pinhole"
    """'pinhole' (radial-tangential) or 'fisheye' (equidistant)."""
    hfov_deg: float = 70.0
    """Pinhole horizontal field of view (square pixels set the vertical one), deg."""
    radtan: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Pinhole distortion (k1, k2, p1, p2), Kalibr's radtan (k3 = 0)."""
    fisheye_fov_deg: float = 187.0
    """Fisheye field of view that spans the sensor width (equidistant r = f theta), deg."""

    def __post_init__(self) -> None:
        # 2048 px is EVT 3.0's 11-bit address limit (and that of the simulator's sort key).
        if not (0 < self.width <= 2048 and 0 < self.height <= 2048):
            raise SimulationError(f"camera size {self.width}x{self.height} must be in 1..2048 px")
        if self.lens not in ("pinhole", "fisheye"):
            raise SimulationError(f"camera lens must be 'pinhole' or 'fisheye', got {self.lens!r}")
        if not (0 < self.hfov_deg < 170) or not (0 < self.fisheye_fov_deg < 360):
            raise SimulationError(f"camera FOV out of range: hfov {self.hfov_deg}, fisheye {self.fisheye_fov_deg}")

    def camera(self) -> Camera:
        """The evproc camera model of this lens."""
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        if self.lens == "fisheye":
            f = 0.5 * self.width / math.radians(0.5 * self.fisheye_fov_deg)
            return Camera("pinhole-equi", self.width, self.height, np.array([f, f, cx, cy, 0.0, 0.0, 0.0, 0.0]))
        f = 0.5 * self.width / math.tan(math.radians(0.5 * self.hfov_deg))
        k1, k2, p1, p2 = self.radtan
        return Camera("pinhole-radtan", self.width, self.height, np.array([f, f, cx, cy, k1, k2, p1, p2, 0.0]))


@dataclass(frozen=True)
class SceneSettings:
    """Everything that defines one simulated recording."""

    name: str
    """Scene preset name."""
    marker: Marker
    """The marker the UAV carries."""
    camera: CameraSettings = field(default_factory=CameraSettings)
    """Camera sensor and lens (both cameras in stereo)."""
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    """UAV flight path; its centre is set from range_m/altitude_m."""
    optics: OpticsSettings = field(default_factory=OpticsSettings)
    """LED image model."""
    sensor: SensorSettings = field(default_factory=SensorSettings)
    """Event pixel model."""
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    """Noise and distractors."""
    distractors: DistractorSettings = field(default_factory=DistractorSettings)
    """Blinking lights that are not the marker: lamps, beacons, moving strobes (none by default)."""
    gnss: GnssSettings = field(default_factory=GnssSettings)
    """GNSS receiver and geodetic origin."""
    duration_s: float = 2.0
    """Recording length, s."""
    seed: int = 1
    """Master seed; the whole output is a function of it."""
    range_m: float = 6.0
    """Horizontal distance from the camera to the path centre, m."""
    altitude_m: float = 2.5
    """Height of the path centre in ENU, m."""
    camera_height_m: float = 1.5
    """Height of the camera in ENU, m."""
    baseline_m: float = 0.0
    """Stereo baseline (0: one camera), m."""
    rate_scale: float = 1.0
    """Multiplies the background-activity and hot-pixel rates (scale benchmarks)."""
    slice_us: int = 50_000
    """Length of one generation slice (bounds memory; output does not depend on it), us."""
    gt_rate_hz: float = 200.0
    """Rate of gt_world.tum / gt_camera.tum / visibility.csv, Hz."""
    pps: bool = True
    """Write a PPS trigger (rising at each UTC second, falling 100 ms later) on channel 0."""

    def __post_init__(self) -> None:
        if not (self.duration_s > 0):
            raise SimulationError(f"duration_s must be > 0, got {self.duration_s}")
        if not (0.5 <= self.range_m <= 200):
            raise SimulationError(f"range_m must be in [0.5, 200], got {self.range_m}")
        if self.baseline_m < 0 or self.rate_scale < 0:
            raise SimulationError("baseline_m and rate_scale must be >= 0")
        if self.slice_us < 1000:
            raise SimulationError(f"slice_us must be >= 1000, got {self.slice_us}")
        if self.gt_rate_hz < 200:
            raise SimulationError(f"gt_rate_hz must be >= 200, got {self.gt_rate_hz}")

    @property
    def n_cameras(self) -> int:
        return 2 if self.baseline_m > 0 else 1

    def path(self) -> TrajectorySettings:
        """The trajectory settings with centre, view direction and duration filled in.

        The path size is capped at a quarter of ``range_m`` so that close-range paths stay in view.
        """
        return dataclasses.replace(self.trajectory, center_enu_m=(0.0, self.range_m, self.altitude_m),
                                   view_dir_enu=(0.0, 1.0, 0.0), duration_s=self.duration_s,
                                   size_m=min(self.trajectory.size_m, 0.25 * self.range_m))

    def camera_poses(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(R_enu_cam (3, 3), p_enu_cam (3,))] per camera: OpenCV axes looking at the path centre."""
        p0 = np.array([0.0, 0.0, self.camera_height_m])
        fwd = np.array([0.0, self.range_m, self.altitude_m]) - p0
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd], axis=1)
        poses = [(R, p0)]
        if self.baseline_m > 0:
            poses.append((R, p0 + self.baseline_m * right))
        return poses


def x500_marker(freqs_hz: tuple[float, ...] = (4000.0, 2000.0, 4000.0 / 3.0, 1000.0), arm_m: float = 0.25) -> Marker:
    """X500 with one UV LED group at each arm tip (500 mm wheelbase -> 0.25 m arms; thesis section 3.1)."""
    names = ("arm_front_left", "arm_front_right", "arm_back_right", "arm_back_left")
    angles = np.deg2rad([45.0, -45.0, -135.0, 135.0])
    leds = []
    for i, (name, ang, f) in enumerate(zip(names, angles, freqs_hz)):
        d = np.array([np.cos(ang), np.sin(ang), 0.0])
        leds.append(Led(id=i, name=name, position_m=np.array([arm_m * d[0], arm_m * d[1], -0.02]), normal=d,
                        freq_hz=f, duty=0.5, phase=0.0))
    return Marker(type="leds", name="x500-uvdar", leds=tuple(leds))


OCTO_FREQS_HZ = (4000.0, 3200.0, 2500.0, 2000.0, 1600.0, 1250.0, 1000.0, 800.0)
"""LED frequencies of the LED-dense octocopter, Hz: neighbours 1.25-1.28x apart, above the 1.19x that
the constellation pipeline's freq_tolerance 0.08 needs to tell them apart."""


def octo_marker(freqs_hz: tuple[float, ...] = OCTO_FREQS_HZ, arm_m: float = 0.35) -> Marker:
    """LED-dense marker: an X8-like octocopter (0.7 m wheelbase) with one UV LED group per arm tip, the
    arms 45 deg apart, so 4-6 groups face the camera at once and their blobs are large when near."""
    leds = []
    for i, f in enumerate(freqs_hz):
        ang = np.deg2rad(22.5 + 45.0 * i)
        d = np.array([np.cos(ang), np.sin(ang), 0.0])
        leds.append(Led(id=i, name=f"arm_{i}", position_m=np.array([arm_m * d[0], arm_m * d[1], -0.02]), normal=d,
                        freq_hz=f, duty=0.5, phase=0.0))
    return Marker(type="leds", name="octo-dense", leds=tuple(leds))


def ring_marker(diameter_m: float = 0.61, freq_hz: float = 40.0, n_leds: int = 96) -> Marker:
    """The ring-marker papers' 0.61 m (2 ft) LED ring about the airframe, blinking at 40 Hz.

    96 discrete LEDs (a common strip density, 2 cm apart): far away each is an unresolved, dim
    point, so the ring's image breaks into separate dots where only the brightest pixels fire.
    """
    return Marker(type="ring", name="ring-0.61m",
                  ring=Ring(diameter_m=diameter_m, center_m=np.zeros(3), normal=np.array([0.0, 0.0, 1.0]),
                            freq_hz=freq_hz, duty=0.5, n_leds=n_leds))


def ring_leds_marker(scene: SceneSettings, n_leds: int) -> Marker:
    """The ring of ``scene`` with ``n_leds`` LEDs (24-32 LEDs 6-8 cm apart image as separate dots from
    ~10 m; 96 stay one band)."""
    if scene.marker.type != "ring":
        raise SimulationError(f"ring LEDs: scene {scene.name!r} has no ring marker")
    if not n_leds >= 8:
        raise SimulationError(f"ring LEDs: need at least 8, got {n_leds}")
    ring = scene.marker.ring
    return ring_marker(diameter_m=float(ring.diameter_m), freq_hz=float(ring.freq_hz), n_leds=int(n_leds))


RING_DISTRACTORS = DistractorSettings(
    lamps=(Lamp((0.3, 0.15), 100.0, sigma_px=0.7), Lamp((0.62, 0.3), 100.0, sigma_px=2.0),
           Lamp((0.1, 0.6), 120.0, sigma_px=1.2), Lamp((0.9, 0.75), 100.0, sigma_px=4.0),
           Lamp((0.2, 0.85), 99.7, sigma_px=4.0, modulation=0.13, threshold_noise=0.15)),
    beacons=(Beacon((0.7, 0.55), 43.0),),
    movers=(Mover((0.05, 0.35), (0.95, 0.45), move_hz=0.2, freq_hz=33.0),),
)
"""The ring scene's lights that are not the ring (issue 16): 100/120 Hz mains lamps of 2-12 px
(besides the noise's 120 Hz lamp; one off nominal mains at 99.7 Hz with a shallow flicker near the
pixels' threshold, which 4 ms binary frames count at 30-55 Hz, inside the ring's band), a static
beacon at 43 Hz near the ring's 40 Hz, and a strobe at 33 Hz crossing the view."""


def make_scene(name: str, **overrides) -> SceneSettings:
    """The preset ``name`` with ``SceneSettings`` fields replaced by ``overrides``."""
    if name == "uvdar":
        # The X500's body, battery and motor bells seen edge-on hide more than a 0.11 m sphere: 0.22 m
        # hides both far arms when the camera looks between them, so with the pilot's slow yaw swing
        # long stretches show 2 LEDs (36-40 % of windows), as on real flights (issue 17).
        base = SceneSettings(name="uvdar", marker=x500_marker(),
                             trajectory=TrajectorySettings(kind="circle", speed_mps=2.0, size_m=1.5,
                                                           yaw_swing_deg=60.0),
                             optics=OpticsSettings(body_radius_m=0.22))
    elif name == "octo":
        # LED-dense (issue 18): most events come from 8 large, near LED blobs, not from noise.
        base = SceneSettings(name="octo", marker=octo_marker(), range_m=5.0,
                             trajectory=TrajectorySettings(kind="circle", speed_mps=2.0, size_m=1.5))
    elif name == "ring":
        base = SceneSettings(
            name="ring", marker=ring_marker(),
            camera=CameraSettings(width=768, height=640, hfov_deg=60.0),
            trajectory=TrajectorySettings(kind="circle", speed_mps=1.5, size_m=2.5),
            range_m=10.0, altitude_m=4.0, camera_height_m=0.5,
            sensor=SensorSettings(tau_bg_us=1500.0),
            optics=OpticsSettings(reflectance=0.0, psf_sigma_px=1.0),
            noise=NoiseSettings(lamp_freq_hz=120.0),
            distractors=RING_DISTRACTORS,
            gt_rate_hz=200.0,
        )
    elif name == "stereo":
        base = SceneSettings(
            name="stereo", marker=x500_marker(),
            trajectory=TrajectorySettings(kind="figure8", speed_mps=1.0, size_m=1.0),
            range_m=4.0, altitude_m=1.5, camera_height_m=1.2, baseline_m=0.36,
            optics=OpticsSettings(reflectance=0.05),
            noise=NoiseSettings(branch=False, static_light_xy=(0.3, 0.1)),
        )
    else:
        raise SimulationError(f"unknown scene {name!r}; choose one of {SCENES}")
    fields = {f.name for f in dataclasses.fields(SceneSettings)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise SimulationError(f"unknown scene settings {bad}")
    return dataclasses.replace(base, **overrides)
