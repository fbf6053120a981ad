"""Exported pipeline programs (evproc.programs): the same outputs as plain jit, keys that change
with what the program depends on, and damaged or unexportable programs that cost speed only."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from evproc import programs
from evproc.pipelines.programs import Program, set_runner
from tests.pipelines.simdata import simulated

pytest.importorskip("flatbuffers", reason="jax.export serialization needs flatbuffers (a dependency: pip install -e .)")


def _scale(x, y, *, k: int):
    return {"s": x * k + y, "n": jnp.sum(x > 0)}


SCALE = Program(_scale, static_argnames=("k",))


@pytest.fixture(autouse=True)
def plain_jit_after():
    old = set_runner(None)
    yield
    set_runner(old)


def _run_with(cache, fn):
    old = set_runner(cache)
    try:
        return fn()
    finally:
        set_runner(old)


def test_fresh_cache_loads_what_the_first_exported(tmp_path, rng):
    x, y = rng.normal(size=7), 0.5  # a weakly typed scalar stays weak on both paths
    want = SCALE(x, y, k=3)
    first = programs.ProgramCache(tmp_path)
    got = _run_with(first, lambda: SCALE(x, y, k=3))
    assert first.stats["misses"] == 1 and first.stats["hits"] == 0
    second = programs.ProgramCache(tmp_path)  # as a fresh process finds the folder
    again = _run_with(second, lambda: SCALE(x, y, k=3))
    assert second.stats["hits"] == 1 and second.stats["misses"] == 0
    for out in (got, again):
        assert out["s"].dtype == want["s"].dtype
        np.testing.assert_array_equal(out["s"], want["s"])
        assert int(out["n"]) == int(want["n"])


def test_key_changes_with_source_shape_static_and_version(tmp_path, rng, monkeypatch):
    cache = programs.ProgramCache(tmp_path, digest="a")

    def key(x, k=3, y=0.5):
        leaves, tree = jax.tree.flatten((x, y))
        return cache.key_text(SCALE, leaves, tree, {"k": k})

    x = rng.normal(size=7)
    base = key(x)
    assert key(rng.normal(size=7)) == base  # values are not part of the key
    others = [key(rng.normal(size=8)), key(x.astype(np.float32)), key(x, k=4), key(x, y=np.float64(0.5))]
    cache.digest = "b"
    others.append(key(x))
    cache.digest = "a"
    monkeypatch.setattr(jax, "__version__", jax.__version__ + ".post1")
    others.append(key(x))
    assert len({base, *others}) == len(others) + 1
    assert len({cache.path(k, SCALE) for k in (base, *others)}) == len(others) + 1


def test_source_digest_covers_the_kernels(monkeypatch, tmp_path):
    import evproc.kernels

    before = programs.source_digest()
    fake = tmp_path / "kernels"
    fake.mkdir()
    (fake / "one.py").write_text("x = 1\n")
    monkeypatch.setattr(evproc.kernels, "__path__", [str(fake)])
    changed = programs.source_digest()
    (fake / "one.py").write_text("x = 2\n")
    assert len({before, changed, programs.source_digest()}) == 3


@pytest.mark.parametrize("damage", ["garbage", "truncated", "flipped", "other_key"])
def test_damaged_file_is_exported_again(tmp_path, rng, damage):
    x = rng.normal(size=5)
    want = np.asarray(SCALE(x, 1.0, k=2)["s"])
    _run_with(programs.ProgramCache(tmp_path), lambda: SCALE(x, 1.0, k=2))
    (path,) = tmp_path.glob("*.jaxexp")
    data = path.read_bytes()
    if damage == "garbage":
        data = b"not a program"
    elif damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "flipped":
        data = data[:-100] + bytes([data[-100] ^ 0xFF]) + data[-99:]
    else:
        data = data.replace(b"static [('k', 2)]", b"static [('k', 9)]")
    path.write_bytes(data)
    cache = programs.ProgramCache(tmp_path)
    got = _run_with(cache, lambda: SCALE(x, 1.0, k=2))
    np.testing.assert_array_equal(got["s"], want)
    assert (cache.stats["rewritten"], cache.stats["misses"], cache.stats["hits"]) == (1, 1, 0)
    fresh = programs.ProgramCache(tmp_path)
    _run_with(fresh, lambda: SCALE(x, 1.0, k=2))
    assert fresh.stats["hits"] == 1  # the file was written anew


def _via_host(x):
    return jax.pure_callback(lambda a: np.asarray(a) * 2, jax.ShapeDtypeStruct(x.shape, x.dtype), x) + 1


def test_unexportable_program_runs_as_plain_jit(tmp_path, rng):
    prog = Program(_via_host)
    x = rng.normal(size=4)
    cache = programs.ProgramCache(tmp_path)
    got = _run_with(cache, lambda: prog(x))
    np.testing.assert_array_equal(got, x * 2 + 1)
    assert cache.stats["fallbacks"] == 1 and not list(tmp_path.glob("*.jaxexp"))


def test_unwritable_folder_still_gives_results(tmp_path, rng):
    blocker = tmp_path / "file"
    blocker.write_text("")
    x = rng.normal(size=3)
    cache = programs.ProgramCache(blocker / "sub")
    got = _run_with(cache, lambda: SCALE(x, 0.0, k=1))
    np.testing.assert_array_equal(got["s"], x)


@pytest.fixture(scope="module")
def octo(tmp_path_factory):
    return simulated(tmp_path_factory.mktemp("sim"), "octo", 0.3, range_m=8.0)


def test_constellation_chunk_identical_to_plain_jit(octo, tmp_path):
    from evproc.calib import load_camera
    from evproc.pipelines import constellation as pipe
    from evproc.pipelines.settings import ConstellationSettings
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    store = open_store(octo / "recording.zarr")
    camera = load_camera(octo / "camchain.yaml", expect_width=store.width, expect_height=store.height)
    model = pipe.model_from_marker(camera, load_marker(octo / "marker.yaml"))
    s = ConstellationSettings()
    t0 = (store.t_first_us // 20_000) * 20_000 + 40_000
    ev = store.read_window(t0, t0 + 6 * 20_000)

    def chunk():
        return pipe.process_chunk(ev, t0_us=t0, n_windows=5, settings=s, model=model)

    want = chunk()
    assert np.sum(want["pose__valid"]) >= 3  # poses to compare, not empty windows
    first = programs.ProgramCache(tmp_path)
    exported = _run_with(first, chunk)
    loaded = programs.ProgramCache(tmp_path)
    again = _run_with(loaded, chunk)
    assert first.stats["misses"] >= 3 and loaded.stats["hits"] == first.stats["misses"]
    assert loaded.stats["misses"] == 0
    for got in (exported, again):
        assert set(got) == set(want)
        for col, a in want.items():
            if a.dtype.kind in "fc":
                np.testing.assert_array_equal(got[col], a, err_msg=col)  # NaN == NaN here
            else:
                assert got[col].tolist() == a.tolist(), col


def test_batch_segment_solve_identical_to_plain_jit(tmp_path, rng):
    # The flight's batch solve runs as a pipeline program (exported, then loaded in a fresh process).
    from evproc.pipelines import batch
    from tests.pipelines.test_batch import LEDS, SETTINGS, _flight

    _, _, rows, blobs, model, _ = _flight(rng, 60)
    prob = batch.build_problem(rows, blobs, model.led_ids, model.led_freqs_hz, SETTINGS)

    def solve():
        return batch.solve_segment(model.camera, LEDS, prob.t_us, prob.uv, prob.sigma_px, prob.along_px, prob.mask,
                                   prob.init, SETTINGS)

    want = solve()
    first = programs.ProgramCache(tmp_path)
    exported = _run_with(first, solve)
    loaded = programs.ProgramCache(tmp_path)
    again = _run_with(loaded, solve)
    assert first.stats["misses"] == 1 and first.stats["fallbacks"] == 0
    assert loaded.stats["hits"] == 1 and loaded.stats["misses"] == 0
    for got in (exported, again):
        assert set(got) == set(want)
        for k, a in want.items():
            np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(a), err_msg=k)


def test_importing_the_program_cache_brings_lapack_for_the_fork_server():
    # jax's lowering of an exported CPU program imports scipy.linalg for its LAPACK targets (0.15-0.19
    # CPU-s); the fork server preloads evproc.programs, so its workers must find it imported already.
    import subprocess
    import sys

    code = "import sys, evproc.programs; print('scipy.linalg.cython_lapack' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_detection_gets_led_frequencies_as_a_host_array(octo, monkeypatch):
    # jnp.asarray on the host compiled a copy program in every process (the one compile of a second
    # run that no exported program covered); the detection program takes the numpy array itself.
    from evproc.calib import load_camera
    from evproc.pipelines import constellation as pipe
    from evproc.pipelines.settings import ConstellationSettings
    from evproc.sim.marker import load_marker
    from evproc.store import open_store

    store = open_store(octo / "recording.zarr")
    camera = load_camera(octo / "camchain.yaml", expect_width=store.width, expect_height=store.height)
    model = pipe.model_from_marker(camera, load_marker(octo / "marker.yaml"))
    t0 = (store.t_first_us // 20_000) * 20_000 + 40_000
    ev = store.read_window(t0, t0 + 20_000)
    seen = []
    real = pipe._detect_batch

    def spy(chunks, led_f, *, st):
        seen.append(type(led_f))
        return real(chunks, led_f, st=st)

    monkeypatch.setattr(pipe, "_detect_batch", spy)
    pipe.detect_blobs_batch([(ev, t0)], ConstellationSettings(), model)
    assert seen and all(t is np.ndarray for t in seen)
