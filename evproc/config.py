"""Run configuration (one YAML file per run) and dataset manifests, validated up front.

A run config (``format: evproc-run/1``)::

    pipeline: constellation          # ring | constellation | stereo
    recording: flight.zarr           # stereo: recordings: {cam0: a.zarr, cam1: b.zarr}
    camera: camchain.yaml            # Kalibr camchain / OpenCV YAML / OCamCalib
    camera_name: cam0                # which camera of a camchain (default: the first)
    marker: marker.yaml
    output: out/flight
    constellation: {output_hz: 100}  # pipeline parameters (pipelines/settings.py)
    temporal: {kalman: {enabled: true}}
    partition: {chunk_s: 1.0}
    schedule: {n_workers: 2}

Relative paths are resolved against the config file's folder. A key that is not a field gives
a ConfigError naming the key, where it is and the allowed keys; a wrong type or value names the
field and what it expects. Every default lives in the dataclasses below (and those they hold).

A manifest (``format: evproc-manifest/1``) runs many recordings: ``defaults`` (any run keys) and
``runs`` (a list of run mappings, each overriding the defaults; ``output`` relative to ``output_root``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from evproc.cluster.partition import PartitionSettings
from evproc.cluster.schedule import ScheduleSettings
from evproc.errors import ConfigError
from evproc.pipelines.batch import BatchEstimatorSettings
from evproc.pipelines.settings import ConstellationSettings, RingSettings, StereoSettings
from evproc.pipelines.temporal import TemporalSettings
from evproc.yamlsafe import load_yaml

RUN_FORMAT = "evproc-run/1"
MANIFEST_FORMAT = "evproc-manifest/1"
PipelineName = Literal["ring", "constellation", "stereo"]


@dataclass(frozen=True)
class OutputSettings:
    """Which run outputs are written besides poses.parquet and run.json."""

    tum: bool = True
    """Write poses.tum (evo-compatible)."""
    detections: bool = True
    """Write detections.zarr (per-window blobs)."""
    keep_chunks: bool = False
    """Keep OUT/chunks/ after a successful run (it is needed only to resume)."""


@dataclass(frozen=True)
class RunConfig:
    """One run: inputs, pipeline and its parameters, scheduling and outputs."""

    output: Path
    """Output folder."""
    camera: Path
    """Camera calibration file (Kalibr camchain, OpenCV YAML or OCamCalib)."""
    pipeline: PipelineName = "constellation"
    """Which localization pipeline runs."""
    recording: Path | None = None
    """Event store (.zarr) of a monocular run."""
    recordings: dict[str, Path] | None = None
    """Stereo: camera name -> event store."""
    camera_name: str | None = None
    """Camera of a camchain to use (monocular); None: the first."""
    marker: Path | None = None
    """marker.yaml (required by ring and constellation)."""
    camera_pose: Path | None = None
    """camera_pose.yaml (evproc-camera-pose/1): gravity in the camera frame, the ring's level prior."""
    t_start_s: float | None = None
    """Process from this sensor time, s; None: the start of the recording."""
    t_end_s: float | None = None
    """Process up to this sensor time, s; None: the end of the recording."""
    overwrite: bool = False
    """Replace existing run outputs and start from an empty OUT/chunks/ (no chunk is resumed)."""
    ring: RingSettings = field(default_factory=RingSettings)
    """Ring pipeline parameters."""
    constellation: ConstellationSettings = field(default_factory=ConstellationSettings)
    """Constellation pipeline parameters."""
    stereo: StereoSettings = field(default_factory=StereoSettings)
    """Stereo pipeline parameters."""
    temporal: TemporalSettings = field(default_factory=TemporalSettings)
    """Gating and smoothing (estimator 'window')."""
    estimator: Literal["window", "batch"] | None = None
    """Poses: each window on its own (window: P3P/PnP, then ``temporal``) or all windows at once
    (batch, constellation only: robust batch estimation with a motion prior, a pose also in 2-, 1-
    and 0-LED windows). None: batch for the constellation pipeline, window for ring and stereo
    (resolved when the config is built, so run.json records the estimator that ran)."""
    batch: BatchEstimatorSettings = field(default_factory=BatchEstimatorSettings)
    """Batch estimator parameters."""
    partition: PartitionSettings = field(default_factory=PartitionSettings)
    """Chunking."""
    schedule: ScheduleSettings = field(default_factory=ScheduleSettings)
    """Where tasks run."""
    outputs: OutputSettings = field(default_factory=OutputSettings)
    """Optional outputs."""

    def __post_init__(self) -> None:
        if self.pipeline == "stereo":
            if not self.recordings or len(self.recordings) < 2:
                raise ConfigError("config: pipeline 'stereo' needs 'recordings' with two or more cameras")
        elif self.recording is None:
            raise ConfigError(f"config: pipeline {self.pipeline!r} needs 'recording'")
        if self.pipeline in ("ring", "constellation") and self.marker is None:
            raise ConfigError(f"config: pipeline {self.pipeline!r} needs 'marker'")
        if self.estimator is None:  # frozen: the per-pipeline default is resolved once, here
            object.__setattr__(self, "estimator", "batch" if self.pipeline == "constellation" else "window")
        if self.estimator == "batch" and self.pipeline != "constellation":
            raise ConfigError(f"config: estimator 'batch' needs pipeline 'constellation', not {self.pipeline!r}")
        if self.t_start_s is not None and self.t_end_s is not None and self.t_end_s <= self.t_start_s:
            raise ConfigError(f"config: t_end_s {self.t_end_s} must be after t_start_s {self.t_start_s}")


