"""``evproc run``: run a localization pipeline from a YAML config/manifest or from flags."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from evproc.errors import ConfigError

COMMAND = "run"
HELP = "run a localization pipeline over recordings (config file, manifest, or flags)"
DESCRIPTION = (
    "Run the ring, constellation or stereo pipeline chunk by chunk, on a local dask cluster or "
    "an existing one (--scheduler). Writes poses.parquet, poses.tum, detections.zarr and run.json "
    "into the output folder; an interrupted run resumes from OUT/chunks/."
)
ORDER = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", nargs="?", type=Path, help="run config or dataset manifest (YAML)")
    parser.add_argument("--recording", type=Path, help="event store (.zarr) of a monocular run")
    parser.add_argument("--camera", type=Path, help="camera calibration file (Kalibr/OpenCV/OCamCalib)")
    parser.add_argument("--camera-name", help="camera of a camchain (default: the first)")
    parser.add_argument("--marker", type=Path, help="marker.yaml")
    parser.add_argument("--camera-pose", type=Path, help="camera_pose.yaml (gravity prior of the ring pipeline)")
    parser.add_argument("-o", "--output", type=Path, help="output folder")
    parser.add_argument("--pipeline", choices=["ring", "constellation", "stereo"], help="pipeline to run")
    parser.add_argument("--estimator", choices=["window", "batch"],
                        help="poses per window (window) or estimated over the whole flight (batch; constellation "
                        "only); default: batch for constellation, window otherwise")
    parser.add_argument("--scheduler", help="address of a running dask scheduler: tcp/tls/ucx://HOST:PORT, e.g. "
                        "tcp://host:8786")
    parser.add_argument("--workers", type=int, help="local worker processes (0: run in this process)")
    parser.add_argument("--chunk-s", type=float, help="chunk length, s (default: from the event rate)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing outputs and recompute every chunk (empties OUT/chunks/)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dashboard", action="store_true", help="serve the local cluster's dask dashboard (bokeh)")
    parser.add_argument("--threads", action="store_true",
                        help="run the local cluster's workers as threads of this process, not processes")


def _flags_to_dict(args: argparse.Namespace) -> dict:
    data: dict = {}
    for key in ("recording", "camera", "camera_name", "marker", "camera_pose", "output", "pipeline", "estimator"):
        value = getattr(args, key)
        if value is not None:
            data[key] = str(value) if isinstance(value, Path) else value
    return data


def _apply_overrides(config, args: argparse.Namespace):
    schedule = config.schedule
    if args.scheduler is not None:
        schedule = replace(schedule, scheduler=args.scheduler)
    if args.workers is not None:
        schedule = replace(schedule, n_workers=args.workers)
    if args.no_progress:
        schedule = replace(schedule, progress=False)
    if args.dashboard:
        schedule = replace(schedule, dashboard=True)
    if args.threads:
        schedule = replace(schedule, threads=True)
    partition = replace(config.partition, chunk_s=args.chunk_s) if args.chunk_s is not None else config.partition
    return replace(config, schedule=schedule, partition=partition,
                   overwrite=config.overwrite or args.overwrite)


def run(args: argparse.Namespace) -> int:
    # Imported here, not at module level: evproc.config pulls in dask, and every evproc command
    # builds this parser.
    if _default_local_workers(args):
        from evproc.cluster.workers import start_fork_server

        # The local workers' fork server imports jax beside this process's imports (evproc.config).
        start_fork_server(("evproc.programs", "evproc.cluster.tasks"))
    from evproc.config import is_manifest, load_manifest, load_run_config, run_config_from_dict
    from evproc.run import run as run_pipeline

    flags = _flags_to_dict(args)
    if args.config is not None:
        if is_manifest(args.config):
            if flags:
                raise ConfigError(f"run: a manifest takes no --{next(iter(flags)).replace('_', '-')}")
            configs = load_manifest(args.config)
        else:
            # With flags, only the merged config is validated: a flag may supply what the file lacks.
            configs = [_merge_flags(args.config, flags) if flags else load_run_config(args.config)]
    else:
        missing = [f"--{k}" for k in ("recording", "camera", "output") if k not in flags]
        if missing:
            raise ConfigError(f"run: give a CONFIG.yaml or {', '.join(missing)}")
        configs = [run_config_from_dict(flags, Path.cwd())]
    for config in configs:
        result = run_pipeline(config=_apply_overrides(config, args))
        print(f"{result.output}: {result.n_poses} poses in {result.n_windows} windows "
              f"({result.n_gated} gated), {result.n_blobs} detections, {result.seconds:.1f} s "
              f"[{result.schedule.n_computed} chunks computed, {result.schedule.n_skipped} resumed, "
              f"{result.schedule.where}]")
    return 0


def _default_local_workers(args: argparse.Namespace) -> bool:
    """Whether the run will use local worker processes with the default worker settings, as far as
    the flags and the config file's ``schedule`` say (read as plain YAML: no config import yet)."""
    if args.scheduler is not None or args.threads or args.workers == 0:
        return False
    if args.config is None:
        return True
    from evproc.yamlsafe import load_yaml

    try:
        data = load_yaml(args.config, ConfigError)
    except ConfigError:
        return False  # reported by the config's own loading
    schedule = data.get("schedule") or {}
    if "format" in data or not isinstance(schedule, dict):  # a manifest: settings per run
        return False
    return not (schedule.get("scheduler") or schedule.get("threads") or schedule.get("n_workers") == 0
                or schedule.get("worker"))


def _merge_flags(path: Path, flags: dict):
    from evproc.config import run_config_from_dict
    from evproc.yamlsafe import load_yaml

    data = load_yaml(path, ConfigError)
    base = path.parent.resolve()
    data.update({k: str(Path.cwd() / v) if k in ("recording", "camera", "marker", "camera_pose", "output")
                 and not Path(v).is_absolute() else v for k, v in flags.items()})
    try:
        return run_config_from_dict(data, base)
    except ConfigError as exc:
        raise ConfigError(f"{path} with the command-line flags: {exc}") from None
