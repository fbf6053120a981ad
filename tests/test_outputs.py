"""Run output writers: contract columns/dtypes, TUM formatting, zarr detections, refusal to overwrite."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from evproc import outputs
from evproc.errors import OutputError
from evproc.pipelines.windows import BLOB_COLUMNS, POSE_COLUMNS, build_table, empty_pose_row, split_table


def _poses(rng, n):
    rows = []
    for k in range(n):
        row = empty_pose_row(k * 20_000 - 40_000, 20_000)
        row.update(x_m=rng.normal(), y_m=rng.normal(), z_m=rng.uniform(1, 9), valid=True, n_leds=3,
                   leds_used="0,1,3", residual_px=0.5, flags=4 if k == 1 else 0)
        if k % 2:
            row.update(qx=0.0, qy=0.6, qz=0.0, qw=0.8)
        rows.append(row)
    poses, _ = split_table(build_table(rows, []))
    poses.pop("valid")
    return poses


def test_parquet_has_contract_columns_and_dtypes(rng, tmp_path):
    poses = _poses(rng, 4)
    outputs.write_poses_parquet(tmp_path / "p.parquet", poses)
    table = pq.read_table(tmp_path / "p.parquet")
    assert table.column_names == list(outputs.PARQUET_COLUMNS) + list(outputs.SIGMA_COLUMNS)
    # The window estimator has no uncertainty: the sigma columns are there, NaN.
    assert all(np.isnan(table.column(c).to_numpy()).all() for c in outputs.SIGMA_COLUMNS)
    types = {f.name: str(f.type) for f in table.schema}
    assert types["t_us"] == "int64" and types["n_leds"] == "int16" and types["flags"] == "uint32"
    assert types["leds_used"] == "string" and types["qw"] == "double"
    assert table.column("leds_used").to_pylist() == ["0,1,3"] * 4
    assert set(POSE_COLUMNS) - {"valid"} == set(outputs.PARQUET_COLUMNS)


def test_tum_lines_exact_times_and_identity_quaternion(rng):
    poses = _poses(rng, 3)
    lines = outputs.tum_lines(poses).splitlines()
    assert [ln.split()[0] for ln in lines] == ["-0.030000", "-0.010000", "0.010000"]
    assert lines[0].split()[4:] == ["0.000000000", "0.000000000", "0.000000000", "1.000000000"]
    assert lines[1].split()[4:] == ["0.000000000", "0.600000000", "0.000000000", "0.800000000"]
    np.testing.assert_allclose([float(ln.split()[1]) for ln in lines], poses["x_m"], atol=1e-9)


def test_detections_zarr_reads_with_plain_zarr(rng, tmp_path):
    rows = [dict(t_us=10_000, window=0, cam=0, x_px=rng.uniform(0, 640), y_px=rng.uniform(0, 480), area_px=5,
                 n_events=40, freq_hz=1000.0, snr=12.0, led_id=k - 1) for k in range(3)]
    _, blobs = split_table(build_table([], rows))
    outputs.write_detections_zarr(tmp_path / "d.zarr", blobs, window_us=20_000, step_us=20_000, pipeline="x")
    g = zarr.open_group(str(tmp_path / "d.zarr"), mode="r")
    assert set(g.array_keys()) == set(BLOB_COLUMNS) and g.attrs["n_blobs"] == 3
    np.testing.assert_array_equal(g["led_id"][:], [-1, 0, 1])
    outputs.write_detections_zarr(tmp_path / "e.zarr", {k: v[:0] for k, v in blobs.items()}, window_us=1,
                                  step_us=1, pipeline="x")
    assert zarr.open_group(str(tmp_path / "e.zarr"), mode="r")["x_px"].shape == (0,)


def test_existing_outputs_are_refused_without_overwrite(tmp_path):
    outputs.check_output_dir(tmp_path / "o", overwrite=False)
    (tmp_path / "o" / "poses.tum").write_text("")
    with pytest.raises(OutputError, match="already holds poses.tum"):
        outputs.check_output_dir(tmp_path / "o", overwrite=False)
    outputs.check_output_dir(tmp_path / "o", overwrite=True)
