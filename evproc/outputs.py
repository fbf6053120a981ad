"""Run outputs: poses.parquet, poses.tum, detections.zarr, run.json (docs/outputs.md).

Written deterministically: rows sorted by time (and blob position), fixed float formatting in
text files, no timestamps, hostnames or absolute temporary paths inside data files, so equal
inputs give byte-identical files whatever the chunking or number of workers. Every file is
written to a temporary sibling and renamed into place: files through the one
``atomic_write_bytes`` (fsynced, shared with the chunk tables), the zarr directory here.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr

from evproc.errors import OutputError
from evproc.fileio import atomic_write_bytes
from evproc.gt.tum import format_tum

POSES_PARQUET = "poses.parquet"
POSES_TUM = "poses.tum"
DETECTIONS_ZARR = "detections.zarr"
RUN_JSON = "run.json"
PARQUET_COLUMNS = ("t_us", "window_t0_us", "window_t1_us", "x_m", "y_m", "z_m", "distance_m", "qx", "qy",
                   "qz", "qw", "roll_rad", "pitch_rad", "n_leds", "leds_used", "residual_px", "flags")
"""poses.parquet columns in contract order."""
SIGMA_COLUMNS = ("sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_distance_m")
"""poses.parquet's 1-sigma position uncertainty columns, after the contract ones (NaN if not estimated)."""
DETECTIONS_FORMAT = "evproc-detections/1"


def check_output_dir(out: Path, *, overwrite: bool) -> None:
    """Create ``out``; refuse existing final outputs unless ``overwrite`` (OutputError), and a folder
    that is, or lies inside, a zarr store (an event store's ``NAME.zarr``)."""
    for folder in (out.absolute(), *out.absolute().parents):
        if (folder / "zarr.json").is_file():
            raise OutputError(f"output: {out} is {'' if folder == out.absolute() else 'inside '}the zarr store "
                              f"{folder}; choose an output folder outside it")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"output: cannot create {out}: {exc.strerror or exc}") from exc
    if not os.access(out, os.W_OK):
        raise OutputError(f"output: {out} is not writable")
    existing = [n for n in (POSES_PARQUET, POSES_TUM, DETECTIONS_ZARR, RUN_JSON) if (out / n).exists()]
    if existing and not overwrite:
        raise OutputError(f"output: {out} already holds {', '.join(existing)}; pass overwrite to replace")


def write_poses_parquet(path: Path, poses: dict[str, np.ndarray]) -> None:
    """poses.parquet with the contract columns and dtypes (sorted by t_us by the caller)."""
    n = len(poses["t_us"])
    columns = {name: poses[name] for name in PARQUET_COLUMNS}
    columns.update({name: poses.get(name, np.full(n, np.nan)) for name in SIGMA_COLUMNS})
    table = pa.table({name: pa.array(np.asarray(v)) for name, v in columns.items()})
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf, compression="zstd", write_statistics=True, store_schema=False)
    atomic_write_bytes(path, buf.getvalue().to_pybytes())


def tum_lines(poses: dict[str, np.ndarray]) -> str:
    """TUM text ``t_s x y z qx qy qz qw`` of the rows with a position, times exact from ``t_us``;
    identity quaternion where the attitude is unknown."""
    q = np.stack([poses[k] for k in ("qx", "qy", "qz", "qw")], axis=1)
    q[~np.all(np.isfinite(q), axis=1)] = [0.0, 0.0, 0.0, 1.0]
    rows = np.flatnonzero(np.isfinite(poses["x_m"]))
    xyz = np.stack([poses[k] for k in ("x_m", "y_m", "z_m")], axis=1)
    return format_tum(np.asarray(poses["t_us"], np.int64)[rows], xyz[rows], q[rows])


def write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_detections_zarr(path: Path, blobs: dict[str, np.ndarray], *, window_us: int, step_us: int,
                          pipeline: str) -> None:
    """detections.zarr: one 1-D array per blob column, rows sorted by (t_us, cam, y_px, x_px)."""
    tmp = path.with_name(f".tmp-{path.name}-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    group = zarr.open_group(str(tmp), mode="w", zarr_format=3)
    n = len(next(iter(blobs.values()))) if blobs else 0
    for name, values in blobs.items():
        arr = group.create_array(name, shape=(n,), dtype=values.dtype, chunks=(max(min(n, 1 << 20), 1),),
                                 fill_value=0)
        if n:
            arr[:] = values
    group.attrs.update({"format": DETECTIONS_FORMAT, "pipeline": pipeline, "window_us": int(window_us),
                        "step_us": int(step_us), "n_blobs": int(n)})
    if path.is_dir():
        shutil.rmtree(path)
    os.replace(tmp, path)


def write_run_json(path: Path, summary: dict) -> None:
    write_text(path, json.dumps(summary, indent=1, sort_keys=True, allow_nan=False) + "\n")
