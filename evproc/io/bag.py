"""Opening ROS 1 and ROS 2 bags (events and ground truth both read them), through ``rosbags``.

What this adds to rosbags' ``AnyReader``:
- the storage is told by the files' magic bytes, never by a name: a ROS 2 bag folder whose
  ``metadata.yaml`` gives an empty or no ``storage_identifier`` (some recorders write
  ``storage_identifier: ""``), a folder with no metadata at all, and a bare ``.mcap`` / ``.db3``
  file under any name all open;
- messages are deserialised with rosbags' built-in types of the bag's ROS version plus the event
  messages shipped in ``evproc/io/msgs`` (``*/NAME.msg`` = ``PACKAGE/msg/NAME``), not with the
  definitions embedded in the bag: rosbags cannot parse the IDL some ROS 2 recorders embed, and
  its error then is the whole IDL text (1.5 kB). A reader that needs the bag's own layout checks
  the connection's digest against these types (:meth:`Bag.digest_mismatch`);
- every failure is one line that names the file and, where it helps, the topics found.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import yaml
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from evproc.errors import DecodeError, EvprocError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
"""First bytes of a ROS 1 bag (format 2.0)."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
"""First bytes of an MCAP file (ROS 2 storage plugin 'mcap')."""
SQLITE_MAGIC = b"SQLite format 3\x00"
"""First bytes of an SQLite 3 database (ROS 2 storage plugin 'sqlite3', ``.db3``)."""
MSG_DIR = Path(__file__).with_name("msgs")
"""Shipped message definitions: ``MSG_DIR/PACKAGE/NAME.msg`` defines ``PACKAGE/msg/NAME``."""
MAX_DETAIL = 160
"""Characters of a rosbags message quoted in an error, at most."""

_STORAGE_BY_MAGIC = {MCAP_MAGIC: ".mcap", SQLITE_MAGIC: ".db3"}  # keys of Reader2.STORAGE_PLUGINS


class BagTopic(NamedTuple):
    """One topic of a bag (all its connections together)."""

    topic: str
    msgtype: str
    msgcount: int
    digest: str
    """md5 (ROS 1) or RIHS01 type hash (ROS 2) the bag states for ``msgtype``, '' if none."""


def _magic(path: Path) -> bytes:
    with path.open("rb") as fh:
        return fh.read(16)


def storage_kind(path: Path) -> str | None:
    """'ros1', 'mcap' or 'sqlite3' for a bag file by its magic bytes; 'dir' for a ROS 2 bag folder."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file() or _storage_files(path):
            return "dir"
        return None
    head = _magic(path)
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "sqlite3"
    return None


def _storage_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and _magic(p).startswith((MCAP_MAGIC, SQLITE_MAGIC)))


def _detail(exc: BaseException) -> str:
    """The first line of an exception's message, shortened (never a multi-line schema dump)."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= MAX_DETAIL else text[: MAX_DETAIL - 3] + "..."


def _typestore(ros_version: int):
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    types = {}
    for msg in sorted(MSG_DIR.glob("*/*.msg")):
        types.update(get_types_from_msg(msg.read_text(), f"{msg.parent.name}/msg/{msg.stem}"))
    store.register(types)
    return store


class Bag:
    """An open bag: its topics, its messages in time order, and deserialisation. Use :func:`open_bag`."""

    def __init__(self, path: Path, storages: list, ros_version: int, error: type[EvprocError]) -> None:
        self.path = path
        self.ros_version = ros_version
        self._storages = storages  # opened rosbags readers, read one after another
        self._error = error
        self.typestore = _typestore(ros_version)
        topics: dict[str, BagTopic] = {}
        for storage in storages:
            for c in storage.connections:
                seen = topics.get(c.topic)
                count = (seen.msgcount if seen else 0) + int(c.msgcount or 0)
                topics[c.topic] = BagTopic(c.topic, c.msgtype, count, (seen.digest if seen else "") or c.digest or "")
        self.connections: list[BagTopic] = [topics[t] for t in sorted(topics)]

    def describe(self, topics: Sequence[BagTopic] | None = None) -> str:
        """``/a (pkg/msg/T, 12 msgs), /b (...)``: the topics on one line."""
        chosen = self.connections if topics is None else topics
        return ", ".join(f"{c.topic} ({c.msgtype}, {c.msgcount} msgs)" for c in chosen) or "no topics"

    def messages(self, connections: Sequence[BagTopic]) -> Iterator[tuple[BagTopic, int, bytes]]:
        """``(topic, receive_time_ns, raw)`` of the given topics, in the bag's time order."""
        wanted = {c.topic: c for c in connections}
        count = 0
        for storage in self._storages:
            conns = [c for c in storage.connections if c.topic in wanted]
            if not conns:
                continue
            it = storage.messages(connections=conns)
            while True:
                try:
                    conn, stamp_ns, raw = next(it)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - rosbags and its decompressors raise many kinds
                    raise self._error(f"{self.path}: cannot read past message {count} of "
                                      f"{', '.join(sorted(wanted))} (truncated or corrupt bag? {_detail(exc)})") from None
                count += 1
                yield wanted[conn.topic], int(stamp_ns), bytes(raw)

    def deserialize(self, raw: bytes, msgtype: str):
        """The message object (rosbags' dataclass) of ``raw``."""
        try:
            if self.ros_version == 1:
                return self.typestore.deserialize_ros1(raw, msgtype)
            return self.typestore.deserialize_cdr(raw, msgtype)
        except KeyError:
            raise self._error(f"{self.path}: no definition of message type {msgtype} "
                              f"(evproc knows the ROS built-in types and {', '.join(shipped_types())})") from None
        except Exception as exc:  # noqa: BLE001 - serde raises struct.error, IndexError, ValueError, ...
            raise self._error(f"{self.path}: a message does not deserialise as its type {msgtype} "
                              f"({_detail(exc)})") from None

    def digest_mismatch(self, topic: BagTopic) -> str | None:
        """Why the bag's digest of ``topic.msgtype`` differs from evproc's definition, or None."""
        if not topic.digest:
            return None
        try:
            mine = (self.typestore.generate_msgdef(topic.msgtype)[1] if self.ros_version == 1
                    else self.typestore.hash_rihs01(topic.msgtype))
        except Exception:  # noqa: BLE001 - a type evproc does not define: nothing to compare
            return None
        if mine == topic.digest:
            return None
        return f"the bag's {topic.msgtype} has digest {topic.digest}, the definition evproc ships has {mine}"

    def close(self) -> None:
        for storage in self._storages:
            try:
                storage.close()
            except Exception:  # noqa: BLE001 - closing a half-opened reader
                pass
        self._storages = []

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def shipped_types() -> list[str]:
    """Message types defined by the ``.msg`` files evproc ships."""
    return [f"{m.parent.name}/msg/{m.stem}" for m in sorted(MSG_DIR.glob("*/*.msg"))]


