"""Ingest recordings into an event store: detect each source, check it, concatenate in time order.

The store is written into a hidden sibling directory and renamed into place only once
``complete: true`` is on disk, so an interrupted ingest never leaves a complete-looking store
at the output path (and never touches an existing one unless ``overwrite``).
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from evproc.errors import DecodeError, StoreError
from evproc.events import Events
from evproc.io.base import EventReader, OnCorrupt, ReaderSettings
from evproc.io.detect import open_reader
from evproc.store import StoreSettings, StoreWriter

MAX_NOTES = 20
"""Skip notes kept in the store attributes."""
PEEK_BYTES = 64 * 1024
"""Bytes read to find a source's first event time, B."""
FLAG_SOURCE = "flag --geometry"
"""The store's ``geometry_source`` when the user gave the geometry."""


@dataclass(frozen=True)
class IngestResult:
    """What one ingest wrote."""

    path: Path
    """The complete store."""
    events: int
    """Events written."""
    triggers: int
    """External triggers written."""
    skipped: int
    """Corrupt words/records plus invalid events skipped (on_corrupt='skip')."""
    seconds: float
    """Wall time, s."""
    rate: float
    """Events written per second of wall time, events/s."""


def _geometry(readers: Sequence[EventReader], geometry: tuple[int, int] | None) -> tuple[int, int, str]:
    """``(width, height, where it came from)``; the flag wins over a size inferred from a header."""
    known = [r for r in readers if r.width is not None and r.height is not None]
    stated = {(r.path, (r.width, r.height)) for r in known if not (r.geometry_source or "").startswith("inferred")}
    sizes = {(r.width, r.height) for r in known}
    if geometry is not None:
        for path, wh in stated:
            if wh != tuple(geometry):
                raise DecodeError(f"{path}: file states {wh[0]}x{wh[1]} px, but {geometry[0]}x{geometry[1]} was given")
        for r in readers:
            r.use_geometry(*geometry, source=FLAG_SOURCE)
        return int(geometry[0]), int(geometry[1]), FLAG_SOURCE
    if len(sizes) > 1:
        raise DecodeError("sources disagree on sensor geometry: "
                          + ", ".join(f"{r.path.name} {r.width}x{r.height} ({r.geometry_source})" for r in known))
    if not sizes:
        raise DecodeError(f"{readers[0].path}: the file does not state the sensor geometry and its header names no "
                          "known camera; pass geometry=(W, H) (--geometry WxH)")
    sources = sorted({r.geometry_source for r in known})
    return *sizes.pop(), "; ".join(sources)


def _valid(reader: EventReader, events: Events, width: int, height: int, index0: int) -> Events:
    if not len(events) or (int(events.x.max()) < width and int(events.y.max()) < height):
        return events  # two reductions, no temporaries: the common case costs ~2.5x less
    outside = (events.x >= width) | (events.y >= height)
    k = int(np.flatnonzero(outside)[0])
    msg = (f"{reader.path}: event {index0 + k} at x={int(events.x[k])}, y={int(events.y[k])} is outside "
           f"the {width}x{height} px sensor")
    if reader.settings.on_corrupt == "error":
        raise DecodeError(msg)
    reader.stats.skipped_events += int(outside.sum())
    if len(reader.stats.notes) < MAX_NOTES:
        reader.stats.notes.append(msg)
    return events.take(~outside)


def _replace(tmp: Path, out: Path, overwrite: bool) -> None:
    if out.exists():
        if not overwrite:
            raise StoreError(f"{out}: already exists (use --overwrite to replace it)")
        if not (out.is_dir() and (out / "zarr.json").is_file()):
            raise StoreError(f"{out}: exists and is not a zarr store; refusing to delete it")
        # Move the old store aside first: a kill between these steps leaves either the old store
        # or the new one at ``out``, never a complete-looking zarr.json over half-deleted chunks.
        trash = out.parent / f".{out.name}.trash-{os.getpid()}"
        os.replace(out, trash)
        os.replace(tmp, out)
        shutil.rmtree(trash, ignore_errors=True)
        return
    os.replace(tmp, out)


def _remove_stale_partials(out: Path) -> None:
    """Delete ``.NAME.partial-PID`` / ``.NAME.trash-PID`` siblings left by killed ingests."""
    for p in out.parent.glob(f".{out.name}.*-*"):
        kind, _, pid = p.name[len(out.name) + 2:].rpartition("-")
        if kind in ("partial", "trash") and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    return True


