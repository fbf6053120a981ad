"""Names of the ground-truth formats and alignment modes (light: the CLI builds its parser from them)."""

GT_FORMATS = ("nmea", "csv", "bag", "tum", "euroc")
"""Ground-truth file formats evproc reads."""
ALIGN_MODES = ("none", "se3", "sim3")
"""Umeyama alignment applied before errors are computed."""
XCORR_SIGNALS = ("range", "speed")
"""Motion signals the clock-offset search can cross-correlate."""
