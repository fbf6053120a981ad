"""Format detection by content (never by extension) and the registry of every reader.

Detection imports only the reader modules whose magic bytes the file starts with (h5py and
hdf5plugin, for one, load only for an HDF5 file), so opening a RAW file imports no other format.
A reader module that has not landed yet (or lacks an optional decoder package) drops out of the
registry instead of breaking the others. The order matters only for speed: each file must be
claimed by exactly one reader.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from evproc.errors import DecodeError, FormatNotRecognizedError
from evproc.io.base import EventReader, ReaderSettings

SNIFF_BYTES = 64 * 1024
"""Bytes of the file head handed to each reader's ``sniff``, B."""

_REGISTRY: tuple[tuple[str, str, bytes | tuple[bytes, ...]], ...] = (
    # (module, class, magic): every file the class claims starts with ``magic`` (b"": any file;
    # a tuple: any of them).
    ("evproc.io.evt3", "Evt3Reader", b"%"),  # RAW and DAT headers are '% key value' lines from byte 0
    ("evproc.io.evt2", "Evt2Reader", b"%"),
    ("evproc.io.dat", "DatReader", b"%"),
    ("evproc.io.hdf5", "DsecHdf5Reader", b"\x89HDF\r\n\x1a\n"),
    ("evproc.io.hdf5", "PropheseeHdf5Reader", b"\x89HDF\r\n\x1a\n"),
    ("evproc.io.aedat4", "Aedat4Reader", b"#!AER-DAT4.0\r\n"),
    ("evproc.io.npy", "NpyReader", b"\x93NUMPY"),
    # ROS 1 bag, ROS 2 mcap and sqlite3 storage files (a ROS 2 bag folder: see detect_reader)
    ("evproc.io.rosbag_events", "BagEventReader", (b"#ROSBAG V2.0\n", b"\x89MCAP0\r\n", b"SQLite format 3\x00")),
    ("evproc.io.text", "TextReader", b""),
)


def _load(module_name: str, class_name: str) -> type[EventReader] | None:
    """The reader class, importing its module on first use (None if the module is missing)."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        # Only a missing reader module drops out; a broken import inside it is a real bug.
        if exc.name != module_name:
            raise
        return None
    return getattr(module, class_name)


def reader_classes() -> list[type[EventReader]]:
    """Every reader whose module is importable, in sniffing order (imports them all)."""
    return [cls for cls in (_load(m, c) for m, c, _ in _REGISTRY) if cls is not None]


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
    if path.is_dir():  # a ROS 2 bag is a folder (metadata.yaml and its storage files)
        cls = _load("evproc.io.rosbag_events", "BagEventReader")
        if cls is not None and cls.sniff(path, b""):
            return cls
    head = _head(path)
    for module_name, class_name, magic in _REGISTRY:
        if head.startswith(magic):
            cls = _load(module_name, class_name)
            if cls is not None and cls.sniff(path, head):
                return cls
    known = ", ".join(cls.format_name for cls in reader_classes())
    raise FormatNotRecognizedError(f"{path}: not a recognised event file (byte 0: {head[:16]!r}; known: {known})")


def sniff_format(path: str | Path) -> str:
    """The ``format_name`` of the reader that claims ``path``."""
    return detect_reader(path).format_name


def open_reader(path: str | Path, settings: ReaderSettings | None = None) -> EventReader:
    """Open ``path`` with the reader its content calls for."""
    return detect_reader(path)(Path(path), settings)
