"""`evproc run` starts the local workers' fork server early only for runs that will fork from it."""

import argparse

import pytest

from evproc.cli.run_parser import _default_local_workers


def _args(config=None, **kw):
    return argparse.Namespace(config=config, **{"scheduler": None, "threads": False, "workers": None, **kw})


@pytest.mark.parametrize("text, want", [
    ("recording: r.zarr\n", True),
    ("recording: r.zarr\nschedule: {n_workers: 2, progress: false}\n", True),
    ("recording: r.zarr\nschedule: {n_workers: 0}\n", False),
    ("recording: r.zarr\nschedule: {threads: true}\n", False),
    ("recording: r.zarr\nschedule: {scheduler: 'tcp://127.0.0.1:8786'}\n", False),
    ("recording: r.zarr\nschedule: {worker: {threads: 2}}\n", False),
    ("format: evproc-manifest/1\nruns: []\n", False),
])
def test_config_file_decides(tmp_path, text, want):
    path = tmp_path / "run.yaml"
    path.write_text(text)
    assert _default_local_workers(_args(path)) is want


def test_flags_decide():
    assert _default_local_workers(_args())
    assert not _default_local_workers(_args(threads=True))
    assert not _default_local_workers(_args(workers=0))
    assert not _default_local_workers(_args(scheduler="tcp://127.0.0.1:8786"))
    assert _default_local_workers(_args(workers=2))
