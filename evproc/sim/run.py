"""Streaming generation of a simulated recording and its ground truth (``evproc simulate``).

Time is cut into slices of ``slice_us``; each slice's events are generated from LED edges and
noise whose randomness is keyed by global edge numbers and fixed noise blocks (never by the
slice), sorted by (t, y, p, x) -- the order the EVT 3.0 writer uses -- and streamed into the
store (and RAW file), so memory stays bounded and the output does not depend on the slicing.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evproc.errors import OutputError
from evproc.events import Events, Triggers
from evproc.io.evt3_writer import Evt3Writer
from evproc.kernels.camera import Camera
from evproc.sim.distractors import distractor_events
from evproc.sim.events import edge_keys, edges_to_events, sort_slice, threshold_map
from evproc.sim.gnss import simulate_gnss, write_gnss
from evproc.sim.marker import marker_to_dict, save_marker
from evproc.sim.noise import noise_events
from evproc.sim.optics import Emitters, emission_factor, emitters_from_marker, led_images
from evproc.sim.scenes import SceneSettings
from evproc.sim.trajectory import Trajectory
from evproc.sim.writer import write_camchain, write_camera_pose, write_truth, write_tum, write_visibility
from evproc.store import StoreWriter


@dataclass(frozen=True, eq=False)
class CameraSim:
    """One static camera of a scene and its fixed-pattern state."""

    index: int
    """Camera number (0, 1)."""
    camera: Camera
    """Lens model."""
    R_enu_cam: np.ndarray
    """Camera axes in ENU, (3, 3)."""
    p_enu_cam: np.ndarray
    """Camera position in ENU, (3,), m."""
    seed: int
    """Seed of this camera's pixel and noise randomness."""
    thresholds: np.ndarray
    """Per-pixel contrast thresholds, (H, W)."""


def camera_sims(scene: SceneSettings) -> list[CameraSim]:
    """The scene's cameras, each with its own seed (so stereo noise is independent)."""
    cam = scene.camera.camera()
    out = []
    for i, (R, p) in enumerate(scene.camera_poses()):
        seed = int(np.random.SeedSequence([scene.seed, i]).generate_state(1, np.uint64)[0] >> np.uint64(1))
        out.append(CameraSim(i, cam, R, p, seed, threshold_map(seed, cam.width, cam.height, scene.sensor)))
    return out


def _edges(emitters: Emitters, t0_us: float, t1_us: float) -> tuple[np.ndarray, ...]:
    """All edges whose bursts can reach [t0_us, t1_us): (emitter, edge number, rising, t_us, t_on, t_off)."""
    parts = []
    for e in range(len(emitters)):
        period = 1e6 / emitters.freq_hz[e]
        t_on = emitters.duty[e] * period
        for rising, offset, length in ((True, 0.0, t_on), (False, emitters.duty[e], period - t_on)):
            k = np.arange(np.floor((t0_us - length) / period - emitters.phase[e] - offset),
                          np.ceil(t1_us / period - emitters.phase[e] - offset) + 1).astype(np.int64)
            t = (k + emitters.phase[e] + offset) * period
            keep = (t + length > t0_us) & (t < t1_us)
            n = int(keep.sum())
            parts.append((np.full(n, e), k[keep], np.full(n, rising), t[keep], np.full(n, t_on),
                          np.full(n, period - t_on)))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(6))


def slice_events(scene: SceneSettings, traj: Trajectory, emitters: Emitters, cam: CameraSim,
                 t0_us: int, t1_us: int) -> Events:
    """All events of one camera with t0_us <= t < t1_us, sorted by (t, y, p, x)."""
    e_idx, k, rising, t_edge, t_on, t_off = _edges(emitters, float(t0_us), float(t1_us))
    parts = []
    if e_idx.size:
        R_enu_body, p_enu_body = traj.pose(t_edge * 1e-6)
        mirrors = (False, True) if scene.optics.reflectance > 0 else (False,)
        for mirror in mirrors:
            img = led_images(cam.camera, cam.R_enu_cam.T, cam.p_enu_cam, R_enu_body, p_enu_body, emitters,
                             e_idx, scene.optics, mirror=mirror)
            key = edge_keys(cam.seed, e_idx, k, rising, stream=int(mirror))
            parts.append(edges_to_events(t_edge_us=t_edge, uv=img.uv, sigma_px=img.sigma_px, peak=img.peak,
                                         rising=rising, t_on_us=t_on, t_off_us=t_off, key=key,
                                         thresholds=cam.thresholds, settings=scene.sensor))
    noise = dataclasses.replace(scene.noise, ba_rate_hz=scene.noise.ba_rate_hz * scene.rate_scale,
                                hot_rate_hz=scene.noise.hot_rate_hz * scene.rate_scale)
    nz = noise_events(cam.seed, t0_us, t1_us, cam.camera.width, cam.camera.height, cam.thresholds, noise)
    parts.append((nz.t, nz.x, nz.y, nz.p))
    dz = distractor_events(cam.seed, t0_us, t1_us, cam.camera.width, cam.camera.height, cam.thresholds,
                           scene.distractors, scene.noise, scene.sensor)
    parts.append((dz.t, dz.x, dz.y, dz.p))
    t, x, y, p = (np.concatenate([part[i] for part in parts]) for i in range(4))
    return Events(*sort_slice(t, x, y, p, t0_us, t1_us))


