"""One ``evproc run`` per output folder: an advisory lock file, ``OUT/.evproc-run.lock``.

The lock is an ``flock`` on the file, which the kernel drops when its process dies however it
dies (SIGKILL included), so the lock of a dead run on this host is free and is taken over (said
so); the file's content (pid, host, start time) names the holder in the refusal of a second run.
A free lock whose file names another host is refused: on a shared file system whose ``flock``
does not reach other hosts, that host's run cannot be checked from here. A run that ends removes
the file. Stdlib only.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import socket
import time
from collections.abc import Callable
from pathlib import Path

from evproc.errors import OutputError

LOCK_NAME = ".evproc-run.lock"
"""Lock file inside the output folder."""


def _holder(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _describe(holder: dict) -> str:
    if not holder:
        return "another process"
    started = holder.get("started_utc", "?")
    return f"evproc run pid {holder.get('pid', '?')} on host {holder.get('host', '?')} (since {started})"


class RunLock:
    """The held lock of one output folder; :meth:`release` (or leaving ``with``) gives it back."""

    def __init__(self, out: Path, say: Callable[[str], None]) -> None:
        self.path = Path(out) / LOCK_NAME
        self._fd = self._acquire(say)

    def _acquire(self, say: Callable[[str], None]) -> int:
        host, pid = socket.gethostname(), os.getpid()
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise OutputError(f"output: cannot create the lock file {self.path}: {exc.strerror or exc}") from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _holder(fd)
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OutputError(f"output: {self.path.parent} is in use by {_describe(holder)}; "
                                      f"wait for it or choose another output folder (lock {self.path})") from None
                raise OutputError(f"output: cannot lock {self.path}: {exc.strerror or exc}") from exc
            try:
                same_file = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same_file = False
            if not same_file:  # the holder released (and removed) it between our open and flock
                os.close(fd)
                continue
            previous = _holder(fd)
            if previous and previous.get("pid") != pid:
                if previous.get("host") != host:
                    os.close(fd)
                    raise OutputError(f"output: {self.path.parent} is locked by {_describe(previous)}; this "
                                      f"host cannot check that process: if no run is active there, delete "
                                      f"{self.path}")
                # Free on this host: its holder died without releasing it (a live holder keeps the flock).
                say(f"{self.path}: taking over the lock of {_describe(previous)}, which is gone")
            record = {"pid": pid, "host": host, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(record).encode(), 0)
            return fd

    def release(self) -> None:
        """Remove the lock file and drop the lock (the file goes first, while still held)."""
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def remove_leftovers(out: Path) -> list[str]:
    """Delete the ``.tmp-*`` files and folders in ``out`` (call with its lock held: no other run
    writes there, so each one was left by a killed run); their names."""
    removed = []
    for tmp in sorted(Path(out).glob(".tmp-*")):
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp)
        else:
            tmp.unlink()
        removed.append(tmp.name)
    return removed
