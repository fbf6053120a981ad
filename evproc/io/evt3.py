"""Prophesee RAW EVT 3.0 reader (16-bit vectorized words), streaming, chunk-size independent.

The decoding rules are those of the Prophesee "EVT 3.0 Format" page (word types in the top 4 bits;
see ``evproc.io.evt3_writer`` for the layouts). Where a decoder has to decide, this one does:

- ``t = (wraps << 24) | (time_high << 12) | time_low`` us, with TIME_LOW combined with the CURRENT
  TIME_HIGH. An advancing TIME_HIGH starts its 4096 us period at TIME_LOW = 0 until the next
  TIME_LOW; an equal TIME_HIGH repeats nothing. A TIME_LOW lower than the previous one is NOT a
  carry into TIME_HIGH: the TIME_HIGH word that precedes it already carries the new period.
  (expelliarmus counts such a decrease as an extra ``time_low`` overflow and so runs 4096 us ahead
  per period change; evlib ignores the 24-bit wraps: ``tests/io/test_evt3.py`` records both.)
- A TIME_HIGH drop of >= 2048 (half its range) counts one 24-bit wrap (16.777216 s). Time may
  otherwise go back, as the format allows (see ``_evt3_kernel``): events behind the latest are
  kept and sorted into place (``ReaderSettings.reorder_window_us``); a TIME_HIGH more than
  ``ReaderSettings.max_time_jump_us`` back is corruption: DecodeError with the byte offset, or with
  ``on_corrupt='skip'`` the word is skipped and counted. Output ``t`` is always non-decreasing.
- Events and triggers before the first TIME_HIGH have no time (Metavision also waits for one) and
  are dropped, counted in ``stats.skipped_events``; likewise events before the first EVT_ADDR_Y.
- OTHERS, CONTINUED_4, CONTINUED_12 (IMU and other extensions) are skipped; undefined word types
  (0x1, 0x9, 0xB, 0xC, 0xD) are corruption. Coordinates beyond the header's geometry (a header
  that lies) are corruption too; an odd trailing byte is a truncated file.
"""

from __future__ import annotations

import numpy as np

from evproc.io import _evt3_kernel as kernel
from evproc.io._raw_reader import RawWordReader


class Evt3Reader(RawWordReader):
    """Stream a Prophesee EVT 3.0 RAW file as ``(Events, Triggers)`` chunks."""

    format_name = "evt3"
    encoding = "evt3"
    label = "EVT 3.0"
    word_bytes = 2
    max_events_per_word = kernel.VECTOR_MAX_EVENTS

    def _new_state(self) -> np.ndarray:
        return kernel.new_state(window_us=self.settings.reorder_window_us, max_jump_us=self.settings.max_time_jump_us)

    def _kernel(self, *args):
        return kernel.decode_words(*args)

    def _describe(self, err: int, word: int, state: np.ndarray, counters: np.ndarray, width: int,
                  height: int) -> str:
        kind = word >> 12
        if err == kernel.ERR_UNKNOWN_TYPE:
            return f"undefined EVT 3.0 word type 0x{kind:X} (word 0x{word:04X})"
        if err == kernel.ERR_TIME_BACKWARDS:
            now = (int(state[kernel.S_HIGH]) << 12) | int(state[kernel.S_LOW])
            back = now - ((word & 0xFFF) << 12)
            return (f"time jumps {back} us back (EVT_TIME_HIGH 0x{word & 0xFFF:03X} while the 24-bit time is "
                    f"0x{now:06X}), more than the {self.settings.max_time_jump_us} us a camera's clock can step back")
        if err == kernel.ERR_BEYOND_WINDOW:
            return self._beyond_window_text(counters)
        if err == kernel.ERR_Y_OUTSIDE:
            return f"event row y={int(state[kernel.S_Y])} outside {self._geometry_text(width, height)}"
        if kind == 0x2:
            return f"event column x={word & 0x7FF} outside {self._geometry_text(width, height)}"
        base = int(state[kernel.S_BASE_X])
        return f"vector word at base x={base} reaches past {self._geometry_text(width, height)}"
