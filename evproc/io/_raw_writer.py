"""What the Prophesee RAW/DAT writers share: the open file, the header, and input validation.

Each writer streams: ``write`` is called repeatedly with batches whose ``t`` never goes back, and
every batch is encoded and written at once, so memory is bounded by the batch, not the file.
Subclasses give the header entries and ``_encode``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import OutputError
from evproc.events import Events, Triggers
from evproc.io.raw_header import format_header


class RawWriter:
    """Base of the streaming writers; subclasses implement ``_encode_batch``."""

    max_width: int = 2048
    """Largest sensor width the format addresses, px."""
    max_height: int = 2048
    """Largest sensor height the format addresses, px."""
    header_end: bool = True
    """Whether the header is closed by ``% end``."""
    max_trigger_id: int | None = None
    """Largest external trigger channel the format carries (None: no triggers)."""

    def __init__(self, path: str | Path, *, width: int, height: int, header: dict[str, str] | None = None) -> None:
        if not (0 < width <= self.max_width and 0 < height <= self.max_height):
            raise OutputError(
                f"{path}: geometry {width}x{height} outside what {type(self).__name__} can address "
                f"({self.max_width}x{self.max_height})"
            )
        self.path = Path(path)
        self.width = int(width)
        self.height = int(height)
        self._last_t_us = -1
        self._pending = Triggers.empty()
        entries = dict(header or {})
        entries.update(self._format_entries())
        try:
            self._fh = self.path.open("wb")
        except OSError as exc:
            raise OutputError(f"{path}: cannot open for writing ({exc.strerror})") from exc
        self._fh.write(self._header_bytes(entries))

    def _format_entries(self) -> dict[str, str]:
        """Header entries the format requires (they override the caller's)."""
        raise NotImplementedError

    def _header_bytes(self, entries: dict[str, str]) -> bytes:
        return format_header(entries, end=self.header_end)

    def _check_events(self, events: Events) -> None:
        n = len(events)
        if n == 0:
            return
        t = events.t
        if int(t[0]) < max(self._last_t_us, 0) or (n > 1 and bool(np.any(t[1:] < t[:-1]))):
            raise OutputError(f"{self.path}: event t must be non-decreasing and >= 0 across writes")
        if int(events.x.max()) >= self.width or int(events.y.max()) >= self.height:
            raise OutputError(
                f"{self.path}: event coordinates up to x={int(events.x.max())}, y={int(events.y.max())} "
                f"outside the {self.width}x{self.height} geometry"
            )
        if int(events.p.max()) > 1:
            raise OutputError(f"{self.path}: polarity must be 0 or 1, got {int(events.p.max())}")

    def _check_triggers(self, triggers: Triggers) -> None:
        m = len(triggers)
        if m == 0:
            return
        if self.max_trigger_id is None:
            raise OutputError(f"{self.path}: {type(self).__name__} cannot carry external triggers")
        t = triggers.t
        if int(t[0]) < 0 or (m > 1 and bool(np.any(t[1:] < t[:-1]))):
            raise OutputError(f"{self.path}: trigger t must be non-decreasing and >= 0")
        if int(triggers.id.max()) > self.max_trigger_id or int(triggers.value.max()) > 1:
            raise OutputError(f"{self.path}: trigger id must be 0..{self.max_trigger_id} and value 0 or 1")

    def write(self, events: Events, triggers: Triggers | None = None) -> None:
        """Encode and write one batch (``t`` non-decreasing within and across calls).

        Triggers later than the batch's last event are held back until the next batch (or
        ``close``), so the stream stays time-ordered when triggers arrive ahead of events.
        """
        triggers = triggers if triggers is not None else Triggers.empty()
        self._check_events(events)
        self._check_triggers(triggers)
        if len(self._pending):
            if len(triggers) and int(triggers.t[0]) < int(self._pending.t[-1]):
                raise OutputError(f"{self.path}: trigger t must be non-decreasing across writes")
            triggers = Triggers.concatenate([self._pending, triggers])
        if len(triggers) and int(triggers.t[0]) < self._last_t_us:
            raise OutputError(f"{self.path}: trigger at t={int(triggers.t[0])} us is earlier than data already written")
        keep = int(np.searchsorted(triggers.t, events.t[-1], side="right")) if len(events) else 0
        self._pending = Triggers(triggers.t[keep:], triggers.id[keep:], triggers.value[keep:])
        now = Triggers(triggers.t[:keep], triggers.id[:keep], triggers.value[:keep])
        words = self._encode(self._prepare(events), now)
        if len(events):
            self._last_t_us = int(events.t[-1])
        self._fh.write(memoryview(np.ascontiguousarray(words)).cast("B"))

    def _prepare(self, events: Events) -> Events:
        """The batch as the encoder wants it (e.g. reordered within timestamps)."""
        return events

    def _encode(self, events: Events, triggers: Triggers) -> np.ndarray:
        """Encoded words/records for time-sorted events and triggers (triggers first at equal t)."""
        raise NotImplementedError

    def close(self) -> None:
        """Write the triggers still held back and close the file."""
        if self._fh.closed:
            return
        try:
            if len(self._pending):
                tail = self._encode(Events.empty(), self._pending)
                self._pending = Triggers.empty()
                self._fh.write(memoryview(np.ascontiguousarray(tail)).cast("B"))
        finally:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
