"""One-line messages for YAML errors, shared by every loader (all of which use ``yaml.safe_load``)."""

from __future__ import annotations

import yaml


def describe_yaml_error(exc: yaml.YAMLError) -> str:
    """One line for a YAML error: the problem and where (line/column, 1-based), never a multi-line dump."""
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None)
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    text = problem or (str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__)
    if mark is not None:
        text += f" at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(text.split())
