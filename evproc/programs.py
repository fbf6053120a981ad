"""A disk cache of exported (``jax.export``) pipeline programs, so fresh processes skip tracing.

JAX's persistent compilation cache keeps compiled executables, but each process still traces its
programs from Python and lowers them to StableHLO before it can look one up: 4-13 CPU-s per worker
per run of a 20 s flight on the constellation pipeline (bench/startup.py). This module runs
every :class:`evproc.pipelines.programs.Program` through an exported copy:

- key: the program's name, a hash of the kernels' and pipelines' source and evproc's version, the
  flattened arguments' tree structure and each leaf's shape, dtype and weak type, the static
  arguments' ``repr``, jax and jaxlib versions, the backend and the x64 flag. Anything else that
  changes what tracing produces must change one of these;
- miss: trace and export once, write the serialized program atomically (temporary file, then
  rename) as ``NAME-HASH.jaxexp`` in the cache folder, with a checksum and the key's text;
- hit: read, check, deserialize, and call it under ``jax.jit`` (lowering an exported program only
  embeds its module; XLA's compile then hits the persistent compilation cache);
- a file that is damaged, truncated or holds another key is ignored and rewritten; a program that
  cannot be exported (a host callback, an effect) runs as plain jit, once noted per key.

In memory, one jitted caller per key: after the first call a program costs what a jit call does.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import tempfile
import threading
import time
from pathlib import Path

import jax

# jax's CPU lowering of every exported program first initializes its LAPACK targets from scipy's
# cython_lapack, importing scipy.linalg: 0.15-0.19 CPU-s of a process's first program call. A
# backend-free import, so here: a fork server that preloads this module pays it once for all of
# its workers (bench/RESULTS.md).
import scipy.linalg.cython_lapack  # noqa: F401

import evproc
from evproc.pipelines.programs import Program, set_runner

_MAGIC = b"evproc-jaxexp-1\n"
_log = logging.getLogger("evproc.programs")
_STATS_KEYS = ("hits", "misses", "rewritten", "fallbacks")


def source_digest() -> str:
    """sha256 of evproc's version and of every kernels/ and pipelines/ source file (path and bytes)."""
    import evproc.kernels
    import evproc.pipelines

    h = hashlib.sha256(f"evproc {getattr(evproc, '__version__', '?')}\n".encode())
    for pkg in (evproc.kernels, evproc.pipelines):
        root = Path(pkg.__path__[0])
        for path in sorted(root.rglob("*.py")):
            h.update(f"{pkg.__name__}/{path.relative_to(root).as_posix()}\n".encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> str:
    import jaxlib

    return (f"jax {jax.__version__} jaxlib {jaxlib.__version__} backend {jax.default_backend()} "
            f"x64 {bool(jax.config.jax_enable_x64)} matmul {jax.config.jax_default_matmul_precision}")


def _leaf_spec(leaf) -> tuple:
    aval = jax.typeof(leaf)
    return tuple(aval.shape), str(aval.dtype), bool(getattr(aval, "weak_type", False))


class ProgramCache:
    """The runner of :mod:`evproc.pipelines.programs` that keeps exported programs in ``folder``."""

    def __init__(self, folder: str | Path | None, *, digest: str | None = None) -> None:
        self.folder = Path(folder) if folder is not None else None
        """Where exported programs live; None: plain jit, only the first calls' CPU time is counted."""
        self.digest = digest
        """Source digest in keys (default: :func:`source_digest`, computed at the first call)."""
        self.stats: dict[str, float] = {"programs": 0, "first_call_cpu_s": 0.0}
        if self.folder is not None:
            self.stats |= {k: 0 for k in _STATS_KEYS} | {"export_s": 0.0, "load_s": 0.0}
        self._calls: dict[tuple, object] = {}
        self._lock = threading.Lock()
        self.unavailable = importlib.util.find_spec("flatbuffers") is None
        """jax.export's serialization needs flatbuffers; without it every program runs as plain jit."""
        if self.unavailable and self.folder is not None:
            _log.warning("evproc: flatbuffers is not installed: programs are traced in every process")

    def key_text(self, prog: Program, leaves: list, treedef, static: dict) -> str:
        """The full key of one call (its sha256 names the file)."""
        if self.digest is None:
            self.digest = source_digest()
        specs = ";".join(f"{s}:{d}{'~' if w else ''}" for s, d, w in map(_leaf_spec, leaves))
        return (f"{prog.name}\nsource {self.digest}\n{_environment()}\ntree {treedef}\nargs {specs}\n"
                f"static {sorted(static.items())!r}\n")

    def __call__(self, prog: Program, args: tuple, static: dict):
        if self.unavailable:
            return prog.jitted(*args, **static)
        leaves, treedef = jax.tree.flatten(args)
        mem_key = (prog.name, treedef, tuple(map(_leaf_spec, leaves)), tuple(sorted(static.items())))
        call = self._calls.get(mem_key)
        if call is not None:
            return call(*leaves)
        with self._lock:
            # The process's CPU time of the key's first call: loading or exporting it, lowering, and
            # compiling or loading the executable (on any thread; the pipelines wait for each
            # result, so no other computation of theirs runs meanwhile).
            c0 = time.process_time()
            if self.folder is None:
                call = _plain(prog, treedef, static)
            else:
                call = self._load_or_export(prog, leaves, treedef, static)
            out = call(*leaves)
            self._calls[mem_key] = call
            self.stats["programs"] += 1
            self.stats["first_call_cpu_s"] += time.process_time() - c0
        return out

    def path(self, key: str, prog: Program) -> Path:
        return self.folder / f"{prog.name.rsplit('.', 1)[-1].lstrip('_')}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.jaxexp"

    def _load_or_export(self, prog: Program, leaves: list, treedef, static: dict):
        key = self.key_text(prog, leaves, treedef, static)
        path = self.path(key, prog)
        t0 = time.perf_counter()
        exp = self._read(path, key)
        if exp is not None:
            self.stats["hits"] += 1
            self.stats["load_s"] += time.perf_counter() - t0
            return jax.jit(exp.call)

        def flat(*xs):
            return prog.fn(*jax.tree.unflatten(treedef, xs), **static)

        specs = [jax.ShapeDtypeStruct(s, d, weak_type=w) for s, d, w in map(_leaf_spec, leaves)]
        try:
            exp = jax.export.export(jax.jit(flat))(*specs)
            blob = bytes(exp.serialize())
        except Exception as exc:  # noqa: BLE001 - any export failure: the jitted program still works
            self.stats["fallbacks"] += 1
            _log.warning("evproc: %s runs as plain jit (not exportable: %s: %s)", prog.name, type(exc).__name__,
                         str(exc).splitlines()[0] if str(exc) else "")
            return _plain(prog, treedef, static)
        self.stats["misses"] += 1
        self._write(path, key, blob)
        self.stats["export_s"] += time.perf_counter() - t0
        return jax.jit(exp.call)

    def _read(self, path: Path, key: str):
        """The exported program in ``path`` if it is intact and holds ``key``; else None."""
        try:
            data = path.read_bytes()
        except OSError:
            return None
        try:
            if not data.startswith(_MAGIC):
                raise ValueError("no evproc header")
            head, sep, rest = data[len(_MAGIC):].partition(b"\n")
            n_key, digest = head.decode().split(" ")
            key_b, blob = rest[:int(n_key)], rest[int(n_key):]
            if key_b != key.encode():
                raise ValueError("another key")
            if not sep or hashlib.sha256(blob).hexdigest() != digest:
                raise ValueError("checksum mismatch")
            return jax.export.deserialize(bytearray(blob))
        except Exception as exc:  # noqa: BLE001 - a damaged file is only a miss
            self.stats["rewritten"] += 1
            _log.warning("evproc: ignoring damaged exported program %s (%s); exporting it again", path.name, exc)
            return None

    def _write(self, path: Path, key: str, blob: bytes) -> None:
        data = _MAGIC + f"{len(key.encode())} {hashlib.sha256(blob).hexdigest()}\n".encode() + key.encode() + blob
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{path.name}.", suffix=".tmp")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from workers of another user
                os.replace(tmp, path)  # atomic: readers see the old file or the whole new one
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        except OSError as exc:  # a read-only or full cache folder costs speed, not results
            _log.warning("evproc: cannot write exported program %s: %s", path, exc)


def _plain(prog: Program, treedef, static: dict):
    """``prog``'s plain jitted function as a caller of flattened arguments."""
    jitted = prog.jitted
    return lambda *xs: jitted(*jax.tree.unflatten(treedef, xs), **static)


_ACTIVE: ProgramCache | None = None


def enable(folder: str | Path | None) -> ProgramCache:
    """Run this process's pipeline programs through a :class:`ProgramCache` in ``folder`` (None:
    plain jit, first calls timed). Once per folder: a second call with the same folder keeps the
    cache and its counters."""
    global _ACTIVE
    folder = Path(folder) if folder is not None else None
    if _ACTIVE is None or _ACTIVE.folder != folder:
        _ACTIVE = ProgramCache(folder)
        set_runner(_ACTIVE)
    return _ACTIVE


def disable() -> None:
    """Plain jit for every pipeline program again, nothing counted."""
    global _ACTIVE
    _ACTIVE = None
    set_runner(None)


def stats() -> dict[str, float | int]:
    """This process's program figures: distinct programs (program x argument shapes x static
    arguments) and the CPU seconds of their first calls; with a folder also hits, misses (exported
    and written), damaged files rewritten, fallbacks to plain jit, seconds exporting and loading."""
    if _ACTIVE is None:
        return {}
    return {k: (round(v, 3) if k.endswith("_s") else int(v)) for k, v in _ACTIVE.stats.items()}

