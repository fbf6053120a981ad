"""The look-back that keeps a RAW stream's events in time order when the camera's times step back.

A kernel emits events in file order and keeps, in its state, the latest time it emitted
(``S_T_EMITTED``); an event up to ``window_us`` behind that is kept (and counted). So no event
decoded later can lie more than ``window_us`` before the latest time: everything at or before
``latest - window_us`` is final. This class holds the rest, the last ``window_us`` of events,
at the front of the kernel's next output, sorts (stably, only when the kernel saw a step back)
and releases what became final. In place (a ``sink`` such as ``StoreWriter``) the held events
stay where the kernel wrote them, at the front of the sink's free space (``commit(n, keep=...)``
keeps them across a chunk flush); otherwise, or where they would leave the kernel too little room
in the sink's buffer, they are copied to the front of fresh arrays (a few thousand events per
batch) whose final part is yielded for the caller to append. Only where more than ``max_held``
events fall within ``window_us`` (a burst no sensor sends: 256 Ki events in 1 ms) are the oldest
released early; the look-back then shrinks to what is still held, and the decode refuses a step
back past them. Nothing else depends on chunk or batch sizes.
"""

from __future__ import annotations

import numpy as np

from evproc.events import P_DTYPE, T_DTYPE, XY_DTYPE, Events, Triggers

_DTYPES = (T_DTYPE, XY_DTYPE, XY_DTYPE, P_DTYPE)


def _cut(triggers: Triggers, start: int, stop: int | None = None) -> Triggers:
    return Triggers(triggers.t[start:stop], triggers.id[start:stop], triggers.value[start:stop])


def _stable_sort(columns, total: int) -> None:
    order = np.argsort(columns[0][:total], kind="stable")
    for column in columns:
        column[:total] = column[:total][order]


class Holdback:
    """Events and triggers decoded but not yet final; see the module docstring."""

    def __init__(self, sink, ev_cap: int, window_us: int, min_room: int, max_held: int) -> None:
        self.sink = sink
        self.ev_cap = ev_cap
        self.window_us = window_us
        self.min_room = min_room
        self.max_held = max_held
        self.held = 0
        self._tail: tuple[np.ndarray, ...] | None = None  # held events to copy in; None: in the sink already
        self._view: tuple[np.ndarray, ...] = ()
        self._in_sink = False  # whether the kernel writes into the sink's buffer this call
        self._triggers = Triggers.empty()
        self.released_t: int | None = None  # last event released early (bounds the look-back)

    def window(self, t_latest: int) -> int:
        """The look-back a kernel may use now, us: ``window_us``, or less after an early release."""
        if self.released_t is None:
            return self.window_us
        return int(min(self.window_us, max(0, t_latest - self.released_t)))

    def views(self) -> tuple[np.ndarray, ...]:
        """``(t, x, y, p)`` views where the kernel writes next (the held events lie just before)."""
        self._in_sink = False
        if self.sink is not None:
            view = self.sink.reserve()
            if view[0].size - self.held >= self.min_room:
                if self._tail is not None:
                    for column, tail in zip(view, self._tail):
                        column[: self.held] = tail
                    self._tail = None
                self._in_sink = True
            elif self._tail is None:  # the held events would crowd the sink's buffer: take them out
                self._tail = tuple(column[: self.held].copy() for column in view)
        if not self._in_sink:
            # One size (the batch) unless more than half of it is held: the allocator then hands
            # back the same, already mapped memory each batch (sizes that vary with the look-back
            # cost fresh pages: 6 % of the decode on the LED file).
            size = self.ev_cap if 2 * self.held <= self.ev_cap else self.ev_cap + self.held
            view = tuple(np.empty(size, dtype) for dtype in _DTYPES)
            if self.held:
                for column, tail in zip(view, self._tail):
                    column[: self.held] = tail
        self._view = view
        return tuple(column[self.held :] for column in view)

    def release(self, n: int, triggers: Triggers, reordered: bool, t_latest: int) -> list[tuple[Events, Triggers]]:
        """Take the ``n`` events the kernel wrote into :meth:`views` and its ``triggers``; return
        what became final (in place: committed to the sink, so only triggers come back)."""
        total = self.held + n
        view = self._view
        if len(self._triggers):
            triggers = Triggers.concatenate([self._triggers, triggers])
        if reordered:
            _stable_sort(view, total)
            if len(triggers):
                order = np.argsort(triggers.t, kind="stable")
                triggers = Triggers(triggers.t[order], triggers.id[order], triggers.value[order])
        final_t = t_latest - self.window_us
        cut = int(np.searchsorted(view[0][:total], final_t, side="right"))
        if not self._in_sink and total - cut > self.max_held:  # bound what is held
            cut = total - self.max_held
            self.released_t = int(view[0][cut - 1])
        k = int(np.searchsorted(triggers.t, final_t, side="right"))
        out_triggers, self._triggers = _cut(triggers, 0, k), _cut(triggers, k)
        self.held = total - cut
        if self._in_sink:
            if cut:
                self.sink.commit(cut, keep=self.held)
            return [(Events.empty(), out_triggers)] if len(out_triggers) else []
        self._tail = tuple(column[cut:total] for column in view)
        if cut or len(out_triggers):
            return [(Events(*(column[:cut] for column in view)), out_triggers)]
        return []

    def flush(self) -> list[tuple[Events, Triggers]]:
        """Everything held, as final (at the end of the stream, or before a part that follows it)."""
        out: list[tuple[Events, Triggers]] = []
        if self.sink is not None and self._tail is None:
            if self.held:
                self.sink.commit(self.held)
        elif self.held:
            out.append((Events(*self._tail), Triggers.empty()))
        if len(self._triggers):
            out.append((Events.empty(), self._triggers))
        self.held, self._tail, self._triggers = 0, None, Triggers.empty()
        return out

    def adopt(self, batches: list[tuple[Events, Triggers]], t_latest: int) -> list[tuple[Events, Triggers]]:
        """Take in-order ``batches`` decoded elsewhere (after :meth:`flush`): return the final ones,
        hold their last ``window_us``."""
        final_t = t_latest - self.window_us
        out, tail, tail_tr = [], [], []
        for events, triggers in batches:
            cut = int(np.searchsorted(events.t, final_t, side="right"))
            k = int(np.searchsorted(triggers.t, final_t, side="right"))
            if cut or k:
                out.append((events.slice(0, cut), _cut(triggers, 0, k)))
            if cut < len(events):
                tail.append(events.slice(cut, len(events)))
            if k < len(triggers):
                tail_tr.append(_cut(triggers, k))
        held = Events.concatenate(tail) if tail else Events.empty()
        self.held = len(held)
        self._tail = (held.t, held.x, held.y, held.p) if self.held else None
        self._triggers = Triggers.concatenate(tail_tr) if tail_tr else Triggers.empty()
        return out
