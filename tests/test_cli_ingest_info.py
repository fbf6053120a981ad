"""`evproc ingest` / `evproc info` end to end through the real CLI, and ingest's guarantees."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import zarr

from evproc.cli.main import main
from evproc.errors import DecodeError
from evproc.events import Events
from evproc.ingest import ingest
from evproc.store import open_store


def write_text(path, events: Events, geometry=(320, 240)) -> None:
    rows = np.stack([events.t, events.x, events.y, events.p], axis=1)
    with path.open("w") as fh:
        fh.write(f"{geometry[0]} {geometry[1]}\n")
        np.savetxt(fh, rows, fmt="%d")


def make_events(rng, n, t0_us=0) -> Events:
    t = t0_us + np.cumsum(np.where(rng.random(n) < 0.5, 0, rng.integers(1, 400, n)))
    return Events.from_arrays(t, rng.integers(0, 320, n), rng.integers(0, 240, n), rng.integers(0, 2, n))


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_ingest_then_info_json(tmp_path, rng, capsys):
    a, b = make_events(rng, 3000, 1_000), make_events(rng, 2000, 10_000_000)
    write_text(tmp_path / "a.txt", a)
    write_text(tmp_path / "b.txt", b)
    store = tmp_path / "rec.zarr"
    # Given out of order: ingest sorts sources by their first event.
    code, out, err = run_cli(capsys, "ingest", str(tmp_path / "b.txt"), str(tmp_path / "a.txt"),
                             "-o", str(store), "--chunk-events", "1000", "--no-progress")
    assert code == 0, err
    assert "5,000 events" in out
    s = open_store(store)
    np.testing.assert_array_equal(s.read_range(0, s.n_events).t, np.r_[a.t, b.t])
    assert zarr.open_group(store, mode="r")["events/t"].chunks == (1000,)
    code, out, err = run_cli(capsys, "info", str(store), "--json")
    assert code == 0, err
    rep = json.loads(out)
    all_t = np.r_[a.t, b.t]
    per_ms = np.bincount((all_t - all_t[0]) // 1000)
    assert rep["n_events"] == 5000 and rep["width"] == 320 and rep["kind"] == "store"
    assert rep["peak_rate_ev_s"] == per_ms.max() * 1000
    assert rep["duration_s"] == pytest.approx((all_t[-1] - all_t[0]) * 1e-6)
    code, out, _ = run_cli(capsys, "info", str(tmp_path / "a.txt"), "--json")
    rep_a = json.loads(out)
    assert rep_a["kind"] == "text" and rep_a["n_events"] == 3000
    assert rep_a["peak_rate_ev_s"] == np.bincount((a.t - a.t[0]) // 1000).max() * 1000
    code, out, _ = run_cli(capsys, "info", str(store))
    assert code == 0 and "events:     5,000" in out


def test_existing_output_refused_unless_overwrite(tmp_path, rng, capsys):
    write_text(tmp_path / "a.txt", make_events(rng, 100))
    store = tmp_path / "s.zarr"
    assert run_cli(capsys, "ingest", str(tmp_path / "a.txt"), "-o", str(store), "--no-progress")[0] == 0
    code, _, err = run_cli(capsys, "ingest", str(tmp_path / "a.txt"), "-o", str(store), "--no-progress")
    assert code == 2 and err.count("\n") == 1 and "already exists" in err
    assert run_cli(capsys, "ingest", str(tmp_path / "a.txt"), "-o", str(store), "--overwrite", "--no-progress")[0] == 0


def test_out_of_geometry_error_and_skip(tmp_path, rng, capsys):
    ev = make_events(rng, 500)
    x = ev.x % 300
    x[[10, 300]] = 319
    write_text(tmp_path / "liar.txt", Events.from_arrays(ev.t, x, ev.y, ev.p), geometry=(300, 240))
    store = tmp_path / "s.zarr"
    code, _, err = run_cli(capsys, "ingest", str(tmp_path / "liar.txt"), "-o", str(store), "--no-progress")
    assert code == 2 and err.count("\n") == 1
    assert "liar.txt: event 10 at x=319" in err and "outside the 300x240 px sensor" in err
    assert not store.exists() and list(tmp_path.iterdir()) == [tmp_path / "liar.txt"]
    code, out, err = run_cli(capsys, "ingest", str(tmp_path / "liar.txt"), "-o", str(store),
                             "--on-corrupt", "skip", "--no-progress")
    assert code == 0 and "2 skipped" in out
    assert open_store(store).attrs["skipped"] == 2 and open_store(store).n_events == 498


def test_overlapping_sources_refused(tmp_path, rng):
    write_text(tmp_path / "a.txt", make_events(rng, 300, 0))
    write_text(tmp_path / "b.txt", make_events(rng, 300, 1000))
    with pytest.raises(DecodeError, match="b.txt: starts at t=.* before the previous source ends .*overlap"):
        ingest([tmp_path / "a.txt", tmp_path / "b.txt"], tmp_path / "s.zarr", progress=False)
    assert not (tmp_path / "s.zarr").exists()


def test_interrupted_ingest_leaves_old_store_and_no_partial(tmp_path, rng, monkeypatch):
    write_text(tmp_path / "a.txt", make_events(rng, 3000))
    store = tmp_path / "s.zarr"
    ingest([tmp_path / "a.txt"], store, progress=False)
    before = open_store(store).n_events
    from evproc.store import writer

    def boom(self, events):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer.StoreWriter, "append", boom)
    with pytest.raises(KeyboardInterrupt):
        ingest([tmp_path / "a.txt"], store, overwrite=True, progress=False)
    assert open_store(store).n_events == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "s.zarr"]


def test_bad_inputs_one_line_errors(tmp_path, capsys):
    (tmp_path / "garbage.bin").write_bytes(np.random.default_rng(0).bytes(5000))
    (tmp_path / "empty.raw").write_bytes(b"")
    for name, needle in [("garbage.bin", "not a recognised event file"), ("empty.raw", "empty")]:
        code, _, err = run_cli(capsys, "info", str(tmp_path / name))
        assert code == 2 and err.count("\n") == 1 and name in err and needle in err
    zarr.open_group(tmp_path / "half.zarr", mode="w").attrs.update({"evproc_store_version": 1, "complete": False})
    code, _, err = run_cli(capsys, "info", str(tmp_path / "half.zarr"))
    assert code == 2 and "incomplete" in err


def test_real_entry_point_smoke(tmp_path, rng):
    write_text(tmp_path / "a.txt", make_events(rng, 200))
    store = tmp_path / "s.zarr"
    proc = subprocess.run([sys.executable, "-m", "evproc.cli.main", "ingest", str(tmp_path / "a.txt"), "-o",
                           str(store)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ev" in proc.stderr  # the tqdm progress bar goes to stderr
    assert "200 events" in proc.stdout and open_store(store).n_events == 200


def test_raw_file_peak_rate_streams_across_chunks(tmp_path, rng):
    from evproc.info import info
    from evproc.io.base import ReaderSettings

    ev = make_events(rng, 4000, 123_456)
    write_text(tmp_path / "a.txt", ev)
    per_ms = np.bincount((ev.t - ev.t[0]) // 1000)
    for chunk_bytes in (50, 997, 1 << 20):
        rep = info(tmp_path / "a.txt", settings=ReaderSettings(chunk_bytes=chunk_bytes))
        assert rep.peak_rate_ev_s == per_ms.max() * 1000
        assert rep.mean_rate_ev_s == pytest.approx(4000 / ((ev.t[-1] - ev.t[0]) * 1e-6))


def test_cli_caps_openblas_threads_unless_the_user_set_them(monkeypatch, capsys):
    import os

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert main([]) == 2  # no command: help, exit 2; the variable is set before the parsers load
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    main([])
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"