def iter_slices(scene: SceneSettings, cam: CameraSim, slice_us: int | None = None) -> Iterator[tuple[int, Events]]:
    """(t0_us, events) per slice of one camera over [0, duration)."""
    traj = Trajectory(scene.path())
    emitters = emitters_from_marker(scene.marker, scene.optics)
    step = int(slice_us or scene.slice_us)
    end = int(round(scene.duration_s * 1e6))
    for t0 in range(0, end, step):
        yield t0, slice_events(scene, traj, emitters, cam, t0, min(t0 + step, end))


def clock_offset_s(scene: SceneSettings) -> float:
    """The hidden camera-to-UTC offset: t_utc_s = t_cam_us * 1e-6 + offset."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([scene.seed, 0xC10C])))
    return scene.gnss.utc_start_s + float(rng.uniform(0.0, scene.gnss.max_offset_s))


def pps_triggers(offset_s: float, t0_us: int, t1_us: int) -> Triggers:
    """PPS on channel 0: rising at each whole UTC second, falling 100 ms later, camera time in [t0, t1)."""
    k = np.arange(np.floor(offset_s + t0_us * 1e-6) - 1, np.ceil(offset_s + t1_us * 1e-6) + 1)
    t = np.concatenate([(k - offset_s) * 1e6, (k - offset_s + 0.1) * 1e6])
    v = np.concatenate([np.ones(k.size), np.zeros(k.size)])
    t_us = np.round(t).astype(np.int64)
    keep = (t_us >= t0_us) & (t_us < t1_us)
    order = np.argsort(t_us[keep], kind="stable")
    return Triggers.from_arrays(t_us[keep][order], np.zeros(order.size), v[keep][order])


def visibility(scene: SceneSettings, cam: CameraSim, t_s: np.ndarray) -> list[str]:
    """Visible LED ids per time (in the sensor, facing the camera, not behind the airframe); ring: 'ring'."""
    traj = Trajectory(scene.path())
    emitters = emitters_from_marker(scene.marker, scene.optics)
    n_e = len(emitters)
    R, p = traj.pose(np.repeat(t_s, n_e))
    idx = np.tile(np.arange(n_e), t_s.size)
    img = led_images(cam.camera, cam.R_enu_cam.T, cam.p_enu_cam, R, p, emitters, idx, scene.optics)
    cam_b = np.einsum("nji,nj->ni", R, cam.p_enu_cam - p)
    d = cam_b - emitters.position_b[idx]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    facing = emission_factor(emitters.normal_b[idx], d, emitters.isotropic[idx], scene.optics.lobe_deg) > 0
    vis = (img.in_sensor & ~img.occluded & facing).reshape(t_s.size, n_e)
    if scene.marker.type == "ring":
        return ["ring" if row.sum() * 2 >= n_e else "" for row in vis]
    ids = emitters.led_id
    return [",".join(str(int(i)) for i in ids[row]) for row in vis]


@dataclass(frozen=True)
class SimulationResult:
    """What ``simulate`` wrote and how fast."""

    out_dir: Path
    """Output folder."""
    stores: tuple[Path, ...]
    """Event store per camera."""
    raws: tuple[Path, ...]
    """EVT 3.0 file per camera (empty without raw)."""
    n_events: tuple[int, ...]
    """Events per camera."""
    duration_s: float
    """Recording length, s."""
    wall_s: float
    """Generation and writing wall time, s."""
    clock_offset_s: float
    """The hidden camera-to-UTC offset, s."""

    @property
    def events_per_s(self) -> float:
        """Mean event rate of the recording (all cameras), events/s."""
        return sum(self.n_events) / self.duration_s

    @property
    def generated_mev_per_s(self) -> float:
        """Generation throughput, M events per wall second."""
        return sum(self.n_events) / max(self.wall_s, 1e-9) / 1e6


def _prepare_dir(out_dir: Path, names: list[str], overwrite: bool) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    if not overwrite:
        existing = [n for n in names if (out_dir / n).exists()]
        if existing:
            raise OutputError(f"{out_dir}: {existing[0]} already exists (pass --overwrite to replace it)")


def simulate(scene: SceneSettings, out_dir: str | Path, *, raw: bool = False, overwrite: bool = False,
             progress: bool = False) -> SimulationResult:
    """Generate the recording(s) and every ground-truth file of ``scene`` into ``out_dir``."""
    out_dir = Path(out_dir)
    cams = camera_sims(scene)
    stem = ["recording"] if len(cams) == 1 else [f"cam{c.index}" for c in cams]
    files = [f"{s}.zarr" for s in stem] + ([f"{s}.raw" for s in stem] if raw else [])
    files += ["camchain.yaml", "marker.yaml", "camera_pose.yaml", "gt_world.tum", "gt_camera.tum", "gnss.nmea",
              "gnss.csv", "truth.yaml", "visibility.csv"]
    _prepare_dir(out_dir, files, overwrite)
    offset = clock_offset_s(scene)
    started = time.perf_counter()
    header = {"simulator": f"evproc-sim {scene.name}", "seed": str(scene.seed)}
    end_us = int(round(scene.duration_s * 1e6))
    n_slices = -(-end_us // scene.slice_us) * len(cams)
    bar = _progress(n_slices, progress)
    counts = []
    for cam, s in zip(cams, stem):
        n = 0
        with StoreWriter.create(out_dir / f"{s}.zarr", width=cam.camera.width, height=cam.camera.height,
                                source_name=f"simulated {scene.name}", source_format="simulated", header=header,
                                overwrite=overwrite) as store:
            rawf = Evt3Writer(out_dir / f"{s}.raw", width=cam.camera.width, height=cam.camera.height,
                              header=header) if raw else None
            try:
                for t0, ev in iter_slices(scene, cam):
                    trig = pps_triggers(offset, t0, min(t0 + scene.slice_us, end_us)) if scene.pps else Triggers.empty()
                    store.append(ev)
                    store.append_triggers(trig)
                    if rawf is not None:
                        rawf.write(ev, trig)
                    n += len(ev)
                    bar(1)
            finally:
                if rawf is not None:
                    rawf.close()
            store.finalize({"simulated": True, "scene": scene.name, "camera": f"cam{cam.index}"})
        counts.append(n)
    wall = time.perf_counter() - started
    vis_summary = _write_ground_truth(scene, cams, out_dir, offset)
    result = SimulationResult(out_dir, tuple(out_dir / f"{s}.zarr" for s in stem),
                              tuple(out_dir / f"{s}.raw" for s in stem) if raw else (), tuple(counts),
                              scene.duration_s, wall, offset)
    write_truth(out_dir / "truth.yaml", {
        "clock_offset_s": offset,
        "seed": scene.seed,
        "scene": _scene_doc(scene),
        "visibility": vis_summary,
        "n_events": list(counts),
        "events_per_s": result.events_per_s,
    })
    return result


def _progress(total: int, enabled: bool):
    if not enabled:
        return lambda n: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="slice", desc="simulate", file=sys.stderr, leave=False)
    return bar.update


def _scene_doc(scene: SceneSettings) -> dict:
    doc = {}
    for f in dataclasses.fields(scene):
        value = getattr(scene, f.name)
        doc[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) and f.name != "marker" else value
    doc["marker"] = marker_to_dict(scene.marker)
    doc["trajectory"] = dataclasses.asdict(scene.path())
    return _plain(doc)


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def _write_ground_truth(scene: SceneSettings, cams: list[CameraSim], out_dir: Path, offset: float) -> dict:
    traj = Trajectory(scene.path())
    t_s = np.arange(0.0, scene.duration_s, 1.0 / scene.gt_rate_hz)
    R_wb, p_wb = traj.pose(t_s)
    write_tum(out_dir / "gt_world.tum", t_s, R_wb, p_wb)
    for cam in cams:
        R_cw = cam.R_enu_cam.T
        name = "gt_camera.tum" if cam.index == 0 else f"gt_camera_cam{cam.index}.tum"
        write_tum(out_dir / name, t_s, R_cw @ R_wb, (p_wb - cam.p_enu_cam) @ R_cw.T)
    write_camchain(out_dir / "camchain.yaml", [c.camera for c in cams], [(c.R_enu_cam, c.p_enu_cam) for c in cams])
    save_marker(scene.marker, out_dir / "marker.yaml")
    g = scene.gnss
    origin = (g.origin_lat_deg, g.origin_lon_deg, g.origin_h_m)
    write_camera_pose(out_dir / "camera_pose.yaml", [(c.R_enu_cam, c.p_enu_cam) for c in cams], origin)
    log = simulate_gnss(traj.position, traj.velocity, scene.duration_s, offset, scene.seed, g)
    write_gnss(log, out_dir / "gnss.nmea", out_dir / "gnss.csv", g)
    summary = {}
    for cam in cams:
        # In blocks of GT samples so that long flights with many ring LEDs stay memory-bounded.
        vis = [v for i in range(0, t_s.size, 8192) for v in visibility(scene, cam, t_s[i:i + 8192])]
        name = "visibility.csv" if cam.index == 0 else f"visibility_cam{cam.index}.csv"
        write_visibility(out_dir / name, t_s, vis)
        ids = [str(int(i)) for i in emitters_from_marker(scene.marker, scene.optics).led_id]
        labels = ["ring"] if scene.marker.type == "ring" else ids
        summary[f"cam{cam.index}"] = {
            lab: float(np.mean([lab in v.split(",") for v in vis])) for lab in labels
        }
    return summary
