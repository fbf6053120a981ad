"""The ``% key value`` text header of Prophesee RAW (EVT 2.0 / 3.0) and DAT files.

A header is a run of lines that start with ``%`` at the very beginning of the file, optionally
closed by ``% end`` (Metavision >= 2 writes it; DAT files and older RAW files do not). Without
``% end`` the header stops at the first line that does not start with ``%`` or is not text: the
binary payload follows immediately. Geometry comes from ``format`` (``EVT3;height=720;width=1280``),
``geometry`` (``1280x720``) or ``Width``/``Height`` (DAT); a header that lies about it is caught
later, when decoded coordinates exceed it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from evproc.errors import DecodeError, OutputError

MAX_HEADER_BYTES = 1 << 20
"""Longest header accepted, B (real ones are a few hundred bytes)."""

_LINE_MAX_BYTES = 4096
_TEXT_BYTES = bytes(range(0x20, 0x7F)) + b"\t\r"
_GEOMETRY_RE = re.compile(r"^\s*(\d+)\s*x\s*(\d+)\s*$")


@dataclass(frozen=True)
class RawHeader:
    """A parsed header and where the binary payload starts."""

    entries: dict[str, str]
    """Header keys and values in file order (a repeated key keeps its last value)."""
    data_offset: int
    """Byte offset of the first payload byte, B."""
    width: int | None
    """Sensor width the header states, px."""
    height: int | None
    """Sensor height the header states, px."""
    encoding: str | None
    """'evt3', 'evt2', 'evt21', ... from ``format``/``evt`` keys; None if the header does not say."""
    geometry_source: str | None = None
    """Which line stated the geometry ('header format line', ...); None if none did."""


def _is_text(line: bytes) -> bool:
    return not line.translate(None, _TEXT_BYTES)


MAX_SENSOR_PX = 1 << 16
"""Largest sensor width or height a header may state, px (event coordinates are uint16)."""


def _geometry(entries: dict[str, str]) -> tuple[int | None, int | None, str | None]:
    width = height = None
    source = None
    fmt = entries.get("format", "")
    for option in fmt.split(";")[1:]:
        key, _, value = option.partition("=")
        if key.strip() == "width" and value.strip().isdigit():
            width = int(value)
        elif key.strip() == "height" and value.strip().isdigit():
            height = int(value)
    if width is not None or height is not None:
        source = "header format line"
    match = _GEOMETRY_RE.match(entries.get("geometry", ""))
    if match and width is None and height is None:
        width, height = int(match.group(1)), int(match.group(2))
        source = "header geometry line"
    for key, current in (("Width", width), ("Height", height)):
        value = entries.get(key, entries.get(key.lower(), "")).strip()
        if current is None and value.isdigit():
            source = source or "header Width/Height lines"
            if key == "Width":
                width = int(value)
            else:
                height = int(value)
    return width, height, source


def _encoding(entries: dict[str, str]) -> str | None:
    fmt = entries.get("format", "").split(";")[0].strip().lower()
    if fmt.startswith("evt"):
        return fmt.replace(".", "")
    evt = entries.get("evt", "").strip()
    if evt:
        return "evt" + evt.replace(".0", "").replace(".", "")
    return None


def parse_header(head: bytes) -> RawHeader:
    """Parse the header at the start of ``head`` (the first bytes of a file)."""
    entries: dict[str, str] = {}
    pos = 0
    while pos < len(head) and head[pos : pos + 1] == b"%":
        end = head.find(b"\n", pos, pos + _LINE_MAX_BYTES)
        if end < 0 or not _is_text(head[pos:end]):
            break  # a '%' byte that starts binary payload, not a header line
        line = head[pos + 1 : end].decode("ascii").strip()
        pos = end + 1
        if line == "end":
            break
        key, _, value = line.partition(" ")
        if key:
            entries[key] = value.strip()
    width, height, source = _geometry(entries)
    for name, value in (("width", width), ("height", height)):
        # Coordinates are uint16 everywhere (EVT 2/3 carry 11-14 bits): anything larger is a lie.
        if value is not None and not 0 < value <= MAX_SENSOR_PX:
            raise DecodeError(f"header states sensor {name} {value}, outside 1..{MAX_SENSOR_PX} px")
    return RawHeader(entries, pos, width, height, _encoding(entries), source)


def read_header(path: Path) -> RawHeader:
    """Read and parse the header of the file at ``path`` (DecodeError if it is missing or empty)."""
    try:
        with path.open("rb") as fh:
            head = fh.read(64 * 1024)
            if not head:
                raise DecodeError(f"{path}: file is empty (0 bytes), no events to read")
            header = parse_header(head)
            # A header longer than the first read: re-read just enough (rare; limited).
            while header.data_offset >= len(head) - _LINE_MAX_BYTES and len(head) < MAX_HEADER_BYTES:
                more = fh.read(64 * 1024)
                if not more:
                    break
                head += more
                header = parse_header(head)
    except IsADirectoryError as exc:
        raise DecodeError(f"{path}: is a directory, not a RAW/DAT file") from exc
    except FileNotFoundError as exc:
        raise DecodeError(f"{path}: no such file") from exc
    return header


def format_header(entries: dict[str, str], *, end: bool = True) -> bytes:
    """``% key value`` lines for ``entries``, closed by ``% end`` if ``end`` (Metavision RAW; DAT has none)."""
    lines = []
    for key, value in entries.items():
        text = f"{key} {value}".strip()
        if not key or " " in key or "\n" in text or "\r" in text or not _is_text(text.encode("ascii", "replace")):
            raise OutputError(f"header entry {key!r}: keys must be one word and values one printable ASCII line")
        lines.append(f"% {text}\n")
    if end:
        lines.append("% end\n")
    return "".join(lines).encode("ascii")
