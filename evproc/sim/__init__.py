"""Simulated flights of LED-marked UAVs with ground truth (see docs/simulator.md)."""

SCENES: tuple[str, ...] = ("ring", "uvdar", "stereo", "octo")
"""Scene presets; kept here, free of heavy imports, so the CLI parser can list them quickly."""
