"""Streaming Prophesee DAT (Event2d, ``% Version 2``) writer (layout in ``evproc.io.dat``).

Records carry ``t mod 2**32``; readers count a wrap when ``t`` drops by at least 2**31, so a gap of
2**31 us (35.8 min) or more between consecutive events cannot be represented and is refused.
Encoding is plain numpy (no state beyond the last timestamp).
"""

from __future__ import annotations

import numpy as np

from evproc.errors import OutputError
from evproc.events import Events, Triggers
from evproc.io._raw_writer import RawWriter

EVENT_TYPE_CD = 0x0C
"""Event type byte of Event2d (CD) records, as Metavision writes it."""
_MAX_GAP_US = 1 << 31


class DatWriter(RawWriter):
    """Write events as a Prophesee DAT Event2d file: ``with DatWriter(path, width=, height=) as w: w.write(ev)``."""

    max_width = 1 << 14
    max_height = 1 << 14
    header_end = False

    def _format_entries(self) -> dict[str, str]:
        return {"Version": "2", "Width": str(self.width), "Height": str(self.height)}

    def _header_bytes(self, entries: dict[str, str]) -> bytes:
        lines = {"Data": "file containing Event2D events."}
        lines.update(entries)
        return super()._header_bytes(lines) + bytes([EVENT_TYPE_CD, 8])

    def _encode(self, events: Events, triggers: Triggers) -> np.ndarray:
        if not len(events):
            return np.empty(0, "<u8")
        t = events.t
        prev = self._last_t_us if self._last_t_us >= 0 else int(t[0])
        if int(t[0]) - prev >= _MAX_GAP_US or (len(t) > 1 and int(np.max(np.diff(t))) >= _MAX_GAP_US):
            raise OutputError(f"{self.path}: a gap of >= 2**31 us between events cannot be written to DAT")
        data = (
            events.x.astype(np.uint64)
            | (events.y.astype(np.uint64) << np.uint64(14))
            | (events.p.astype(np.uint64) << np.uint64(28))
        )
        return (t.astype(np.uint64) & np.uint64(0xFFFFFFFF)) | (data << np.uint64(32))
