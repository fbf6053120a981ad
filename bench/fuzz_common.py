"""What the fuzz harnesses share: the targets (one per decoder), their seeds, and the driver.

A target takes one fuzz input (bytes), writes it to a file (every evproc reader takes a path),
decodes it and checks what comes out. The first input byte is a control byte: it picks the read
size, ``on_corrupt``, whether a valid header is put in front of the payload (so most inputs
reach the word decoder instead of dying in the header check) and whether the reader's two-thread
decode (a second thread starting from a predicted state) is on. Failure is any exception that is not
an ``EvprocError``, and any broken invariant of the output:

- ``t`` non-decreasing within and across chunks, dtypes canonical, ``x < width``, ``y < height``,
  ``p`` in {0, 1};
- the same result (events, triggers, skip counts, or the same error message) for a tiny read size,
  optionally split across two threads, and a large read in one thread: decoding must not depend
  on where the file is cut into chunks or parts;
- NMEA: kept fixes strictly increasing in time, finite, latitude within +-90 deg and longitude
  within +-180 deg, and the same track for 1 KiB and 16 MiB blocks.

The driver uses atheris (coverage-guided libFuzzer; Python code is instrumented, the numba kernels
are not) when it is installed, else hypothesis. Either way: ``--minutes`` bounds the run, each
input has a wall-clock limit (hang detection), and the address space is capped with
``resource.setrlimit(RLIMIT_AS)`` once the JIT has compiled (memory bound). Crashing inputs are
saved under ``--artifacts``; commit a minimal one as a regression test in ``tests/reliability/``.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import resource
import sys
import tempfile
import time
import types
from collections.abc import Callable
from pathlib import Path

import numpy as np

from evproc.errors import EvprocError
from evproc.events import Events, Triggers
from evproc.io.base import ReaderSettings

READ_BYTES = (2, 16, 1000, 1 << 16)
"""Read sizes the control byte picks from (2 B forces a word split at every read), B."""
LARGE_READ_BYTES = 1 << 20
"""Read size of the reference decode the chunked one is compared with, B."""

HEADERS = {
    "evt3": b"% evt 3.0\n% format EVT3;height=64;width=96\n% end\n",
    "evt2": b"% evt 2.0\n% format EVT2;height=64;width=96\n% end\n",
    "dat": b"% Version 2\n% Width 96\n% Height 64\n\x00\x08",
}
"""Valid headers put in front of fuzzed payloads (96 x 64 px, so coordinates often fall outside)."""


class InvariantError(AssertionError):
    """A decoder returned something that breaks its contract (a bug, not bad input)."""


def _scratch() -> Path:
    return Path(tempfile.gettempdir()) / f"evproc-fuzz-{os.getpid()}.bin"


SCRATCH = _scratch()
"""The file each input is written to; after a hang or crash it holds the input that caused it."""


SPLIT_WORDS = 16
"""Part size of the reader's two-thread decode (``evproc.io._raw_reader.SPLIT_WORDS``) when the
control byte turns it on: tiny, so inputs of a few hundred bytes are split many times, words."""


def _decode(reader_cls, path: Path, chunk_bytes: int, on_corrupt: str, split_words: int = 0):
    """All chunks concatenated, or the error message; checks per-chunk invariants on the way."""
    from evproc.io import _raw_reader

    saved = getattr(_raw_reader, "SPLIT_WORDS", None)
    if saved is not None:
        _raw_reader.SPLIT_WORDS = split_words
    try:
        return _decode_all(reader_cls, path, chunk_bytes, on_corrupt)
    finally:
        if saved is not None:
            _raw_reader.SPLIT_WORDS = saved


def _decode_all(reader_cls, path: Path, chunk_bytes: int, on_corrupt: str):
    try:
        with reader_cls(path, ReaderSettings(chunk_bytes=chunk_bytes, on_corrupt=on_corrupt)) as reader:
            width = reader.width or reader.max_coordinate
            height = reader.height or reader.max_coordinate
            evs, trs = [], []
            for events, triggers in reader.chunks():
                _check_chunk(events, triggers, width, height)
                evs.append(events)
                trs.append(triggers)
            stats = (reader.stats.skipped_words, reader.stats.skipped_events)
    except EvprocError as exc:
        return str(exc)
    events, triggers = Events.concatenate(evs), Triggers.concatenate(trs)
    for name, t in (("events", events.t), ("triggers", triggers.t)):
        if t.size and np.any(np.diff(t) < 0):
            raise InvariantError(f"{name} t goes backwards across chunks (read size {chunk_bytes} B)")
    return events, triggers, stats


def _check_chunk(events: Events, triggers: Triggers, width: int, height: int) -> None:
    dtypes = (events.t.dtype, events.x.dtype, events.y.dtype, events.p.dtype, triggers.t.dtype)
    if dtypes != (np.dtype("<i8"), np.dtype("<u2"), np.dtype("<u2"), np.dtype("u1"), np.dtype("<i8")):
        raise InvariantError(f"non-canonical dtypes {dtypes}")
    if len(events) and (events.x.max() >= width or events.y.max() >= height or events.p.max() > 1):
        raise InvariantError(f"event outside the {width}x{height} geometry or polarity > 1")


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    (ea, ta, sa), (eb, tb, sb) = a, b
    arrays_a = (ea.t, ea.x, ea.y, ea.p, ta.t, ta.id, ta.value)
    arrays_b = (eb.t, eb.x, eb.y, eb.p, tb.t, tb.id, tb.value)
    return sa == sb and all(np.array_equal(u, v) for u, v in zip(arrays_a, arrays_b))


def raw_target(reader_cls, header: bytes) -> Callable[[bytes], None]:
    """A target for a RAW/DAT reader class; inputs are ``control byte + payload``."""

    def target(data: bytes) -> None:
        if not data:
            return
        ctrl, payload = data[0], data[1:]
        chunk_bytes = READ_BYTES[ctrl & 3]
        on_corrupt = "skip" if ctrl & 4 else "error"
        split_words = SPLIT_WORDS if ctrl & 16 else 0
        SCRATCH.write_bytes(payload if ctrl & 8 else header + payload)
        small = _decode(reader_cls, SCRATCH, chunk_bytes, on_corrupt, split_words)
        large = _decode(reader_cls, SCRATCH, LARGE_READ_BYTES, on_corrupt)
        if not _same(small, large):
            raise InvariantError(f"decode differs between read size {chunk_bytes} B (two-thread parts of "
                                 f"{split_words} words) and {LARGE_READ_BYTES} B in one thread: "
                                 f"{_summary(small)} vs {_summary(large)}")

    return target


def _summary(result) -> str:
    if isinstance(result, str):
        return f"error {result!r}"
    events, triggers, stats = result
    return f"{len(events)} events, {len(triggers)} triggers, skipped {stats}"


def nmea_target(data: bytes) -> None:
    """Target for ``evproc.gt.nmea.read_nmea``; control byte bit 0 supplies a date for RMC-less logs."""
    from evproc.gt.nmea import NmeaSettings, read_nmea

    if not data:
        return
    ctrl, payload = data[0], data[1:]
    date = "2024-02-29" if ctrl & 1 else None
    SCRATCH.write_bytes(payload)
    results = []
    for block_bytes in (1024, 16 * 1024 * 1024):
        try:
            track, stats = read_nmea(SCRATCH, NmeaSettings(block_bytes=block_bytes, date=date))
        except EvprocError as exc:
            results.append(str(exc))
            continue
        t = np.asarray(track.t_s)
        if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
            raise InvariantError("fix times not finite and strictly increasing")
        lat, lon, h = (np.asarray(getattr(track, k)) for k in ("lat_deg", "lon_deg", "h_m"))
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon)) and np.all(np.isfinite(h))):
            raise InvariantError("non-finite position in a kept fix")
        if np.any(np.abs(lat) > 90.0) or np.any(np.abs(lon) > 180.0):
            raise InvariantError(f"latitude/longitude out of range: lat {lat.min()}..{lat.max()}, "
                                 f"lon {lon.min()}..{lon.max()}")
        results.append((t, lat, lon, h, stats.kept))
    a, b = results
    if isinstance(a, str) or isinstance(b, str):
        same = a == b
    else:
        same = a[4] == b[4] and all(np.array_equal(u, v) for u, v in zip(a[:4], b[:4]))
    if not same:
        raise InvariantError("NMEA result differs between 1 KiB and 16 MiB blocks")


def _nmea_line(body: str) -> bytes:
    cs = 0
    for c in body.encode("ascii"):
        cs ^= c
    return f"${body}*{cs:02X}\r\n".encode("ascii")


def nmea_seeds() -> list[bytes]:
    rmc = _nmea_line("GNRMC,123519.00,A,4807.0380000,N,01131.0000000,E,0.5,90.0,230394,,,R")
    gga = _nmea_line("GNGGA,123519.00,4807.0380000,N,01131.0000000,E,4,14,0.7,545.4000,M,46.9000,M,,")
    gga2 = _nmea_line("GNGGA,123519.20,4807.0390000,N,01131.0010000,E,4,14,0.7,545.4100,M,46.9000,M,,")
    return [b"\x00" + rmc + gga + gga2, b"\x01" + gga + gga2, b"\x00" + rmc + gga + b"$GNGGA,1*00\n" + gga2]


def raw_seeds(writer_cls, fmt: str, rng_seed: int = 0) -> list[bytes]:
    """Small valid files (payload only, behind a control byte) written by evproc's own writer."""
    rng = np.random.default_rng(rng_seed)
    header = HEADERS[fmt]
    seeds = []
    for n in (1, 8, 200):
        t = np.sort(rng.integers(0, 40_000, n))
        if n == 200:
            t[100:] += (1 << 24) - 30_000  # cross EVT 3.0's 24-bit time wrap
        x = rng.integers(0, 96, n)
        y = rng.integers(0, 64, n)
        x[: n // 2] = np.arange(n // 2) % 96  # runs in x -> EVT 3.0 vector words
        events = Events.from_arrays(t, x, y, rng.integers(0, 2, n))
        path = _scratch().with_suffix(f".seed{n}")
        kwargs = {}
        if fmt != "dat":
            kwargs["triggers"] = Triggers.from_arrays(t[:2], [0, 1][: min(2, n)], [1, 0][: min(2, n)])
        with writer_cls(path, width=96, height=64) as w:
            w.write(events, **kwargs)
        body = path.read_bytes()
        path.unlink()
        # The writer's own header differs from HEADERS; keep its payload behind ours.
        payload = body[_payload_offset(body, fmt):]
        seeds += [bytes([0]) + payload, bytes([5]) + payload, bytes([8]) + body, bytes([18]) + payload]
    return seeds


def _payload_offset(body: bytes, fmt: str) -> int:
    from evproc.io.raw_header import parse_header

    return parse_header(body).data_offset + (2 if fmt == "dat" else 0)


def _limit_memory(memory_mb: int) -> None:
    limit = memory_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def main(name: str, target: Callable[[bytes], None], seeds: list[bytes]) -> None:
    """Parse the harness flags and fuzz ``target`` from ``seeds``."""
    ap = argparse.ArgumentParser(description=f"Fuzz the {name} decoder (outside CI).")
    ap.add_argument("--minutes", type=float, default=10.0, help="how long to fuzz, min")
    ap.add_argument("--timeout-s", type=int, default=10, help="per-input wall-clock limit (hang), s")
    ap.add_argument("--memory-mb", type=int, default=3072, help="address-space limit (RLIMIT_AS), MiB")
    ap.add_argument("--max-len", type=int, default=4096, help="longest input, B")
    ap.add_argument("--engine", choices=("auto", "atheris", "hypothesis"), default="auto")
    ap.add_argument("--artifacts", type=Path, default=Path(tempfile.gettempdir()) / f"evproc-fuzz-{name}",
                    help="where crashing inputs and the corpus go")
    args = ap.parse_args()
    args.artifacts.mkdir(parents=True, exist_ok=True)
    for seed in seeds:  # compile the numba kernels before the memory cap (LLVM reserves much address space)
        target(seed)
    engine = args.engine
    if engine == "auto":
        try:
            import atheris  # noqa: F401
            engine = "atheris"
        except ImportError:
            engine = "hypothesis"
    print(f"fuzz {name}: {engine}, {args.minutes} min, {args.timeout_s} s/input, {args.memory_mb} MiB; "
          f"current input in {SCRATCH}", flush=True)
    _limit_memory(args.memory_mb)
    if engine == "atheris":
        _run_atheris(target, seeds, args)
    else:
        _run_hypothesis(target, seeds, args)


def _run_atheris(target, seeds, args) -> None:
    import atheris

    corpus = args.artifacts / "corpus"
    corpus.mkdir(exist_ok=True)
    for i, seed in enumerate(seeds):
        (corpus / f"seed-{i}").write_bytes(seed)
    _instrument_evproc(atheris)
    argv = [sys.argv[0], f"-max_total_time={int(args.minutes * 60)}", f"-timeout={args.timeout_s}",
            f"-rss_limit_mb={args.memory_mb}", f"-max_len={args.max_len}",
            f"-artifact_prefix={args.artifacts}/", "-print_final_stats=1", str(corpus)]
    atheris.Setup(argv, target)
    atheris.Fuzz()


def fuzz_inputs(seeds: list[bytes], max_len: int):
    """Hypothesis strategy: raw bytes, or a seed with a few bytes overwritten, inserted or cut off."""
    from hypothesis import strategies as st

    @st.composite
    def mutated(draw) -> bytes:
        data = bytearray(draw(st.sampled_from(seeds)))
        for _ in range(draw(st.integers(0, 6))):
            op = draw(st.integers(0, 3))
            pos = draw(st.integers(0, max(len(data) - 1, 0)))
            if op == 0 and data:
                data[pos] = draw(st.integers(0, 255))
            elif op == 1:
                data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
            elif op == 2:
                del data[pos : pos + draw(st.integers(1, 16))]
            else:
                data = data[: pos + 1]
        return bytes(data[:max_len])

    return st.one_of(st.binary(max_size=min(max_len, 256)), mutated())


def _instrument_evproc(atheris) -> None:
    """Coverage hooks in evproc's own Python functions only (``instrument_all`` takes minutes here)."""
    for name, module in list(sys.modules.items()):
        if not name.startswith("evproc") or module is None:
            continue
        for obj in list(vars(module).values()):
            members = vars(obj).values() if isinstance(obj, type) else (obj,)
            for fn in members:
                fn = getattr(fn, "__func__", fn)
                if isinstance(fn, types.FunctionType) and fn.__module__ == name:
                    atheris.instrument_func(fn)


def _run_hypothesis(target, seeds, args) -> None:
    from hypothesis import HealthCheck, given, settings

    deadline = time.monotonic() + args.minutes * 60
    count = 0

    @settings(max_examples=500, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(fuzz_inputs(seeds, args.max_len))
    def run_batch(data: bytes) -> None:
        nonlocal count
        # faulthandler's watchdog thread fires even while a nogil numba kernel spins.
        faulthandler.dump_traceback_later(args.timeout_s, exit=True)
        try:
            target(data)
        finally:
            faulthandler.cancel_dump_traceback_later()
        count += 1

    while time.monotonic() < deadline:
        run_batch()  # a failure propagates with hypothesis's shrunk, printed input
    print(f"fuzz: {count} inputs, no failure", flush=True)
