"""Format detection by content (never by extension) and the registry of every reader.

Readers are imported inside :func:`reader_classes` so that a reader module that has not landed
yet (or lacks an optional decoder package) drops out of the registry instead of breaking the
others. The order matters only for speed: each file must be claimed by exactly one reader.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from evproc.errors import DecodeError, FormatNotRecognizedError
from evproc.io.base import EventReader, ReaderSettings

SNIFF_BYTES = 64 * 1024
"""Bytes of the file head handed to each reader's ``sniff``, B."""

_REGISTRY: tuple[tuple[str, str], ...] = (
    ("evproc.io.evt3", "Evt3Reader"),
    ("evproc.io.evt2", "Evt2Reader"),
    ("evproc.io.dat", "DatReader"),
    ("evproc.io.hdf5", "DsecHdf5Reader"),
    ("evproc.io.hdf5", "PropheseeHdf5Reader"),
    ("evproc.io.aedat4", "Aedat4Reader"),
    ("evproc.io.npy", "NpyReader"),
    ("evproc.io.text", "TextReader"),
)


def reader_classes() -> list[type[EventReader]]:
    """Every reader whose module is importable, in sniffing order."""
    classes = []
    for module_name, class_name in _REGISTRY:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            # Only a missing reader module drops out; a broken import inside it is a real bug.
            if exc.name != module_name:
                raise
            continue
        classes.append(getattr(module, class_name))
    return classes


def _head(path: Path) -> bytes:
    if not path.exists():
        raise DecodeError(f"{path}: no such file")
    if path.is_dir():
        raise FormatNotRecognizedError(f"{path}: is a directory, not an event file (an evproc store? use open_store)")
    with path.open("rb") as fh:
        head = fh.read(SNIFF_BYTES)
    if not head:
        raise FormatNotRecognizedError(f"{path}: file is empty (0 bytes), no events to read")
    return head


def detect_reader(path: str | Path) -> type[EventReader]:
    """The reader class that claims ``path`` (FormatNotRecognizedError naming the file otherwise)."""
    path = Path(path)
    head = _head(path)
    for cls in reader_classes():
        if cls.sniff(path, head):
            return cls
    known = ", ".join(cls.format_name for cls in reader_classes())
    raise FormatNotRecognizedError(f"{path}: not a recognised event file (byte 0: {head[:16]!r}; known: {known})")


def sniff_format(path: str | Path) -> str:
    """The ``format_name`` of the reader that claims ``path``."""
    return detect_reader(path).format_name


def open_reader(path: str | Path, settings: ReaderSettings | None = None) -> EventReader:
    """Open ``path`` with the reader its content calls for."""
    return detect_reader(path)(Path(path), settings)
