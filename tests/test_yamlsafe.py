"""evproc.yamlsafe.load_yaml and every loader built on it: one-line errors naming the file."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from evproc.errors import CalibrationError, ConfigError, EvprocError, GroundTruthError
from evproc.yamlsafe import load_yaml


def _loaders():
    from evproc import calib, config
    from evproc.calib.opencv_yaml import parse
    from evproc.eval.dataset import read_manifest
    from evproc.gt.geodesy import load_camera_pose
    from evproc.sim.marker import load_marker

    return {
        "calib.load_camchain": (calib.load_camchain, CalibrationError),
        "calib.opencv_yaml.parse": (parse, CalibrationError),
        "sim.marker.load_marker": (load_marker, ConfigError),
        "config.load_run_config": (config.load_run_config, ConfigError),
        "config.load_manifest": (config.load_manifest, ConfigError),
        "gt.geodesy.load_camera_pose": (load_camera_pose, GroundTruthError),
        "eval.dataset.read_manifest": (read_manifest, ConfigError),
    }


CASES = {
    "missing": (None, "not found"),
    "directory": ("<dir>", "cannot read"),
    "bad yaml": ("a: [1, 2\n", "not valid .*YAML .*line 2, column 1"),
    "binary": (b"\xff\xfe\x00a: 1", "cannot read"),
    "python tag": ("a: !!python/object/apply:os.getcwd []\n", "not valid .*YAML .*python/object/apply"),
    "a list": ("- 1\n- 2\n", "mapping"),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", sorted(_loaders()))
def test_every_loader_fails_with_its_error_in_one_line_naming_the_file(tmp_path, name, case):
    content, needle = CASES[case]
    path = tmp_path / "in.yaml"
    if content == "<dir>":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    loader, error = _loaders()[name]
    with pytest.raises(error, match=needle) as info:
        loader(path)
    msg = str(info.value)
    assert str(path) in msg and len(msg.splitlines()) == 1, msg


def test_load_yaml_reads_what_safe_load_reads(tmp_path, rng):
    doc = {f"k{i}": [float(v) for v in rng.normal(size=3)] for i in range(5)}
    doc["nested"] = {"s": "text", "n": int(rng.integers(1 << 40)), "none": None, "flag": True}
    path = tmp_path / "doc.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert load_yaml(path, ConfigError) == yaml.safe_load(path.read_text()) == doc
    path.write_text("7\n")
    assert load_yaml(path, ConfigError, mapping=False) == 7
    with pytest.raises(ConfigError, match="doc.yaml: not a YAML mapping"):
        load_yaml(path, ConfigError)


def test_constructors_and_prepare_extend_only_a_safe_loader(tmp_path, rng):
    m = rng.normal(size=(2, 3))
    path = tmp_path / "m.yaml"
    path.write_text("%HEADER\nm: !pair {a: 1, b: 2}\nraw: " + yaml.safe_dump(m.tolist(), default_flow_style=True))

    def pair(loader, node):
        d = loader.construct_mapping(node)
        return (d["a"], d["b"])

    doc = load_yaml(path, CalibrationError, constructors={"!pair": pair},
                    prepare=lambda text: text.removeprefix("%HEADER\n"))
    assert doc["m"] == (1, 2)
    np.testing.assert_array_equal(np.array(doc["raw"]), m)
    # The extra tag lives on a subclass: plain loads still refuse it.
    with pytest.raises(CalibrationError, match="m.yaml: not valid YAML"):
        load_yaml(path, CalibrationError, prepare=lambda text: text.removeprefix("%HEADER\n"))
    assert issubclass(CalibrationError, EvprocError)


def test_run_flags_merge_over_the_config_file(tmp_path, monkeypatch):
    from evproc.cli.run_parser import _merge_flags

    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "sub" / "run.yaml"
    cfg.parent.mkdir()
    cfg.write_text("recording: r.zarr\ncamera: c.yaml\nmarker: m.yaml\noutput: o\n")
    config = _merge_flags(cfg, {"output": "o2"})
    assert config.output == tmp_path / "o2" and config.recording == cfg.parent.resolve() / "r.zarr"


def test_run_flag_supplies_a_key_the_config_file_lacks(tmp_path, monkeypatch):
    # The file alone is incomplete (no recording); only the merged config may be validated.
    import evproc.run
    from evproc.cli.main import main

    seen = []

    def fake_run(config):
        seen.append(config)
        raise SystemExit(0)

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(evproc.run, "run", fake_run)
    (tmp_path / "run.yaml").write_text("camera: c.yaml\nmarker: m.yaml\noutput: o\n")
    with pytest.raises(SystemExit):
        main(["run", "run.yaml", "--recording", "r.zarr"])
    assert [c.recording for c in seen] == [tmp_path / "r.zarr"]
    # Without the flag the same file is refused, naming the file and the missing key.
    assert main(["run", "run.yaml"]) != 0