def ingest(sources: list[Path], out: Path, *, overwrite: bool = False, on_corrupt: OnCorrupt = "error",
           progress: bool = True, store_settings: StoreSettings | None = None,
           geometry: tuple[int, int] | None = None, topic: str | None = None) -> IngestResult:
    """Decode ``sources`` (any supported format, by content) into one store at ``out``.

    ``topic``: the event topic of ROS bag sources (needed when a bag has several cameras)."""
    from tqdm import tqdm

    start = time.perf_counter()
    out = Path(out)
    if not sources:
        raise DecodeError("no source files given")
    if out.exists() and not overwrite:
        raise StoreError(f"{out}: already exists (use --overwrite to replace it)")
    if on_corrupt not in ("error", "skip"):
        raise DecodeError(f"on_corrupt must be 'error' or 'skip', got {on_corrupt!r}")
    settings = ReaderSettings(on_corrupt=on_corrupt, topic=topic)
    readers: list[EventReader] = []
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if out.parent.is_dir():
        _remove_stale_partials(out)
    try:
        readers.extend(open_reader(Path(s), settings) for s in sources)
        width, height, geometry_source = _geometry(readers, geometry)
        # Sources go in order of their first event, found by a small separate read of each (a
        # second open per source: keeping each source's first decoded chunk instead would hold one
        # read buffer per source, unbounded memory for many files). One source is not peeked.
        order = sorted(range(len(readers)), key=lambda i: _first_t(readers[i].path, settings)) \
            if len(readers) > 1 else [0]
        streams = [readers[i] for i in order]
        if tmp.exists():
            shutil.rmtree(tmp)
        head = streams[0]  # the earliest source's header describes the store
        with StoreWriter.create(
            tmp, width=width, height=height, source_name=",".join(r.path.name for r in streams),
            source_format=",".join(sorted({r.format_name for r in streams})), header=head.header,
            settings=store_settings,
        ) as writer, tqdm(unit="ev", unit_scale=True, file=sys.stderr, disable=not progress, desc=out.name) as bar:
            per_source = [_write_source(writer, reader, width, height, bar) for reader in streams]
            skipped = sum(src["skipped"] for src in per_source)
            notes = [n for r in streams for n in r.stats.notes][:MAX_NOTES]
            writer.finalize({"skipped": skipped, "skip_notes": notes, "sources": per_source,
                             "geometry_source": geometry_source,
                             "reordered_events": sum(src["reordered_events"] for src in per_source),
                             "max_back_step_us": max(src["max_back_step_us"] for src in per_source)})
        _replace(tmp, out, overwrite)
    finally:
        for r in readers:
            r.close()
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    seconds = time.perf_counter() - start
    return IngestResult(out, writer.n_events, writer.n_triggers, skipped, seconds, writer.n_events / max(seconds, 1e-9))


def _first_t(path: Path, settings: ReaderSettings) -> int:
    """Time of the first event of ``path`` (-1 if it has none), reading as little as possible."""
    with open_reader(path, replace(settings, chunk_bytes=PEEK_BYTES)) as reader:
        for events, _ in reader.chunks():
            if len(events):
                return int(events.t[0])
    return -1


class _Sink:
    """Lets a reader decode in place into the writer's chunk buffers (``decode_into``), checking
    the first events against the previous source's end and counting progress."""

    def __init__(self, writer: StoreWriter, reader: EventReader, bar) -> None:
        self.writer, self.reader, self.bar = writer, reader, bar
        self.n0, self.t_before = writer.n_events, writer.t_last_us
        self.reserve = writer.reserve
        # In place means the reader decodes with the store's own geometry (see _write_source).
        self.verified = reader.verifies_events

    def commit(self, n: int, keep: int = 0) -> None:
        if self.writer.n_events == self.n0 and self.t_before is not None:
            _check_overlap(self.reader, int(self.writer.reserve()[0][0]), self.t_before)
        self.writer.commit(n, verified=self.verified, keep=keep)
        self.bar.update(n)


def _check_overlap(reader: EventReader, t_first: int, t_before: int) -> None:
    if t_first < t_before:
        raise DecodeError(f"{reader.path}: starts at t={t_first} us, before the previous source "
                          f"ends (t={t_before} us): sources overlap in time")


def _append_index(writer: StoreWriter, reader: EventReader) -> None:
    for name, values in reader.take_index().items():
        writer.append_index(name, values)


def _write_source(writer: StoreWriter, reader: EventReader, width: int, height: int, bar) -> dict:
    """Append one source's chunks (checked against the geometry and the previous source's end).

    A reader that can decode in place (RAW formats) and checks the store's own geometry as it
    decodes writes straight into the chunk buffers; the rest go through ``append``."""
    n0, t_before = writer.n_events, writer.t_last_us
    in_place = hasattr(reader, "decode_into") and (reader.width, reader.height) == (width, height)
    for events, triggers in reader.decode_into(_Sink(writer, reader, bar)) if in_place else reader.chunks():
        events = _valid(reader, events, width, height, writer.n_events - n0)
        if writer.n_events == n0 and len(events) and t_before is not None:
            _check_overlap(reader, int(events.t[0]), t_before)
        writer.append(events)
        writer.append_triggers(triggers)
        _append_index(writer, reader)
        bar.update(len(events))
    _append_index(writer, reader)
    return {"name": reader.path.name, "format": reader.format_name, "header": reader.header,
            "n_events": writer.n_events - n0, "skipped": reader.stats.skipped,
            "reordered_events": reader.stats.reordered_events, "max_back_step_us": reader.stats.max_back_step_us}
