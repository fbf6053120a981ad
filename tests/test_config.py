"""Run config and manifest validation: defaults, unknown keys, types, literals, paths."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from evproc.config import RunConfig, config_to_dict, load_manifest, load_run_config
from evproc.errors import ConfigError
from evproc.pipelines.settings import ConstellationSettings


def _write(tmp_path, data, name="run.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


BASE = {"recording": "rec.zarr", "camera": "camchain.yaml", "marker": "marker.yaml", "output": "out"}


def test_minimal_config_fills_every_default_and_resolves_paths(tmp_path):
    cfg = load_run_config(_write(tmp_path, BASE))
    assert cfg.pipeline == "constellation" and cfg.constellation == ConstellationSettings()
    assert cfg.recording == tmp_path.resolve() / "rec.zarr" and cfg.output == tmp_path.resolve() / "out"
    # Every dataclass field is present in the dump: defaults live in the dataclasses only.
    dumped = config_to_dict(cfg)
    assert set(dumped) == {f.name for f in dataclasses.fields(RunConfig)}
    assert dumped["temporal"]["alpha"]["alpha"] == 0.09


def test_estimator_default_resolves_per_pipeline(tmp_path):
    # Batch where it exists (constellation), window for the others; run.json records the resolved one.
    assert load_run_config(_write(tmp_path, BASE)).estimator == "batch"
    assert load_run_config(_write(tmp_path, {**BASE, "pipeline": "ring"})).estimator == "window"
    cfg = load_run_config(_write(tmp_path, {**BASE, "estimator": "window"}))
    assert cfg.estimator == "window" and config_to_dict(cfg)["estimator"] == "window"
    cv = load_run_config(_write(tmp_path, {**BASE, "batch": {"solver": {"motion": "constant_velocity"}}}))
    assert cv.batch.psds == (cv.batch.accel_psd, cv.batch.angular_accel_psd)


def test_nested_overrides(tmp_path):
    cfg = load_run_config(_write(tmp_path, {**BASE, "pipeline": "ring", "ring": {"output_hz": 200, "method": "papers"},
                                            "temporal": {"kalman": {"enabled": True}},
                                            "schedule": {"n_workers": 0, "worker": {"threads": 2}}}))
    assert cfg.ring.output_hz == 200.0 and cfg.ring.method == "papers"
    assert cfg.temporal.kalman.enabled and cfg.schedule.worker.threads == 2
    tilted = load_run_config(_write(tmp_path, {**BASE, "ring": {"prior_normal_cam": [0, -1, 0.3]}}))
    assert tilted.ring.prior_normal_cam == (0.0, -1.0, 0.3)


@pytest.mark.parametrize("data, words", [
    ({**BASE, "pipline": "ring"}, ["unknown key 'pipline'", "allowed keys", "pipeline"]),
    ({**BASE, "ring": {"output_hz": 10, "windw": 3}}, ["unknown key 'windw' in ring", "window_frames"]),
    ({**BASE, "pipeline": "kalman"}, ["pipeline is 'kalman'", "'ring', 'constellation', 'stereo'"]),
    ({**BASE, "ring": {"method": "ellipse"}}, ["ring.method", "'conic', 'papers'"]),
    ({**BASE, "constellation": {"window_us": 2.5}}, ["constellation.window_us must be an integer"]),
    ({**BASE, "overwrite": "yes"}, ["overwrite must be true or false"]),
    ({**BASE, "temporal": {"gate": {"max_jump_m": "far"}}}, ["temporal.gate.max_jump_m must be a number"]),
    ({k: v for k, v in BASE.items() if k != "camera"}, ["missing required key", "camera"]),
    ({k: v for k, v in BASE.items() if k != "marker"}, ["needs 'marker'"]),
    ({**BASE, "pipeline": "stereo"}, ["needs 'recordings'"]),
    ({**BASE, "format": "evproc-run/9"}, ["format"]),
    ({**BASE, "ring": {"prior_normal_cam": [0, 1]}}, ["ring.prior_normal_cam must be a list of 3 values"]),
    ({**BASE, "ring": {"prior_normal_cam": [0, "up", 1]}}, ["ring.prior_normal_cam[1] must be a number"]),
    ({**BASE, "estimator": "kalman"}, ["estimator is 'kalman'", "'window', 'batch'"]),
    ({**BASE, "pipeline": "ring", "estimator": "batch"}, ["estimator 'batch' needs pipeline 'constellation'"]),
    ({**BASE, "batch": {"solver": {"motion": "jerk"}}},
     ["batch.solver.motion is 'jerk'", "'constant_acceleration', 'constant_velocity'"]),
    ({**BASE, "batch": {"jerk_psd": 0}}, ["batch: jerk_psd must be > 0"]),
])
def test_bad_configs_name_the_key(tmp_path, data, words):
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    for w in words:
        assert w in msg


def test_not_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_run_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_run_config(tmp_path / "nope.yaml")


def test_manifest_merges_defaults_per_run(tmp_path):
    data = {"format": "evproc-manifest/1", "output_root": "results",
            "defaults": {"camera": "cam.yaml", "marker": "marker.yaml", "constellation": {"output_hz": 100}},
            "runs": [{"recording": "a.zarr", "output": "a"},
                     {"recording": "b.zarr", "output": "b", "constellation": {"window_us": 10_000}}]}
    a, b = load_manifest(_write(tmp_path, data, "m.yaml"))
    assert a.output == tmp_path.resolve() / "results" / "a" and a.constellation.output_hz == 100
    assert b.constellation.output_hz == 100 and b.constellation.window_us == 10_000


def test_manifest_errors_name_the_run(tmp_path):
    data = {"format": "evproc-manifest/1", "defaults": {"camera": "c.yaml", "marker": "m.yaml"},
            "runs": [{"recording": "a.zarr", "output": "a"}, {"recording": "b.zarr", "output": "b", "speed": 1}]}
    with pytest.raises(ConfigError, match=r"runs\[1\].*unknown key 'speed'"):
        load_manifest(_write(tmp_path, data, "m.yaml"))
    data["runs"][1] = {"recording": "b.zarr", "output": "a"}
    with pytest.raises(ConfigError, match="same output folder"):
        load_manifest(_write(tmp_path, data, "m.yaml"))


def test_a_settings_error_names_its_section_once(tmp_path):
    path = _write(tmp_path, {**BASE, "schedule": {"scheduler": "foo"}})
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    msg = str(err.value)
    assert "config: schedule: scheduler address 'foo' has no scheme" in msg and "schedule: schedule:" not in msg
