"""Where the real third-party ground-truth files are (``<repo root>/../shared/realdata/gt``)."""

from __future__ import annotations

from pathlib import Path

import pytest

GT_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "realdata" / "gt"


def real_gt(name: str) -> Path:
    """Path of one file of shared/realdata/gt; skips the test when it is absent."""
    path = GT_DIR / name
    if not path.is_file():
        pytest.skip(f"real ground-truth file {path} is absent (shared/realdata not mounted)")
    return path
