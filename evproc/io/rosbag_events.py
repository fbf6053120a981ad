"""Events from ROS 1 and ROS 2 bags: one camera topic streamed as ``(Events, Triggers)`` chunks.

Message types (definitions shipped in ``evproc/io/msgs``, opened through :mod:`evproc.io.bag`):
``event_camera_msgs/msg/EventPacket`` (metavision_driver, libcaer_driver) with encodings ``evt3``,
``mono`` and ``libcaer_cmp``; ``dvs_msgs/msg/EventArray`` (rpg_dvs_ros) and
``prophesee_event_msgs/msg/EventArray`` (prophesee_ros_wrapper).

EVT 3.0 packets are one EVT 3.0 stream cut into messages (a packet may end inside a vector group;
time high, row and vector base carry over): their bytes are fed, in the bag's order, to the same
compiled word loop as a RAW file (``_evt3_kernel.decode_words``), whose state carries from packet
to packet, so what is decoded is what the concatenated bytes behind a RAW header decode to.
Messages are read one at a time and decoded events leave in batches of at most ``BATCH_EVENTS``, so
memory stays flat in the bag's size.

Time: ``t`` is what the messages carry, as us: the sensor clock for ``evt3`` (24-bit time plus
wraps) and ``mono`` (``time_base + dt``); ``time_base + t`` for ``libcaer_cmp`` (the driver's
sensor time since the epoch); the ROS time of each event for the EventArray types. Beside it, each
message that yields an event gives one row of the side table ``index/bag_t_us`` (its first
event's t) and ``index/bag_stamp_ns`` (its header stamp, ns of the ROS clock), which maps the
sensor clock onto the clock of the bag's other topics (GNSS fixes, poses): see docs/formats.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from evproc.errors import DecodeError
from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Triggers
from evproc.io import _evt3_kernel, bag_codecs
from evproc.io._holdback import Holdback
from evproc.io._raw_reader import RawWordReader
from evproc.io.bag import Bag, BagTopic, open_bag, storage_kind
from evproc.io.base import EventReader, ReaderSettings
from evproc.io.evt3 import Evt3Reader

EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
EVENT_ARRAYS = ("dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray")
EVENT_TYPES = (EVENT_PACKET, *EVENT_ARRAYS)
"""Message types read as events."""
ENCODINGS = ("evt3", "mono", "libcaer_cmp")
"""EventPacket encodings decoded."""
BATCH_EVENTS = 1 << 18
"""Most events per yielded batch (as the RAW readers), events."""
MAX_GEOMETRY = 2048
"""Coordinates decoded when the messages state no geometry (width = height = 0), px."""


class BagEventReader(EventReader):
    """Streams the event topic of a ROS bag (``ReaderSettings.topic`` picks one when there are several)."""

    format_name = "rosbag"
    supports_triggers = True
    supports_header = True
    supports_geometry = True

    def __init__(self, path, settings: ReaderSettings | None = None) -> None:
        super().__init__(path, settings)
        self._bag: Bag = open_bag(self.path)
        try:
            self._topic = self._choose_topic(self.settings.topic)
            first = self._first_message()
        except BaseException:
            self._bag.close()
            raise
        self._encoding = first.encoding
        # What the messages state (0 x 0: nothing); every message must say the same. ``_width`` and
        # ``_height`` are the decode geometry, which --geometry replaces (EventReader.use_geometry).
        self._msg_geometry = (int(first.width) or None, int(first.height) or None)
        if first.width and first.height:
            self._width, self._height = int(first.width), int(first.height)
            self._geometry_source = "message width/height"
        self._header = {"ros_topic": self._topic.topic, "ros_msgtype": self._topic.msgtype,
                        "ros_version": str(self._bag.ros_version), "encoding": self._encoding,
                        "frame_id": first.frame_id}
        self._stamp_t: list[int] = []
        self._stamp_ns: list[int] = []
        self._last_t: int | None = None  # last event time handed out by the word loops, us

    @classmethod
    def sniff(cls, path: Path, head: bytes) -> bool:
        return storage_kind(path) is not None

    @property
    def header(self) -> dict[str, str]:
        return dict(self._header)

    # -- topic and first message --------------------------------------------------------------

    def _choose_topic(self, wanted: str | None) -> BagTopic:
        bag = self._bag
        events = [c for c in bag.connections if c.msgtype in EVENT_TYPES]
        if wanted is not None:
            named = [c for c in bag.connections if c.topic == wanted]
            if not named:
                raise DecodeError(f"{self.path}: no topic {wanted!r}; topics: {bag.describe()}")
            if named[0].msgtype not in EVENT_TYPES:
                raise DecodeError(f"{self.path}: topic {wanted} is {named[0].msgtype}, not an event message "
                                  f"({', '.join(EVENT_TYPES)})")
            events = named
        elif not events:
            raise DecodeError(f"{self.path}: no event topic (evproc reads {', '.join(EVENT_TYPES)}); "
                              f"topics: {bag.describe()}")
        elif len(events) > 1:
            raise DecodeError(f"{self.path}: {len(events)} event topics, one store each: pass --topic "
                              f"(topic=...) one of {bag.describe(events)}")
        topic = events[0]
        why = bag.digest_mismatch(topic)
        if why:
            raise DecodeError(f"{self.path}: topic {topic.topic}: {why}; evproc cannot decode this layout")
        return topic

    def _first_message(self):
        for _, _, raw in self._bag.messages([self._topic]):
            return self._summary(raw, 0)
        raise DecodeError(f"{self.path}: topic {self._topic.topic} ({self._topic.msgtype}) has no messages")

    def _summary(self, raw: bytes, index: int):
        """``(encoding, width, height, frame_id)`` of a message, the encoding checked."""
        if self._topic.msgtype == EVENT_PACKET:
            msg = self._bag.deserialize(raw, EVENT_PACKET)
            if msg.encoding not in ENCODINGS:
                raise DecodeError(f"{self.path}: topic {self._topic.topic} message {index}: EventPacket encoding "
                                  f"{msg.encoding!r} is not one evproc decodes ({', '.join(ENCODINGS)})")
            return _Summary(msg.encoding, int(msg.width), int(msg.height), str(msg.header.frame_id))
        try:
            _, width, height, *_ = bag_codecs.parse_event_array(raw, self._bag.ros_version)
        except bag_codecs.ArrayLayoutError as exc:
            raise DecodeError(f"{self.path}: topic {self._topic.topic} message {index} is not a "
                              f"{self._topic.msgtype} ({exc})") from None
        return _Summary("event_array", int(width), int(height), "")

    # -- streaming ---------------------------------------------------------------------------

    def take_index(self) -> dict[str, np.ndarray]:
        rows = {"bag_t_us": np.asarray(self._stamp_t, dtype=np.int64),
                "bag_stamp_ns": np.asarray(self._stamp_ns, dtype=np.int64)}
        self._stamp_t, self._stamp_ns = [], []
        return rows

    def _where(self, index: int, stamp_ns: int) -> str:
        return (f"{self.path}: topic {self._topic.topic} message {index} (header stamp "
                f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d} s)")

    def chunks(self) -> Iterator[tuple[Events, Triggers]]:
        if self._topic.msgtype == EVENT_PACKET and self._encoding in ("evt3", "libcaer_cmp"):
            yield from self._words()
        else:
            yield from self._arrays()

    def _geometry(self) -> tuple[int, int]:
        return self._width or MAX_GEOMETRY, self._height or MAX_GEOMETRY

    def _check_message(self, index: int, stamp_ns: int, encoding: str, width: int, height: int) -> None:
        if encoding != self._encoding:
            raise DecodeError(f"{self._where(index, stamp_ns)}: encoding {encoding!r} after {self._encoding!r}")
        if (int(width) or None, int(height) or None) != self._msg_geometry:
            w, h = self._msg_geometry
            raise DecodeError(f"{self._where(index, stamp_ns)}: geometry {width}x{height} after "
                              f"{w or 0}x{h or 0} px")

    def _packets(self) -> Iterator[tuple[int, int, object]]:
        """``(index, header_stamp_ns, EventPacket)`` in the bag's order, each checked against the first."""
        for index, (_, _, raw) in enumerate(self._bag.messages([self._topic])):
            msg = self._bag.deserialize(raw, EVENT_PACKET)
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self._check_message(index, stamp_ns, msg.encoding, msg.width, msg.height)
            yield index, stamp_ns, msg

    # The RAW readers' wording of EVT 3.0 errors (Evt3Reader._describe reads these two).
    _geometry_text = RawWordReader._geometry_text
    _beyond_window_text = RawWordReader._beyond_window_text

    def _packet_words(self, skip: bool) -> Iterator[tuple[int, int, object, np.ndarray]]:
        """``(index, stamp_ns, packet, 16-bit words)``; an odd byte at a packet's end starts the next one's first word."""
        carry = np.empty(0, np.uint8)
        for index, stamp_ns, msg in self._packets():
            if msg.is_bigendian:
                raise DecodeError(f"{self._where(index, stamp_ns)}: is_bigendian is set; {self._encoding} "
                                  "words are little-endian")
            # A fresh, writable copy: the kernel's cached compilation is for writable word arrays
            # (as the RAW readers' buffers); a read-only view of the message compiled a second one.
            data = np.concatenate([carry, np.asarray(msg.events, dtype=np.uint8)])
            usable = data.size - data.size % 2
            carry = data[usable:]
            yield index, stamp_ns, msg, data[:usable].view("<u2")
        if carry.size:
            what = f"{self._encoding} events end with an odd byte (half a 16-bit word)"
            if not skip:
                raise DecodeError(f"{self.path}: topic {self._topic.topic}: {what}")
            self.stats.skipped_words += 1
            self._note(what)

    def _words(self) -> Iterator[tuple[Events, Triggers]]:
        """EVT 3.0 or libcaer_cmp packets through their compiled word loops, state carried."""
        width, height = self._geometry()
        skip = self.settings.on_corrupt == "skip"
        if self._encoding == "evt3":
            yield from self._evt3_words(width, height, skip)
            return
        state = bag_codecs.new_cmp_state()
        counters = _evt3_kernel.new_counters()
        out = _Batch(BATCH_EVENTS + bag_codecs.CMP_MAX_EVENTS)
        for index, stamp_ns, msg, words in self._packet_words(skip):
            state[bag_codecs.CMP_HIGH] = state[bag_codecs.CMP_LOW] = 0
            first = out.n
            pos = 0
            while pos < words.size:
                counters[:] = _evt3_kernel.new_counters()
                pos, n, err = bag_codecs.decode_libcaer_cmp(
                    words, pos, state, msg.time_base // 1000, width, height, skip, out.t[out.n:],
                    out.x[out.n:], out.y[out.n:], out.p[out.n:], counters)
                self._account(counters, index, stamp_ns)
                if err:
                    raise DecodeError(f"{self._where(index, stamp_ns)}: "
                                      f"{_describe_cmp(int(err), int(words[pos]), state, width, height)} at byte "
                                      f"{2 * pos} of its events (packets out of order, or corrupt?)")
                self._check_order(out.t[out.n : out.n + n], out.last_t if out.n else self._last_t, index, stamp_ns)
                if first == out.n and n:
                    self._stamp(int(out.t[out.n]), stamp_ns)
                out.n += n
                if pos < words.size:  # an output filled up: hand the batch on, continue in a fresh one
                    yield from self._flush(out)
                    first = out.n
            if out.n >= BATCH_EVENTS // 2:
                yield from self._flush(out)
        yield from self._flush(out)

    def _evt3_words(self, width: int, height: int, skip: bool) -> Iterator[tuple[Events, Triggers]]:
        """EVT 3.0 packets as one stream, with the RAW readers' time policy (docs/formats.md): the
        kernel's state and the look-back (``evproc.io._holdback``) carry across packets."""
        s = self.settings
        state = _evt3_kernel.new_state(window_us=s.reorder_window_us, max_jump_us=s.max_time_jump_us)
        counters = _evt3_kernel.new_counters()
        slack = _evt3_kernel.VECTOR_MAX_EVENTS
        hold = Holdback(None, BATCH_EVENTS + slack, s.reorder_window_us, 4 * (slack + 1), BATCH_EVENTS)
        tr_cap = BATCH_EVENTS // 16
        for index, stamp_ns, _, words in self._packet_words(skip):
            stamped = False
            pos = 0
            while pos < words.size:
                ev_t, ev_x, ev_y, ev_p = hold.views()
                tr_t, tr_id, tr_value = np.empty(tr_cap, T_DTYPE), np.empty(tr_cap, P_DTYPE), np.empty(tr_cap, P_DTYPE)
                counters[:] = _evt3_kernel.new_counters()
                state[_evt3_kernel.S_WINDOW_US] = hold.window(int(state[_evt3_kernel.S_T_EMITTED]))
                pos, n, m, err = _evt3_kernel.decode_words(words, pos, state, width, height, skip, ev_t, ev_x, ev_y,
                                                           ev_p, tr_t, tr_id, tr_value, counters)
                self._account(counters, index, stamp_ns)
                if err:
                    what = Evt3Reader._describe(self, int(err), int(words[pos]), state, counters, width, height)
                    raise DecodeError(f"{self._where(index, stamp_ns)}: {what} at byte {2 * pos} of its "
                                      "events (packets out of order, or corrupt?)")
                if n and not stamped:
                    self._stamp(int(ev_t[0]), stamp_ns)
                    stamped = True
                yield from hold.release(n, Triggers(tr_t[:m], tr_id[:m], tr_value[:m]),
                                        counters[_evt3_kernel.C_REORDERED] > 0,
                                        int(state[_evt3_kernel.S_T_EMITTED]))
        yield from hold.flush()

    def _flush(self, out: "_Batch") -> Iterator[tuple[Events, Triggers]]:
        if out.n or out.m:
            self._last_t = int(out.t[out.n - 1]) if out.n else self._last_t
            yield out.take()

    def _stamp(self, t_us: int, stamp_ns: int) -> None:
        self._stamp_t.append(t_us)
        self._stamp_ns.append(stamp_ns)

    def _note(self, text: str) -> None:
        if len(self.stats.notes) < 5:
            self.stats.notes.append(text)

    def _account(self, counters: np.ndarray, index: int, stamp_ns: int) -> None:
        if counters[0]:
            self.stats.skipped_words += int(counters[0])
            self._note(f"{self._where(index, stamp_ns)}: skipped {int(counters[0])} corrupt word(s), the first "
                       f"at byte {2 * int(counters[2])} of its events")
        self.stats.skipped_events += int(counters[_evt3_kernel.C_DROPPED_EVENTS])
        self.stats.reordered_events += int(counters[_evt3_kernel.C_REORDERED])
        self.stats.max_back_step_us = max(self.stats.max_back_step_us, int(counters[_evt3_kernel.C_MAX_BACK_US]))

    def _check_order(self, t: np.ndarray, t_before: int | None, index: int, stamp_ns: int) -> None:
        """Refuse events that go back in time (checked per message, so the error can name it)."""
        if not t.size:
            return
        back = bool(np.any(t[1:] < t[:-1])) or (t_before is not None and int(t[0]) < t_before)
        if back:
            raise DecodeError(f"{self._where(index, stamp_ns)}: event time goes back (first t={int(t[0])} us, "
                              f"previous t={t_before} us): packets out of order")

    def _arrays(self) -> Iterator[tuple[Events, Triggers]]:
        """mono packets and EventArray messages: vectorised per message, batched."""
        parts: list[tuple[np.ndarray, ...]] = []
        held = 0
        last_t: int | None = None
        mono = self._topic.msgtype == EVENT_PACKET
        messages = self._packets() if mono else self._array_messages()
        for index, stamp_ns, msg in messages:
            if mono:
                payload = np.frombuffer(bytes(msg.events), dtype=np.uint8)
                if payload.size % 8:
                    raise DecodeError(f"{self._where(index, stamp_ns)}: {payload.size} bytes of mono events are "
                                      "not whole 8-byte words")
                t, x, y, p = bag_codecs.decode_mono(payload, msg.time_base, bool(msg.is_bigendian))
            else:
                t, x, y, p = msg
            if self.settings.on_corrupt == "skip" and t.size:
                t, x, y, p = self._drop_backwards(t, x, y, p, last_t)
            self._check_order(t, last_t, index, stamp_ns)
            if not t.size:
                continue
            self._stamp(int(t[0]), stamp_ns)
            last_t = int(t[-1])
            parts.append((t, x, y, p))
            held += t.size
            if held >= BATCH_EVENTS:
                yield _join(parts)
                parts, held = [], 0
        if parts:
            yield _join(parts)

    def _drop_backwards(self, t, x, y, p, last_t):
        """With on_corrupt='skip': keep the events at or after the running maximum time, count the rest."""
        running = np.maximum.accumulate(np.concatenate([[last_t if last_t is not None else t[0]], t]))[1:]
        keep = t >= running
        if not keep.all():
            self.stats.skipped_events += int((~keep).sum())
            self._note(f"{self.path}: topic {self._topic.topic}: skipped {int((~keep).sum())} event(s) "
                       "that go back in time")
        return t[keep], x[keep], y[keep], p[keep]

    def _array_messages(self) -> Iterator[tuple[int, int, tuple[np.ndarray, ...]]]:
        for index, (_, _, raw) in enumerate(self._bag.messages([self._topic])):
            try:
                stamp_ns, width, height, t, x, y, p = bag_codecs.parse_event_array(raw, self._bag.ros_version)
            except bag_codecs.ArrayLayoutError as exc:
                raise DecodeError(f"{self.path}: topic {self._topic.topic} message {index} is not a "
                                  f"{self._topic.msgtype} ({exc})") from None
            self._check_message(index, stamp_ns, "event_array", width, height)
            yield index, stamp_ns, (t, x, y, p)

    def close(self) -> None:
        self._bag.close()


