"""``evproc run``: one pipeline over one recording (or a manifest of many), chunked and scheduled.

validate the config -> open the store(s), camera and marker -> partition into chunks with the
halo the pipeline's windows need -> run chunk tasks (dask or in-process), each chunk written to
OUT/chunks/ so an interrupted run resumes -> merge in chunk order -> temporal post-processing ->
poses.parquet, poses.tum, detections.zarr, run.json (docs/outputs.md).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from evproc import __version__
from evproc import outputs as out_files
from evproc.cluster.partition import partition
from evproc.cluster.schedule import ScheduleResult, merge_tables, run_chunks
from evproc.cluster.tasks import MultiStoreTask, StoreTask, store_extent
from evproc.cluster.workers import enable_jax_cache, limit_heap_growth, summarize_compile_stats
from evproc.config import RunConfig, config_to_dict
from evproc.errors import ConfigError, PipelineError
from evproc.pipelines.temporal import apply_temporal
from evproc.pipelines.windows import split_table
from evproc.runlock import RunLock, remove_leftovers
from evproc.store import open_store


@dataclass(frozen=True)
class RunResult:
    """What a run produced."""

    output: Path
    """Output folder."""
    n_windows: int
    """Output windows processed."""
    n_poses: int
    """Windows with a pose (before gating)."""
    n_gated: int
    """Poses rejected by the outlier gate."""
    n_blobs: int
    """Detections written to detections.zarr."""
    schedule: ScheduleResult
    """Chunks computed/skipped, where, wall time of the chunk phase."""
    seconds: float
    """Wall time of the whole run, s."""
    files: tuple[Path, ...]
    """Files written."""


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest() if Path(path).is_file() else ""


def _load_camera(config: RunConfig, width: int, height: int):
    from evproc.calib import load_camchain, load_camera

    if config.camera_name is None:
        return load_camera(config.camera, expect_width=width, expect_height=height)
    chain = load_camchain(config.camera)
    if config.camera_name not in chain:
        raise ConfigError(f"config: camera_name {config.camera_name!r} is not in {config.camera}; "
                          f"allowed values: {', '.join(chain)}")
    return chain[config.camera_name][0]


def build_task(config: RunConfig) -> tuple[Callable, int, int, list[Path]]:
    """(chunk task, window_us, step_us, store paths) for the configured pipeline."""
    if config.pipeline == "stereo":
        return _stereo_task(config)
    store = open_store(config.recording)
    camera = _load_camera(config, store.width, store.height)
    (window_us, step_us), (process, kwargs) = _mono_pipeline(config, camera)
    return StoreTask(str(config.recording), step_us, process, kwargs), window_us, step_us, [config.recording]


def _mono_pipeline(config: RunConfig, camera):
    """((window_us, step_us), (process, kwargs)) of a monocular pipeline on one camera."""
    from evproc.sim.marker import load_marker

    marker = load_marker(config.marker)
    source = config.stereo.source if config.pipeline == "stereo" else config.pipeline
    if source == "constellation":
        from evproc.pipelines import constellation as pipe

        if marker.type != "leds":
            raise PipelineError(f"pipeline constellation needs a marker of type 'leds', {config.marker} is "
                                f"{marker.type!r}")
        model = pipe.model_from_marker(camera, marker)
        settings = config.constellation
    elif source == "ring":
        from evproc.pipelines import ring as pipe

        if marker.type != "ring":
            raise PipelineError(f"pipeline ring needs a marker of type 'ring', {config.marker} is {marker.type!r}")
        model = pipe.model_from_marker(camera, marker)
        settings = config.ring
        if config.camera_pose is not None:
            from evproc.gt.geodesy import load_camera_pose

            # A level ring's normal is the world up; R_enu_cam^T maps it into the camera frame.
            up = load_camera_pose(config.camera_pose, camera=config.camera_name).rotation_enu_cam().inv().apply(
                [0.0, 0.0, 1.0])
            settings = replace(settings, prior_normal_cam=tuple(float(v) for v in up))
    else:
        raise PipelineError(f"pipeline {source!r} has no per-camera detector")
    pipe.validate(settings, model)
    return pipe.window_us_step(settings), (pipe.process_chunk, {"settings": settings, "model": model})


def _stereo_task(config: RunConfig):
    from evproc.calib import load_camchain
    from evproc.pipelines import stereo

    names = list(config.recordings)
    paths = [config.recordings[n] for n in names]
    chain = load_camchain(config.camera)
    missing = [n for n in names if n not in chain]
    if missing:
        raise ConfigError(f"config: recordings name camera(s) {', '.join(missing)} that {config.camera} lacks; "
                          f"allowed values: {', '.join(chain)}")
    order = [n for n in chain if n in names]  # camchain order: T_cn_cnm1 chains cam0 -> cam1 -> ...
    if order[0] != next(iter(chain)):
        raise ConfigError(f"config: stereo recordings must include the first camera of {config.camera}")
    cameras = tuple(chain[n][0] for n in order)
    T = stereo.chain_extrinsics([chain[n][1] if i else None for i, n in enumerate(chain)])
    T = T[[list(chain).index(n) for n in order]]
    stores = {n: open_store(config.recordings[n]) for n in order}
    for n, cam in zip(order, cameras):
        if (cam.width, cam.height) != (stores[n].width, stores[n].height):
            raise ConfigError(f"config: camera {n} is {cam.width}x{cam.height} px but {config.recordings[n]} is "
                              f"{stores[n].width}x{stores[n].height}")
    s = config.stereo
    led_ids, led_pos = np.zeros(0, np.int64), np.zeros((0, 3))
    if config.marker is not None:
        from evproc.sim.marker import load_marker

        marker = load_marker(config.marker)
        if marker.type == "leds":
            leds = sorted(marker.leds, key=lambda led: led.id)
            led_ids = np.array([led.id for led in leds], np.int64)
            led_pos = np.array([led.position_m for led in leds])
    if s.source == "csv":
        if s.detections_csv is None:
            raise ConfigError("config: stereo.source 'csv' needs stereo.detections_csv")
        detector_settings, models = config.constellation, ()
        detections = stereo.load_detections_csv(Path(s.detections_csv), len(cameras))
    else:
        per = [_mono_pipeline(config, cam) for cam in cameras]
        detector_settings = per[0][1][1]["settings"]
        models, detections = tuple(p[1][1]["model"] for p in per), None
    window_us, step_us = stereo.window_us_step(s, detector_settings)
    model = stereo.StereoModel(cameras=cameras, T_ci_c0=T, detector=s.source, detector_settings=detector_settings,
                               detector_models=models, led_ids=led_ids, led_positions_m=led_pos,
                               detections=detections)
    kwargs = {"settings": s, "window_us": window_us, "step_us": step_us, "model": model}
    task = MultiStoreTask(tuple(str(config.recordings[n]) for n in order), step_us, stereo.process_chunk, kwargs)
    return task, window_us, step_us, [config.recordings[n] for n in order]


def job_key(config: RunConfig, chunks, stores: list[Path]) -> str:
    """Fingerprint of everything a chunk's result depends on (not scheduling, not post-processing)."""
    parts = {
        "version": __version__, "pipeline": config.pipeline,
        "settings": config_to_dict(getattr(config, config.pipeline)),
        "per_camera": config_to_dict(config.constellation if config.stereo.source == "constellation"
                                     else config.ring) if config.pipeline == "stereo" else None,
        "stores": [[str(Path(p).resolve()), s.n_events, s.t_last_us] for p, s in ((p, open_store(p)) for p in stores)],
        "camera": _file_digest(config.camera), "camera_name": config.camera_name,
        "camera_pose": _file_digest(config.camera_pose) if config.camera_pose else "",
        "detections_csv": _file_digest(Path(config.stereo.detections_csv))
        if config.pipeline == "stereo" and config.stereo.detections_csv else "",
        "marker": _file_digest(config.marker) if config.marker else "",
        "chunks": [[c.t0_us, c.t1_us, c.read_t0_us, c.read_t1_us] for c in chunks],
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def _time_range(config: RunConfig, stores: list[Path]) -> tuple[int, int, int]:
    extent = store_extent(stores)
    t_first, t_last, n_events = extent
    if n_events == 0:
        raise PipelineError(f"run: {stores[0]} holds no events")
    if config.t_start_s is not None:
        t_first = max(t_first, int(round(config.t_start_s * 1e6)))
    if config.t_end_s is not None:
        t_last = min(t_last, int(round(config.t_end_s * 1e6)) - 1)
    if t_last < t_first:
        raise ConfigError(f"config: t_start_s/t_end_s select no time of the recording "
                          f"({extent[0]} .. {extent[1]} us)")
    return t_first, t_last, n_events


def _postprocess(poses: dict[str, np.ndarray], config: RunConfig) -> dict[str, np.ndarray]:
    """Keep windows with a pose; gate and smooth; distance and flags follow the new positions."""
    keep = poses.pop("valid")
    poses = {k: v[keep] for k, v in poses.items()}
    xyz = np.stack([poses["x_m"], poses["y_m"], poses["z_m"]], axis=1)
    new, accepted, flags = apply_temporal(poses["t_us"], xyz, np.ones(len(xyz), bool), config.temporal)
    xyz = np.where(accepted[:, None], new, xyz)
    poses["x_m"], poses["y_m"], poses["z_m"] = xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy()
    poses["distance_m"] = np.linalg.norm(xyz, axis=1)
    poses["flags"] = (poses["flags"] | flags).astype(np.uint32)
    return poses


def _check_plausible(config: RunConfig, window_us: int, step_us: int, t_first: int, t_last: int,
                     n_events: int) -> None:
    """Refuse settings that cannot give a useful result but would run for hours, before any chunk."""
    span_us = t_last - t_first + 1
    if window_us > span_us:
        raise ConfigError(f"config: {config.pipeline} windows of {window_us} us are longer than the "
                          f"{span_us} us of recording to process; shorten the window")
    n_windows = span_us // step_us + 1
    if n_windows > n_events:
        raise ConfigError(f"config: {config.pipeline} output every {step_us} us gives {n_windows} windows for "
                          f"{n_events} events, an output rate above the event rate "
                          f"({n_events / (span_us * 1e-6):.0f} events/s); lower output_hz")
    overlap = -(-window_us // step_us)
    if overlap > config.partition.max_window_overlap:
        raise ConfigError(f"config: {config.pipeline} windows of {window_us} us every {step_us} us put each event "
                          f"in {overlap} windows (partition.max_window_overlap is "
                          f"{config.partition.max_window_overlap}); lower output_hz or shorten the window")


def run(*, config: RunConfig, log: Callable[[str], None] | None = None) -> RunResult:
    """Run one configured pipeline end to end, holding its output folder's lock; see the module docstring."""
    say = log or (lambda msg: print(msg, file=sys.stderr))
    start = time.perf_counter()
    out = Path(config.output)
    out_files.check_output_dir(out, overwrite=config.overwrite)
    with RunLock(out, say):
        for name in remove_leftovers(out):
            say(f"{out / name}: removed, a temporary file of an interrupted run")
        return _run_locked(config, out, say, start)


def _run_locked(config: RunConfig, out: Path, say: Callable[[str], None], start: float) -> RunResult:
    enable_jax_cache()  # in-process chunks and the main process's own kernels; workers get it by env
    limit_heap_growth()  # likewise: flat memory of in-process chunks (see evproc.cluster.workers)
    task, window_us, step_us, stores = build_task(config)
    t_first, t_last, n_events = _time_range(config, stores)
    chunks = partition(t_first_us=t_first, t_last_us=t_last, n_events=n_events, window_us=window_us,
                       step_us=step_us, settings=config.partition)
    _check_plausible(config, window_us, step_us, t_first, t_last, n_events)
    say(f"{config.pipeline}: {len(chunks)} chunks, windows of {window_us} us every {step_us} us")
    key = job_key(config, chunks, stores)
    sched = run_chunks(task, chunks, out_dir=out, job_key=key, settings=config.schedule, log=say,
                       fresh=config.overwrite)
    poses, blobs = split_table(merge_tables(sched.paths))
    n_windows = int(poses["t_us"].size)
    if config.estimator == "batch" and config.pipeline == "constellation":
        from evproc.estimate import estimate_batch

        poses = estimate_batch(poses, blobs, model=task.kwargs["model"], step_us=step_us, settings=config.batch,
                               schedule=config.schedule, pose=config.constellation.pose)
    else:
        poses = _postprocess(poses, config)
    order = np.lexsort((blobs["x_px"], blobs["y_px"], blobs["cam"], blobs["t_us"]))
    blobs = {k: v[order] for k, v in blobs.items()}
    files = [out / out_files.POSES_PARQUET]
    out_files.write_poses_parquet(files[0], poses)
    if config.outputs.tum:
        files.append(out / out_files.POSES_TUM)
        out_files.write_text(files[-1], out_files.tum_lines(poses))
    if config.outputs.detections:
        files.append(out / out_files.DETECTIONS_ZARR)
        out_files.write_detections_zarr(files[-1], blobs, window_us=window_us, step_us=step_us,
                                        pipeline=config.pipeline)
    n_gated = int(np.count_nonzero(poses["flags"] & 1))
    summary = {
        "format": "evproc-run-summary/1", "evproc_version": __version__, "pipeline": config.pipeline,
        "config": config_to_dict(replace(config, output=Path("."))),
        "inputs": {"stores": [str(p) for p in stores], "n_events": n_events, "t_first_us": t_first,
                   "t_last_us": t_last},
        "windows": {"window_us": window_us, "step_us": step_us, "n_windows": n_windows},
        "counts": {"poses": int(poses["t_us"].size), "gated": n_gated, "blobs": int(blobs["t_us"].size),
                   "poses_by_n_leds": {str(k): int(v) for k, v in
                                       zip(*np.unique(poses["n_leds"], return_counts=True))}},
        "versions": _versions(),
        "jax_compilation_cache": summarize_compile_stats(sched.compile_stats),
    }
    files.append(out / out_files.RUN_JSON)
    out_files.write_run_json(files[-1], summary)
    if not config.outputs.keep_chunks:
        shutil.rmtree(out / "chunks", ignore_errors=True)
    return RunResult(output=out, n_windows=n_windows, n_poses=int(poses["t_us"].size), n_gated=n_gated,
                     n_blobs=int(blobs["t_us"].size), schedule=sched, seconds=time.perf_counter() - start,
                     files=tuple(files))


def _versions() -> dict[str, str]:
    import dask
    import jax
    import zarr

    return {"numpy": np.__version__, "jax": jax.__version__, "zarr": zarr.__version__, "dask": dask.__version__,
            "python": sys.version.split()[0]}


def run_many(*, configs: list[RunConfig], log: Callable[[str], None] | None = None) -> list[RunResult]:
    """Run a manifest's configs one after another (each uses the cluster its config names)."""
    return [run(config=c, log=log) for c in configs]
