"""Hostile configuration and calibration files: no code execution, no pickle, no path escapes, loopback dask.

Every public YAML loader gets a document whose tag would run ``os.system`` under an unsafe loader;
the loader must refuse it with its own EvprocError and the command must not have run. A source
scan backs this up for code paths no loader test reaches.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import evproc
from evproc.errors import EvprocError

REPO = Path(evproc.__file__).resolve().parent.parent
SOURCE_DIRS = ("evproc", "kernels", "pipelines", "cluster")


def _payload(sentinel: Path, key: str = "camera_model") -> str:
    return f"{key}: !!python/object/apply:os.system ['touch {sentinel}']\n"


def _loaders():
    from evproc import calib, config
    from evproc.eval.dataset import read_manifest
    from evproc.gt.geodesy import load_camera_pose
    from evproc.sim.marker import load_marker

    return {
        "calib.load_camera": calib.load_camera,
        "calib.load_camchain": calib.load_camchain,
        "sim.marker.load_marker": load_marker,
        "config.load_run_config": config.load_run_config,
        "config.load_manifest": config.load_manifest,
        "gt.geodesy.load_camera_pose": load_camera_pose,
        "eval.dataset.read_manifest": read_manifest,
    }


@pytest.mark.parametrize("name", sorted(_loaders()))
@pytest.mark.parametrize("where", ["top", "nested", "opencv"])
def test_yaml_loaders_refuse_python_tags(tmp_path, name, where):
    sentinel = tmp_path / "pwned"
    body = {
        "top": _payload(sentinel),
        "nested": "cam0:\n  camera_model: pinhole\n  intrinsics: !!python/object/apply:os.system "
                  f"['touch {sentinel}']\n",
        "opencv": "%YAML:1.0\n---\n" + _payload(sentinel, "image_width"),
    }[where]
    path = tmp_path / "hostile.yaml"
    path.write_text(body)
    with pytest.raises(EvprocError) as info:
        _loaders()[name](path)
    assert not sentinel.exists(), f"{name} executed a YAML python tag"
    assert str(path) in str(info.value).splitlines()[0]


@pytest.mark.parametrize("name", sorted(_loaders()))
def test_yaml_errors_are_one_line(tmp_path, name):
    path = tmp_path / "hostile.yaml"
    path.write_text(_payload(tmp_path / "pwned"))
    with pytest.raises(EvprocError) as info:
        _loaders()[name](path)
    assert len(str(info.value).splitlines()) == 1, str(info.value)


def test_no_unsafe_deserialisation_in_the_source():
    unsafe = re.compile(r"yaml\.(unsafe_load|full_load|load_all)\(|yaml\.load\((?![^)]*SafeLoader|[^)]*_safe_loader)"
                        r"|pickle\.loads?\(|allow_pickle\s*=\s*True|marshal\.loads?\(|\beval\(|\bexec\(")
    hits = []
    for d in SOURCE_DIRS:
        for path in (REPO / d).rglob("*.py"):
            for k, line in enumerate(path.read_text().splitlines(), 1):
                if unsafe.search(line):
                    hits.append(f"{path.relative_to(REPO)}:{k}: {line.strip()}")
    assert hits == []


def test_npy_reader_refuses_pickled_object_arrays(tmp_path):
    from evproc.io.npy import NpyReader

    sentinel = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            import os
            return os.system, (f"touch {sentinel}",)

    path = tmp_path / "events.npy"
    np.save(path, np.array([Evil(), Evil()], dtype=object), allow_pickle=True)
    with pytest.raises(EvprocError):
        with NpyReader(path) as reader:
            list(reader.chunks())
    assert not sentinel.exists()


def _manifest(tmp_path: Path, output: str) -> Path:
    path = tmp_path / "manifest.yaml"
    path.write_text("format: evproc-manifest/1\noutput_root: out\n"
                    "defaults: {camera: cam.yaml, marker: marker.yaml, pipeline: constellation}\n"
                    f"runs:\n  - {{recording: a.zarr, output: {output!r}}}\n")
    return path


def test_manifest_output_inside_the_root_is_accepted(tmp_path):
    from evproc.config import load_manifest

    (config,) = load_manifest(_manifest(tmp_path, "flight-1"))
    assert config.output.resolve() == (tmp_path / "out" / "flight-1").resolve()


@pytest.mark.parametrize("output", ["../../escaped", "/tmp/evproc-escaped", "a/../../b"])
def test_manifest_output_cannot_escape_the_root(tmp_path, output):
    from evproc.config import load_manifest
    from evproc.errors import ConfigError

    with pytest.raises(ConfigError):
        load_manifest(_manifest(tmp_path, output))


def test_raw_header_entries_cannot_inject_lines(tmp_path):
    from evproc.errors import OutputError
    from evproc.io.evt3_writer import Evt3Writer

    for header in ({"serial": "1\n% format EVT2"}, {"a b": "1"}, {"x": "\r% end"}):
        with pytest.raises(OutputError):
            with Evt3Writer(tmp_path / "x.raw", width=8, height=8, header=header):
                pass


def test_local_cluster_binds_to_loopback(tmp_path):
    # evproc's own start-up (cluster.schedule.run_chunks with one worker process): while a chunk
    # runs on the worker, every socket the scheduler (this process), the nanny and the worker
    # listen on must be bound to 127.0.0.1.
    import json
    import os

    from evproc.cluster.partition import Chunk
    from evproc.cluster.schedule import ScheduleSettings, run_chunks

    s = ScheduleSettings(n_workers=1, progress=False, dashboard=True)
    assert s.host == "127.0.0.1" and s.scheduler is None
    report, main_pid = str(tmp_path / "listening.json"), os.getpid()

    def listening(chunk):  # runs in the worker process (cloudpickled by value: a nested function)
        import psutil

        procs = [psutil.Process(main_pid), *psutil.Process(main_pid).children(recursive=True)]
        socks = [(p.pid, c.laddr.ip, c.laddr.port) for p in procs for c in p.net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN or (c.type == 2 and c.laddr)]  # TCP listen, bound UDP
        with open(report, "w") as fh:
            json.dump({"worker": os.getpid(), "sockets": socks}, fh)
        return {"n": np.array([len(socks)], np.int64)}

    res = run_chunks(listening, [Chunk(0, 0, 1, 0, 1)], out_dir=tmp_path / "out", job_key="k", settings=s,
                     log=lambda msg: None)
    assert res.where == "local:1 workers" and res.n_computed == 1
    got = json.loads(Path(report).read_text())
    pids = {pid for pid, _, _ in got["sockets"]}
    assert main_pid in pids and got["worker"] in pids, got  # the scheduler's and the worker's listeners
    assert {ip for _, ip, _ in got["sockets"]} == {"127.0.0.1"}, got["sockets"]
    assert res.dashboard and res.dashboard.startswith("http://127.0.0.1:"), res.dashboard
