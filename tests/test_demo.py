"""Smoke test (evo's ape_rpe_smoke_test pattern): the README's main command, end to end, through the
real console entry point, on a short flight."""

import json
import subprocess
import sys

import numpy as np


def test_demo_runs_end_to_end(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "evproc.cli.main", "demo", "-o", str(out), "--duration", "1.5", "--workers", "0",
         "--no-progress"],
        capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ATE rmse" in proc.stdout and "clock offset" in proc.stdout
    # The constellation default is the batch estimator: a pose in the windows with 2 LEDs too.
    assert "coverage" in proc.stdout and "(batch estimator)" in proc.stdout
    for name in ("flight/recording.raw", "flight.zarr/zarr.json", "run/poses.parquet", "run/poses.tum",
                 "report/index.html", "report/metrics.json"):
        assert (out / name).exists(), name
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    text = json.dumps(metrics)
    assert "NaN" not in text and "Infinity" not in text  # strict JSON
    # The simulated GNSS has a few cm of noise: a working pipeline lands well inside 0.2 m.
    ate = metrics["ate_m"]["rmse"]
    assert np.isfinite(ate) and ate < 0.2, ate
    # Running it again into the same folder is refused without --overwrite (nothing half-written).
    again = subprocess.run([sys.executable, "-m", "evproc.cli.main", "demo", "-o", str(out), "--no-progress"],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and len(again.stderr.strip().splitlines()) == 1