def _allowed(cls) -> str:
    return ", ".join(f.name for f in dataclasses.fields(cls))


def _convert(value: Any, tp: Any, where: str, base: Path) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert (paths, nested dataclasses)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _convert(value, option, where, base)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"config: {where} is {value!r}; allowed values: {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where, base)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"config: {where} must be a list of {len(args)} values, got {value!r}")
        return tuple(_convert(v, a, f"{where}[{i}]", base) for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict:
        if not isinstance(value, dict) or not value:
            raise ConfigError(f"config: {where} must be a non-empty mapping, got {value!r}")
        return {str(k): _convert(v, args[1], f"{where}.{k}", base) for k, v in value.items()}
    if tp is Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"config: {where} must be a path string, got {value!r}")
        path = Path(value).expanduser()
        return path if path.is_absolute() else (base / path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config: {where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config: {where} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config: {where} must be a number, got {value!r}")
        if not math.isfinite(value):  # YAML .inf/.nan: no setting takes inf to mean "unbounded"
            raise ConfigError(f"config: {where} must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config: {where} must be a string, got {value!r}")
        return value
    raise ConfigError(f"config: {where} has an unsupported type {tp!r}")


def from_mapping(cls, data: Any, where: str = "config", base: Path = Path(".")):
    """Build the frozen dataclass ``cls`` from a mapping, validating keys, types and values."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: {where} must be a mapping with keys {_allowed(cls)}, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ConfigError(f"config: unknown key {key!r} in {where}; allowed keys: {_allowed(cls)}")
    kwargs = {k: _convert(v, hints[k], f"{where}.{k}" if where != "config" else k, base) for k, v in data.items()}
    missing = [f.name for f in dataclasses.fields(cls)
               if f.name not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"config: {where} is missing required key(s): {', '.join(missing)}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        msg = str(exc)  # a settings class may already name its section ("schedule: ...")
        raise ConfigError(f"config: {msg}" if msg.startswith(f"{where}: ") else f"config: {where}: {msg}") from exc


def run_config_from_dict(data: dict, base: Path) -> RunConfig:
    """A RunConfig from a parsed mapping; ``format`` is optional, relative paths join ``base``."""
    data = dict(data)
    fmt = data.pop("format", RUN_FORMAT)
    if fmt != RUN_FORMAT:
        raise ConfigError(f"config: format is {fmt!r}, expected {RUN_FORMAT!r}")
    return from_mapping(RunConfig, data, "config", base)


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a run config YAML file."""
    path = Path(path)
    try:
        return run_config_from_dict(load_yaml(path, ConfigError), path.parent.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_manifest(path: str | Path) -> list[RunConfig]:
    """Read a dataset manifest: one RunConfig per entry of ``runs`` (defaults merged in)."""
    path = Path(path)
    base = path.parent.resolve()
    data = load_yaml(path, ConfigError)
    allowed = {"format", "defaults", "output_root", "runs"}
    for key in data:
        if key not in allowed:
            raise ConfigError(f"{path}: unknown key {key!r} in manifest; allowed keys: {', '.join(sorted(allowed))}")
    if data.get("format") != MANIFEST_FORMAT:
        raise ConfigError(f"{path}: format is {data.get('format')!r}, expected {MANIFEST_FORMAT!r}")
    runs = data.get("runs")
    if not isinstance(runs, list) or not runs:
        raise ConfigError(f"{path}: 'runs' must be a non-empty list of run mappings")
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise ConfigError(f"{path}: 'defaults' must be a mapping")
    root = data.get("output_root")
    configs = []
    for i, run in enumerate(runs):
        if not isinstance(run, dict):
            raise ConfigError(f"{path}: runs[{i}] must be a mapping")
        merged = _deep_merge(defaults, run)
        if root is not None and isinstance(merged.get("output"), str):
            merged["output"] = str(Path(root) / merged["output"])
        try:
            config = run_config_from_dict(merged, base)
        except ConfigError as exc:
            raise ConfigError(f"{path}: runs[{i}]: {exc}") from None
        if root is not None:
            root_dir = (base / root).resolve()
            if not config.output.resolve().is_relative_to(root_dir):
                raise ConfigError(f"{path}: runs[{i}]: output {merged.get('output')!r} escapes output_root {root!r}")
        configs.append(config)
    outputs = [c.output.resolve() for c in configs]
    if len(set(outputs)) != len(outputs):
        raise ConfigError(f"{path}: two runs write to the same output folder")
    return configs


def is_manifest(path: str | Path) -> bool:
    """Whether a YAML file is a manifest (by its ``format`` key)."""
    return load_yaml(path, ConfigError).get("format") == MANIFEST_FORMAT


def config_to_dict(config: Any) -> Any:
    """A JSON/YAML-ready mapping of a config (paths as strings), for run.json."""
    if dataclasses.is_dataclass(config):
        return {f.name: config_to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, dict):
        return {str(k): config_to_dict(v) for k, v in config.items()}
    if isinstance(config, Path):
        return str(config)
    return config
