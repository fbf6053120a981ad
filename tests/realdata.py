"""Where the real third-party recordings are: ``<repo root>/../shared/realdata`` (skip if absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def realdata(relative: str) -> Path:
    """The file ``relative`` under ../shared/realdata, or skip the test saying why."""
    path = REALDATA / relative
    if not path.exists():
        pytest.skip(f"real recording {path} is not here (a clone without ../shared/realdata)")
    return path
