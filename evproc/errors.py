"""One error hierarchy for everything evproc reports to a user.

Every known failure is an :class:`EvprocError` (a ``ValueError``), with one subclass per
module, so the CLI can print one line on stderr and exit non-zero (tracebacks only with
``--debug``). Messages name what is wrong and where (file, byte offset, key).
"""

from __future__ import annotations


class EvprocError(ValueError):
    """Base of all errors evproc raises for bad input or an unusable environment."""

    exit_code: int = 2


class DecodeError(EvprocError):
    """A recording file cannot be decoded (corrupt, truncated, not events)."""


class FormatNotRecognizedError(DecodeError):
    """No reader recognises the content of a file."""


class StoreError(EvprocError):
    """An event store is missing, incomplete, inconsistent or cannot be written."""


class StoreIncompleteError(StoreError):
    """A store lacks ``complete: true``: it was interrupted or is still being written."""


class ConfigError(EvprocError):
    """A configuration, manifest or marker file is invalid."""


class CalibrationError(EvprocError):
    """A camera calibration file is missing fields or is inconsistent."""


class SimulationError(EvprocError):
    """Simulator parameters are invalid."""


class GroundTruthError(EvprocError):
    """A ground-truth file cannot be read or aligned."""


class EvaluationError(EvprocError):
    """Statistics cannot be computed from the given trajectories."""


class PipelineError(EvprocError):
    """A localization pipeline cannot run with the given inputs."""


class ClusterError(EvprocError):
    """Scheduling failed (cluster unreachable, task failed after retries)."""


class OutputError(EvprocError):
    """An output path is unwritable, escapes the output directory, or the disk is full."""
