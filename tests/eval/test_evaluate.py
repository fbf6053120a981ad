"""End to end: synthetic flights with NMEA ground truth, clock offset, dataset pooling, CLI and report."""

import base64
import json
import re

import cv2
import numpy as np
import pytest
import yaml

from evproc.cli.main import main
from evproc.errors import EvaluationError
from evproc.eval.dataset import evaluate_dataset
from evproc.eval.report import write_flight_report
from evproc.evaluate import evaluate, guess_gt_format
from flightsim import exact_errors_m, make_flight


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    rng = np.random.default_rng(7)
    base = tmp_path_factory.mktemp("flights")
    return [make_flight(base / "near", rng, duration_s=30, noise_m=0.1),
            make_flight(base / "far", rng, duration_s=50, noise_m=0.6, scale=2.0)]


def _kw(f):
    return dict(poses=f.folder / "poses.parquet", ground_truth=f.folder / "gnss.nmea", gt_format="nmea",
                camera_pose=f.folder / "camera_pose.yaml", visibility=f.folder / "visibility.csv")


def test_nmea_flight_recovers_offset_and_errors(flights):
    f = flights[0]
    r = evaluate(**_kw(f))
    assert abs(r.offset.offset_s - f.offset_s) < 0.01
    assert r.offset.method == "xcorr-range" and r.offset.peak_corr > 0.95
    # The errors against the GNSS log as written, computed independently (pynmea2, pymap3d, np.interp),
    # at the offset found and at the true one: equal to 5e-6 m (UTC seconds near 1.76e9 carry 0.24 us
    # steps, times the UAV's few m/s), so a 1 mm bias fails.
    for res, offset_s in ((r, r.offset.offset_s), (evaluate(**{**_kw(f), "clock_offset": f.offset_s}), f.offset_s)):
        want = exact_errors_m(f, offset_s)
        np.testing.assert_allclose(res.errors_m, want, rtol=0, atol=5e-6)
        assert res.metrics["ate_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(want ** 2)), abs=5e-6)
        assert res.metrics["ate_m"]["mean"] == pytest.approx(want.mean(), abs=5e-6)
    det = r.metrics["detection"]
    assert det["n_visible"] == 600 and det["n_detected"] == len(f.t_us)


def test_no_overlap_is_an_error(flights):
    f = flights[0]
    with pytest.raises(EvaluationError, match="overlap"):
        evaluate(**{**_kw(f), "clock_offset": f.offset_s + 1000.0})


def test_pooled_differs_from_mean_of_rmse(flights, tmp_path):
    d = evaluate_dataset(flights=[{**_kw(f), "name": f.folder.name} for f in flights])
    err = np.concatenate([r.errors_m for r in d.flights])
    assert d.pooled["ate_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-12)
    assert abs(d.pooled["ate_m"]["rmse"] - d.pooled["mean_of_flight_rmse_m"]) > 0.01
    assert [row["name"] for row in d.table] == ["near", "far"]
    assert d.pooled["detection"]["n_visible"] == sum(r.metrics["detection"]["n_visible"] for r in d.flights)


def _check_html(page):
    text = page.read_text()
    imgs = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", text)
    assert len(imgs) >= 4
    for b64 in imgs:
        img = cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
    assert "ATE rmse" in text and "<table>" in text
    return text


def test_cli_evaluate_report_and_json(flights, tmp_path, capsys):
    f = flights[1]
    rc = main(["evaluate", str(f.folder / "poses.parquet"), "--gt", str(f.folder / "gnss.nmea"),
               "--camera-pose", str(f.folder / "camera_pose.yaml"), "--visibility", str(f.folder / "visibility.csv"),
               "--align", "se3", "--report", str(tmp_path / "rep"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["alignment"]["mode"] == "se3" and out["clock_offset"]["method"] == "xcorr-range"
    assert json.loads((tmp_path / "rep" / "metrics.json").read_text())["ate_m"]["n"] == out["ate_m"]["n"]
    _check_html(tmp_path / "rep" / "index.html")
    rc = main(["evaluate", str(f.folder / "poses.parquet"), "--gt", str(f.folder / "gnss.nmea"),
               "--clock-offset", "12.5"])
    assert rc == 2 and "camera_pose" in capsys.readouterr().err


def test_cli_dataset_report(flights, tmp_path, capsys):
    manifest = tmp_path / "dataset.yaml"
    manifest.write_text(yaml.safe_dump({
        "name": "trials", "defaults": {"gt_format": "nmea"},
        "flights": [{"name": f.folder.name, "poses": str(f.folder / "poses.parquet"),
                     "ground_truth": str(f.folder / "gnss.nmea"), "camera_pose": str(f.folder / "camera_pose.yaml")}
                    for f in flights]}))
    assert main(["report", "--manifest", str(manifest), "-o", str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert "POOLED" in out and "near" in out and "far" in out
    text = (tmp_path / "ds" / "index.html").read_text()
    assert "flights/near/index.html" in text
    _check_html(tmp_path / "ds" / "flights" / "far" / "index.html")
    metrics = json.loads((tmp_path / "ds" / "metrics.json").read_text())
    assert metrics["pooled"]["flights"] == ["near", "far"]


def test_tum_ground_truth_and_format_guess(flights, tmp_path):
    f = flights[0]
    assert guess_gt_format(f.folder / "gnss.nmea") == "nmea"
    assert guess_gt_format(f.folder / "gt_camera.tum") == "tum"
    r = evaluate(poses=f.folder / "poses.parquet", ground_truth=f.folder / "gt_camera.tum", gt_format="tum",
                 clock_offset="estimate")
    assert abs(r.offset.offset_s) < 0.02
    page = write_flight_report(r, tmp_path / "tum")
    _check_html(page)


def test_pps_offset_from_the_store(flights, tmp_path, rng):
    from evproc.events import Events, Triggers
    from evproc.store import StoreWriter

    f = flights[0]
    # Rising edges at whole UTC seconds (camera clock us), falling 100 ms later, on channel 0; noise on channel 1.
    utc = np.arange(np.ceil(f.offset_s), f.offset_s + 30)
    rise = np.round((utc - f.offset_s) * 1e6).astype(np.int64)
    t = np.concatenate([rise, rise + 100_000, rise + 3_000])
    ch = np.concatenate([np.zeros(2 * rise.size), np.ones(rise.size)])
    val = np.concatenate([np.ones(rise.size), np.zeros(rise.size), np.ones(rise.size)])
    o = np.argsort(t, kind="stable")
    with StoreWriter.create(tmp_path / "rec.zarr", width=64, height=48, source_name="test", source_format="npy") as w:
        n = 100
        w.append(Events.from_arrays(np.sort(rng.integers(0, 30_000_000, n)), rng.integers(0, 64, n),
                                    rng.integers(0, 48, n), rng.integers(0, 2, n)))
        w.append_triggers(Triggers.from_arrays(t[o], ch[o], val[o]))
        w.finalize()
    from evproc.evaluate import EvalSettings

    r = evaluate(**_kw(f), clock_offset="pps", store=tmp_path / "rec.zarr", settings=EvalSettings(pps_channel=0))
    assert r.offset.method == "pps" and abs(r.offset.offset_s - f.offset_s) < 1e-6
    assert r.offset.n_samples == rise.size
    with pytest.raises(EvaluationError, match="store"):
        evaluate(**_kw(f), clock_offset="pps")


@pytest.mark.parametrize("doc, match", [
    ({"flights": []}, "non-empty"),
    ({"flights": [{"poses": "p", "ground_truth": "g"}]}, "gt_format"),
    ({"flights": [{"poses": "p", "ground_truth": "g", "gt_format": "nmea", "colour": 1}]}, "unknown keys"),
    ({"flights": [{"name": "../x", "poses": "p", "ground_truth": "g", "gt_format": "nmea"}]}, "flight names"),
    ({"flights": [{"name": "a", "poses": "p", "ground_truth": "g", "gt_format": "nmea"}] * 2}, "repeat"),
])
def test_bad_manifests(tmp_path, doc, match):
    from evproc.errors import ConfigError

    path = tmp_path / "dataset.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=match):
        evaluate_dataset(manifest=path)


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["evaluate"]) == 2
    assert "need POSES" in capsys.readouterr().err
    bad = tmp_path / "poses.tum"
    bad.write_text("not a trajectory\n")
    assert main(["evaluate", str(bad), "--gt", str(bad), "--gt-format", "tum"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evproc evaluate: error:" in err


def test_speed_signal_also_finds_the_offset(flights):
    from evproc.evaluate import EvalSettings

    f = flights[1]
    r = evaluate(**_kw(f), settings=EvalSettings(xcorr_signal="speed", speed_span_s=1.0))
    assert r.offset.method == "xcorr-speed"
    assert abs(r.offset.offset_s - f.offset_s) < 0.1
