"""The pipelines' per-window jitted programs, and the one hook through which they run.

A :class:`Program` is a jitted function whose static arguments are named (and passed by
keyword). Called, it runs the jitted function; where the product layer installed a runner
(:func:`set_runner`; ``evproc.programs`` keeps serialized, exported programs on disk so that a
fresh process skips tracing and lowering), the runner gets ``(program, args, static)`` instead
and must return what the jitted function would. Pipelines do no file I/O: where a program comes
from is the runner's business, what it computes is fixed here.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax

Runner = Callable[["Program", tuple, dict], Any]
_RUNNER: Runner | None = None


class Program:
    """``jax.jit(fn, static_argnames=...)`` with a stable name, run through the installed runner."""

    def __init__(self, fn: Callable, static_argnames: tuple[str, ...] = ()) -> None:
        self.fn = fn
        self.static_argnames = tuple(static_argnames)
        self.name = f"{fn.__module__}.{fn.__qualname__}"
        """Stable name (module and qualified name): part of an exported program's key."""
        self.jitted = jax.jit(fn, static_argnames=self.static_argnames)
        functools.update_wrapper(self, fn)

    def __call__(self, *args, **kwargs):
        runner = _RUNNER
        if runner is None:
            return self.jitted(*args, **kwargs)
        unknown = set(kwargs) - set(self.static_argnames)
        if unknown:
            raise TypeError(f"{self.name}: pass array arguments by position, not as {sorted(unknown)}")
        return runner(self, args, kwargs)


def program(fn: Callable | None = None, *, static_argnames: tuple[str, ...] = ()):
    """Decorator: ``fn`` as a :class:`Program` (static arguments by keyword only)."""
    if fn is None:
        return functools.partial(program, static_argnames=static_argnames)
    return Program(fn, static_argnames)


def set_runner(runner: Runner | None) -> Runner | None:
    """Install the process-wide runner of every :class:`Program` (None: plain jit); returns the old one."""
    global _RUNNER
    old, _RUNNER = _RUNNER, runner
    return old
