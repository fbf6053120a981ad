"""Peak memory of an ``ingest`` run in a child process (shared by the ingest memory tests)."""

from __future__ import annotations

import os
import subprocess
import sys


def ingest_peak_mib(src, out) -> tuple[float, str]:
    """Peak RSS (MiB) of a child process that ingests ``src`` into ``out``, and what it printed (the event count)."""
    code = ("import sys; from pathlib import Path; from evproc.ingest import ingest; "
            "r = ingest([Path(sys.argv[1])], Path(sys.argv[2]), progress=False); print(r.events)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(src), str(out)], stdout=subprocess.PIPE, text=True)
    stdout = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak RSS, not the test session's
    assert os.waitstatus_to_exitcode(status) == 0
    return usage.ru_maxrss / 1024, stdout.strip()
