"""The reader interface every event-file format implements (zarr v3 ``abc/store.py`` style).

A reader streams a file in bounded memory as ``(Events, Triggers)`` chunks. Capability flags
tell callers what a format can carry; ``tests/io/conformance.py`` holds the one conformance
test class that every format's reader test subclasses.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from evproc.events import Events, Triggers

OnCorrupt = Literal["error", "skip"]


@dataclass(frozen=True)
class ReaderSettings:
    """How a reader streams and what it does with data it cannot decode."""

    chunk_bytes: int = 64 * 1024 * 1024
    """Bytes of the source read per step (bounds memory), B."""
    on_corrupt: OnCorrupt = "error"
    """'error': raise DecodeError naming file and byte offset; 'skip': skip and count."""
    reorder_window_us: int = 1000
    """Most an event may lie behind the latest one and still be sorted into place (stably), us.
    Real cameras step back a few us around vector groups and time-high steps (11 us seen on a
    Gen4.1); what lies further back is refused (or dropped with 'skip'). The reader holds the
    last this-many us of events back until later ones cannot precede them."""
    max_time_jump_us: int = 1_000_000
    """A time word (or DAT record) that steps back more than this is corruption, us: no camera's
    clock does (24/28/32-bit wraps are counted separately)."""
    decode_threads: int = 1
    """Threads of the EVT 3.0 word decoder: 1, or 2 (a second thread decodes ahead from a predicted
    state, checked when the first arrives; ~1.5x the events per second on two idle cores and up
    to ~60 MiB more memory; ``evproc ingest`` keeps 1, its compression uses the second core)."""
    topic: str | None = None
    """ROS bags only: the event topic to read (None: the bag's only event topic)."""


@dataclass
class ReaderStats:
    """What a reader met while decoding; filled as chunks are read."""

    skipped_words: int = 0
    """Words/records skipped as corrupt (only with on_corrupt='skip')."""
    skipped_events: int = 0
    """Decoded events dropped because they were invalid (e.g. outside the geometry)."""
    reordered_events: int = 0
    """Events (and triggers) that lay behind a later one in the file and were sorted into place."""
    max_back_step_us: int = 0
    """The largest such step back, us."""
    notes: list[str] = field(default_factory=list)
    """Human-readable notes on what was skipped and where (first few)."""

    @property
    def skipped(self) -> int:
        """Everything skipped: corrupt words/records plus invalid events."""
        return self.skipped_words + self.skipped_events


class EventReader(abc.ABC):
    """Streams one event file. Subclasses set the class flags and implement the methods."""

    format_name: ClassVar[str]
    """Short name stored in the store attributes, e.g. 'evt3', 'evt2', 'dat', 'hdf5-dsec'."""
    supports_triggers: ClassVar[bool] = False
    """Whether the format can carry external trigger events."""
    supports_header: ClassVar[bool] = False
    """Whether the format has a key/value header (``% key value`` lines)."""
    supports_geometry: ClassVar[bool] = False
    """Whether the file states the sensor width and height."""
    verifies_events: ClassVar[bool] = False
    """Whether the decoder itself refuses (or skips and counts) every event whose t is below the
    previous event's, whose x/y lie outside ``width`` x ``height``, or whose p is not 0/1, so that
    what it yields or writes in place needs no second scan (``StoreWriter.commit(verified=True)``)."""

    def __init__(self, path: str | Path, settings: ReaderSettings | None = None) -> None:
        self.path = Path(path)
        self.settings = settings or ReaderSettings()
        if not 0 <= self.settings.reorder_window_us <= self.settings.max_time_jump_us:
            raise ValueError("ReaderSettings needs 0 <= reorder_window_us <= max_time_jump_us, got "
                             f"{self.settings.reorder_window_us} and {self.settings.max_time_jump_us}")
        if self.settings.decode_threads not in (1, 2):
            raise ValueError(f"ReaderSettings.decode_threads must be 1 or 2, got {self.settings.decode_threads!r}")
        self.stats = ReaderStats()
        self._width: int | None = None
        self._height: int | None = None
        self._geometry_source: str | None = None

    @classmethod
    @abc.abstractmethod
    def sniff(cls, path: Path, head: bytes) -> bool:
        """True if ``head`` (the first bytes of the file, up to 64 KiB) is this format."""

    @property
    def width(self) -> int | None:
        """Sensor width, px, if the file states it (a reader that reads it sets ``_width``)."""
        return self._width

    @property
    def height(self) -> int | None:
        """Sensor height, px, if the file states it (a reader that reads it sets ``_height``)."""
        return self._height

    @property
    def geometry_source(self) -> str | None:
        """Where ``width``/``height`` came from ('header format line', 'inferred from system_ID 48
        (SYSTEM_EVK3_GEN41)', 'flag --geometry', ...); None if the reader does not know them."""
        if self._geometry_source is None and self._width is not None:
            return "file"
        return self._geometry_source

    def use_geometry(self, width: int, height: int, source: str) -> None:
        """Decode with this sensor size (the user's ``--geometry``, which wins over an inferred one)."""
        self._width, self._height, self._geometry_source = int(width), int(height), source

    @property
    def header(self) -> dict[str, str]:
        """The file's header as key/value pairs (empty if the format has none)."""
        return {}

    @abc.abstractmethod
    def chunks(self) -> Iterator[tuple[Events, Triggers]]:
        """Yield decoded chunks in file order; ``t`` is non-decreasing across chunks."""

    def take_index(self) -> dict[str, np.ndarray]:
        """Side tables decoded since the last call, ``{name: (K,) int64}``, for the store's
        ``index/NAME`` (ROS bags: ``bag_t_us`` and ``bag_stamp_ns``); empty for other formats."""
        return {}

    def close(self) -> None:
        """Release file handles."""

    def __enter__(self) -> "EventReader":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
