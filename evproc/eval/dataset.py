"""Many flights in one evaluation: a per-flight table and statistics POOLED over all poses.

Pooling concatenates every flight's matched errors before computing RMSE etc.; it is not the
average of per-flight RMSEs (a long flight weighs more than a short one, as it should).
A manifest is YAML::

    format: evproc-dataset/1
    name: sea-trials
    defaults: {gt_format: nmea, align: none, clock_offset: estimate}
    flights:
      - {name: f1, poses: f1/poses.parquet, ground_truth: f1/gnss.nmea,
         camera_pose: f1/camera_pose.yaml, visibility: f1/visibility.csv}

Relative paths are relative to the manifest's folder; ``gt_format`` defaults to the format found
in the file's content, and ``date`` (YYYY-MM-DD) dates an NMEA log without RMC/ZDA sentences.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evproc.errors import ConfigError, GroundTruthError
from evproc.eval import stats as st
from evproc.evaluate import EvalResult, EvalSettings, evaluate
from evproc.gt.detect import guess_gt_format
from evproc.yamlsafe import load_yaml

MANIFEST_FORMAT = "evproc-dataset/1"
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
_PATH_KEYS = ("poses", "ground_truth", "camera_pose", "visibility", "store", "observer")
_KEYS = (*_PATH_KEYS, "name", "gt_format", "align", "clock_offset", "gt_topic", "camera", "observer_format",
         "observer_topic", "date")


@dataclass(frozen=True)
class DatasetResult:
    """Per-flight results, the per-flight table and the pooled metrics."""

    name: str
    """Dataset name."""
    flights: list[EvalResult]
    """One result per flight, manifest order."""
    table: list[dict]
    """One row per flight: name, n, ATE RMSE/mean/median/max, range MAE, relative range %, detection."""
    pooled: dict
    """Statistics over all flights' poses together."""

    def to_dict(self) -> dict:
        return {"name": self.name, "table": self.table, "pooled": self.pooled,
                "flights": [f.metrics for f in self.flights]}


def read_manifest(path: str | Path) -> tuple[str, list[dict]]:
    """Dataset name and flight keyword dicts for :func:`evaluate` (paths resolved)."""
    path = Path(path)
    doc = load_yaml(path, ConfigError)
    if not isinstance(doc.get("flights"), list) or not doc["flights"]:
        raise ConfigError(f"{path}: needs a non-empty 'flights' list")
    if doc.get("format", MANIFEST_FORMAT) != MANIFEST_FORMAT:
        raise ConfigError(f"{path}: format {doc.get('format')!r} is not {MANIFEST_FORMAT!r}")
    defaults = doc.get("defaults") or {}
    flights = []
    for k, entry in enumerate(doc["flights"]):
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}: flights[{k}] is not a mapping")
        spec = {**defaults, **entry}
        unknown = sorted(set(spec) - set(_KEYS))
        if unknown:
            raise ConfigError(f"{path}: flights[{k}] has unknown keys {unknown}")
        for key in ("poses", "ground_truth"):
            if key not in spec:
                raise ConfigError(f"{path}: flights[{k}] lacks {key!r}")
        for key in _PATH_KEYS:
            if spec.get(key) is not None:
                spec[key] = (path.parent / spec[key]).resolve()
        if spec.get("gt_format") is None:
            try:
                spec["gt_format"] = guess_gt_format(spec["ground_truth"])
            except GroundTruthError as exc:
                raise ConfigError(f"{path}: flights[{k}] has no 'gt_format' and {exc}") from None
        spec.setdefault("name", f"flight{k}")
        flights.append(spec)
    names = [f["name"] for f in flights]
    bad = [n for n in names if not isinstance(n, str) or not _NAME.fullmatch(n)]
    if bad:
        raise ConfigError(f"{path}: flight names {bad} must be letters, digits, '.', '_' or '-' (used as folders)")
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: flight names repeat: {names}")
    return str(doc.get("name", path.stem)), flights


def pooled_metrics(results: list[EvalResult], settings: EvalSettings) -> dict:
    """Statistics over the concatenation of every flight's matched poses."""
    err = np.concatenate([r.errors_m for r in results])
    est = np.concatenate([r.est for r in results])
    gt = np.concatenate([r.gt for r in results])
    ranges = np.concatenate([r.ranges_m for r in results])
    s = settings.stats
    out = {
        "flights": [r.name for r in results],
        "ate_m": st.error_stats(err),
        "percentiles_m": st.percentiles(err, s.percentiles),
        "axis_relative_pct": _pooled_axis(results, s),
        "range": st.range_stats(est, gt),
        "error_vs_range": st.error_vs_range(err, ranges, bin_m=s.range_bin_m, min_count=s.min_bin_count),
        "mean_of_flight_rmse_m": float(np.mean([r.metrics["ate_m"]["rmse"] for r in results])),
    }
    det = [r.metrics["detection"] for r in results if "detection" in r.metrics]
    if det:
        n_vis = sum(d["n_visible"] for d in det)
        n_det = sum(d["n_detected"] for d in det)
        out["detection"] = {"rate": n_det / n_vis if n_vis else float("nan"), "n_visible": n_vis, "n_detected": n_det}
    return out


def _pooled_axis(results: list[EvalResult], s: st.StatsSettings) -> dict | None:
    """Per-axis relative errors over the flights with full positions (range-only flights have none)."""
    full = [r for r in results if r.metrics.get("mode") != "range-only"]
    if not full:
        return None
    return st.relative_axis_errors_pct(np.concatenate([r.est for r in full]), np.concatenate([r.gt for r in full]),
                                       min_abs_m=s.min_axis_abs_m)


def flight_row(r: EvalResult) -> dict:
    m = r.metrics
    return {"name": r.name, "n": m["ate_m"]["n"], "ate_rmse_m": m["ate_m"]["rmse"], "ate_mean_m": m["ate_m"]["mean"],
            "ate_median_m": m["ate_m"]["median"], "ate_max_m": m["ate_m"]["max"], "range_mae_m": m["range"]["mae_m"],
            "range_relative_pct": m["range"]["relative_mean_pct"],
            "detection_rate": m.get("detection", {}).get("rate", float("nan")),
            "clock_offset_s": m["clock_offset"]["offset_s"], "clock_method": m["clock_offset"]["method"],
            "clock_sigma_s": m["clock_offset"].get("sigma_s", float("nan"))}


def evaluate_dataset(*, manifest: str | Path | None = None, flights: list[dict] | None = None,
                     name: str = "dataset", settings: EvalSettings | None = None) -> DatasetResult:
    """Evaluate every flight (from a manifest or keyword dicts for :func:`evaluate`) and pool them."""
    settings = settings or EvalSettings()
    if (manifest is None) == (flights is None):
        raise ConfigError("evaluate_dataset: give exactly one of manifest or flights")
    if manifest is not None:
        name, flights = read_manifest(manifest)
    if not flights:
        raise ConfigError("evaluate_dataset: no flights")
    results = [evaluate(**spec, settings=settings) for spec in flights]
    return DatasetResult(name, results, [flight_row(r) for r in results], pooled_metrics(results, settings))