class _Summary(NamedTuple):
    """What the first message says about the topic."""

    encoding: str
    width: int
    height: int
    frame_id: str


class _Batch:
    """Output arrays that the word loops fill across packets; ``take`` hands them out and starts fresh."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._fresh()

    def _fresh(self) -> None:
        c = self.capacity
        self.t, self.x, self.y, self.p = (np.empty(c, T_DTYPE), np.empty(c, XY_DTYPE), np.empty(c, XY_DTYPE),
                                          np.empty(c, P_DTYPE))
        self.tr_t, self.tr_id, self.tr_value = np.empty(c // 16, T_DTYPE), np.empty(c // 16, P_DTYPE), \
            np.empty(c // 16, P_DTYPE)
        self.n = self.m = 0

    @property
    def last_t(self) -> int:
        return int(self.t[self.n - 1])

    def take(self) -> tuple[Events, Triggers]:
        n, m = self.n, self.m
        batch = (Events(self.t[:n], self.x[:n], self.y[:n], self.p[:n]),
                 Triggers(self.tr_t[:m], self.tr_id[:m], self.tr_value[:m]))
        self._fresh()
        return batch


def _join(parts: list[tuple[np.ndarray, ...]]) -> tuple[Events, Triggers]:
    t, x, y, p = (np.concatenate([part[k] for part in parts]) for k in range(4))
    return Events(t, x, y, p), Triggers.empty()


def _describe_cmp(err: int, word: int, state: np.ndarray, width: int, height: int) -> str:
    if err == bag_codecs.ERR_UNKNOWN_TYPE:
        return f"libcaer_cmp word type 0x{word >> 12:X} that the encoder does not write (word 0x{word:04X})"
    return (f"event at column x={int(state[bag_codecs.CMP_X])} outside the {width}x{height} geometry the "
            "messages state")