def _folder_storages(folder: Path, error: type[EvprocError]) -> list:
    """Readers of a ROS 2 bag folder: rosbags' own when the metadata names a known storage plugin,
    otherwise one storage reader per file, told by its magic bytes."""
    meta = folder / "metadata.yaml"
    info: dict = {}
    if meta.is_file():
        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information") or {}
        except (yaml.YAMLError, AttributeError, UnicodeDecodeError) as exc:
            raise error(f"{meta}: not a rosbag2 metadata file ({_detail(exc)})") from None
    if info.get("storage_identifier") in ("mcap", "sqlite3"):
        return [Reader2(folder)]
    if info.get("compression_mode") and str(info["compression_mode"]).lower() != "none":
        raise error(f"{meta}: names no storage plugin and its files are compressed "
                    f"({info.get('compression_format')!r}); decompress the bag first")
    names = info.get("relative_file_paths") or []
    files = [folder / Path(n).name for n in names] if names else _storage_files(folder)
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise error(f"{folder}: the bag's metadata lists files that are missing: {', '.join(missing)}")
    if not files:
        raise error(f"{folder}: no .mcap or .db3 storage file in this bag folder")
    return [_file_storage(f, error) for f in files]


def _file_storage(path: Path, error: type[EvprocError]):
    """rosbags' storage reader for one ROS 2 storage file, chosen by its magic, not its name."""
    head = _magic(path)
    suffix = next((s for magic, s in _STORAGE_BY_MAGIC.items() if head.startswith(magic)), None)
    if suffix is None:
        raise error(f"{path}: not an MCAP or SQLite 3 file (byte 0: {head!r})")
    return Reader2.STORAGE_PLUGINS[suffix](path)


def open_bag(path: str | Path, *, error: type[EvprocError] = DecodeError) -> Bag:
    """Open a ROS 1 ``.bag``, a ROS 2 bag folder, or a bare ``.mcap`` / ``.db3`` file.

    ``error`` is the :class:`EvprocError` subclass raised (one line) when it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: no such file or folder")
    kind = storage_kind(path)
    if kind is None:
        raise error(f"{path}: not a ROS bag (no ROS 1 bag, MCAP or SQLite 3 magic bytes, no rosbag2 metadata.yaml)")
    ros_version = 1 if kind == "ros1" else 2
    opened: list = []
    try:
        if kind == "ros1":
            storages = [Reader1(path)]
        elif kind == "dir":
            storages = _folder_storages(path, error)
        else:
            storages = [_file_storage(path, error)]
        for storage in storages:
            storage.open()
            opened.append(storage)
    except EvprocError:
        _close_all(opened)
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises ReaderError, OSError, sqlite3 errors, ...
        _close_all(opened)
        what = {"ros1": "ROS 1 bag", "dir": "ROS 2 bag", "mcap": "MCAP file", "sqlite3": "rosbag2 SQLite file"}[kind]
        raise error(f"{path}: cannot open this {what} (truncated or corrupt? {_detail(exc)})") from None
    return Bag(path, opened, ros_version, error)


def _close_all(storages: list) -> None:
    for storage in storages:
        try:
            storage.close()
        except Exception:  # noqa: BLE001
            pass
