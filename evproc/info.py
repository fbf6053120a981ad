"""Summaries of stores and raw recordings: counts, duration, mean and peak (1 ms) event rate.

For a store everything comes from its attributes and ``index/ms_to_idx`` (the events per ms are
the differences of consecutive entries), so no event is read; opening it checks that every chunk
file is present. ``verify=True`` reads and checks every chunk (evproc.store.verify). A raw file
is streamed once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from evproc.errors import StoreError
from evproc.io.base import ReaderSettings
from evproc.io.detect import open_reader
from evproc.store import open_store
from evproc.store.verify import verify_store

BIN_US = 1000
"""Bin length of the peak event rate, us."""


@dataclass(frozen=True)
class InfoResult:
    """What ``evproc info`` reports about one recording or store."""

    path: str
    """The file or store."""
    kind: str
    """'store' or the detected source format name."""
    n_events: int
    """Events."""
    t_first_us: int | None
    """First event time, us (sensor clock)."""
    t_last_us: int | None
    """Last event time, us (sensor clock)."""
    duration_s: float
    """t_last - t_first, s."""
    mean_rate_ev_s: float
    """n_events / duration, events/s (0 if the duration is 0)."""
    peak_rate_ev_s: float
    """Largest count in a 1 ms bin (bins from the first event), times 1000, events/s."""
    width: int | None
    """Sensor width, px, if known."""
    height: int | None
    """Sensor height, px, if known."""
    n_triggers: int
    """External trigger events."""
    skipped: int
    """Corrupt words or invalid events skipped (stores: at ingest)."""
    header: dict[str, str] = field(default_factory=dict)
    """Source header key/value pairs."""
    source: str | None = None
    """Stores: the source file name(s) and format."""
    checksums: str | None = None
    """Stores: 'crc32c' or 'none' (written before checksums: unverified)."""
    verified: str | None = None
    """Stores with ``verify``: what the verification read found (one line)."""
    geometry_source: str | None = None
    """Where the geometry came from: a header line, inferred from a header field, or the flag."""
    reordered_events: int = 0
    """Events (and triggers) that lay behind a later one in the file and were sorted into place."""
    max_back_step_us: int = 0
    """The largest such step back, us."""

    def to_dict(self) -> dict:
        return asdict(self)

    def lines(self) -> list[str]:
        """Human-readable summary, one fact per line."""
        geo = f"{self.width}x{self.height} px" if self.width is not None else "not stated"
        if self.width is not None and self.geometry_source:
            geo += f" ({self.geometry_source})"
        out = [f"path:       {self.path}", f"kind:       {self.kind}"]
        if self.source:
            out.append(f"source:     {self.source}")
        out += [f"events:     {self.n_events:,}",
                f"time:       {self.t_first_us} .. {self.t_last_us} us" if self.n_events else "time:       -",
                f"duration:   {self.duration_s:.6f} s",
                f"mean rate:  {self.mean_rate_ev_s / 1e6:.3f} M events/s",
                f"peak rate:  {self.peak_rate_ev_s / 1e6:.3f} M events/s (1 ms bins)",
                f"geometry:   {geo}", f"triggers:   {self.n_triggers:,}", f"skipped:    {self.skipped:,}",
                f"reordered:  {self.reordered_events:,} events sorted into place (at most "
                f"{self.max_back_step_us} us back)"]
        if self.checksums == "crc32c":
            out.append("checksums:  crc32c on every chunk, checked on every read (--verify reads them all)")
        elif self.checksums is not None:
            out.append("checksums:  none: UNVERIFIED, written before evproc stored checksums; values are range-checked "
                       "on read, re-ingest the source to add crc32c")
        if self.verified:
            out.append(self.verified)
        out += [f"header:     {k} = {v}" for k, v in self.header.items()]
        return out


def _rates(n: int, t_first: int | None, t_last: int | None, peak_per_bin: int) -> tuple[float, float, float]:
    duration_s = 0.0 if n == 0 else (t_last - t_first) * 1e-6
    mean = n / duration_s if duration_s > 0 else 0.0
    return duration_s, mean, peak_per_bin * (1e6 / BIN_US)


def info(path: str | Path, *, settings: ReaderSettings | None = None, verify: bool = False) -> InfoResult:
    """Summarize a store directory or any readable raw recording; ``verify``: read and check every
    chunk of a store (StoreError at the first problem)."""
    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").is_file():  # a ROS 2 bag is a folder too
        return _store_info(path, verify)
    if verify:
        raise StoreError(f"{path}: --verify checks event stores (NAME.zarr folders), not recordings")
    return _file_info(path, settings)


def _store_info(path: Path, verify: bool) -> InfoResult:
    s = open_store(path)
    verified = verify_store(s).line() if verify else None
    ms = s.ms_to_idx
    per_ms = np.diff(np.r_[ms, s.n_events]) if ms.size else np.zeros(0, np.int64)
    duration_s, mean, peak = _rates(s.n_events, s.t_first_us, s.t_last_us, int(per_ms.max(initial=0)))
    return InfoResult(str(path), "store", s.n_events, s.t_first_us, s.t_last_us, duration_s, mean, peak,
                      s.width, s.height, int(s.attrs.get("n_triggers", 0)), int(s.attrs.get("skipped", 0)),
                      dict(s.attrs.get("source_header", {})),
                      f"{s.attrs.get('source_name')} ({s.attrs.get('source_format')})",
                      "crc32c" if s.checksummed else "none", verified, s.attrs.get("geometry_source"),
                      int(s.attrs.get("reordered_events", 0)), int(s.attrs.get("max_back_step_us", 0)))


def _file_info(path: Path, settings: ReaderSettings | None) -> InfoResult:
    n = n_trig = peak = 0
    t_first = t_last = None
    carry_bin, carry_count = None, 0
    with open_reader(path, settings) as reader:
        for events, triggers in reader.chunks():
            n_trig += len(triggers)
            if not len(events):
                continue
            if t_first is None:
                t_first = int(events.t[0])
            n += len(events)
            t_last = int(events.t[-1])
            # Bins are monotonic, so runs of equal bin ids are the per-ms counts; the last run may
            # continue into the next chunk and is carried.
            bins = (events.t - t_first) // BIN_US
            cuts = np.flatnonzero(np.diff(bins)) + 1
            counts = np.diff(np.r_[0, cuts, bins.size])
            if carry_bin is not None and bins[0] == carry_bin:
                counts[0] += carry_count
            elif carry_bin is not None:
                peak = max(peak, carry_count)
            peak = max(peak, int(counts[:-1].max(initial=0)))
            carry_bin, carry_count = int(bins[-1]), int(counts[-1])
        peak = max(peak, carry_count)
        skipped = reader.stats.skipped
        duration_s, mean, peak_rate = _rates(n, t_first, t_last, peak)
        return InfoResult(str(path), reader.format_name, n, t_first, t_last, duration_s, mean, peak_rate,
                          reader.width, reader.height, n_trig, skipped, dict(reader.header),
                          geometry_source=reader.geometry_source,
                          reordered_events=reader.stats.reordered_events,
                          max_back_step_us=reader.stats.max_back_step_us)
