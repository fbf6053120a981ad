"""OCamCalib ``calib_results.txt`` (Scaramuzza's toolbox / py-OCamCalib export) -> omni Camera.

Format (comment lines start with '#'): pol line ``N a0 a1 ... a_{N-1}`` (cam2world, ascending), invpol
line ``M p0 ... p_{M-1}`` (world2cam, ascending), centre ``xc yc`` (row, column, 0-based: the toolbox
writes xc-1, yc-1), affine ``c d e``, size ``height width``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import CalibrationError
from evproc.kernels.camera import OMNI_N_INVPOL, OMNI_N_POL, Camera


def looks_like(text: str) -> bool:
    """True for OCamCalib calib_results.txt content."""
    return "#polynomial coefficients for the DIRECT mapping function" in text or (
        "ocam_model" in text and "world2cam" in text
    )


def load_ocamcalib(path: Path) -> Camera:
    """Parse calib_results.txt into Camera('omni', ...)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            rows.append((lineno, [float(v) for v in s.split()]))
        except ValueError:
            raise CalibrationError(f"{path}:{lineno}: non-numeric value in {s!r}") from None
    if len(rows) < 5:
        raise CalibrationError(f"{path}: expected 5 numeric sections (pol, invpol, centre, affine, size), got {len(rows)}")
    (l_pol, pol), (l_inv, inv), (l_c, centre), (l_a, affine), (l_s, size) = rows[:5]

    def poly(lineno, vals, name, n_max):
        n = int(vals[0]) if vals else 0
        if n < 1 or n != vals[0] or len(vals) != n + 1:
            raise CalibrationError(f"{path}:{lineno}: {name} line must be 'N c0 ... c(N-1)', got {vals}")
        if n > n_max:
            raise CalibrationError(f"{path}:{lineno}: {name} has {n} coefficients, at most {n_max} supported")
        return np.pad(np.asarray(vals[1:]), (0, n_max - n))

    pol_c = poly(l_pol, pol, "pol", OMNI_N_POL)
    inv_c = poly(l_inv, inv, "invpol", OMNI_N_INVPOL)
    if len(centre) != 2:
        raise CalibrationError(f"{path}:{l_c}: centre must be 'xc yc', got {centre}")
    if len(affine) != 3:
        raise CalibrationError(f"{path}:{l_a}: affine must be 'c d e', got {affine}")
    if len(size) != 2 or any(v <= 0 or v != int(v) for v in size):
        raise CalibrationError(f"{path}:{l_s}: size must be 'height width' (positive integers), got {size}")
    c, d, e = affine
    if abs(c - d * e) < 1e-12:
        raise CalibrationError(f"{path}:{l_a}: affine matrix [[c, d], [e, 1]] is singular")
    if pol_c[0] >= 0:
        raise CalibrationError(f"{path}:{l_pol}: pol a0 must be negative (OCamCalib looks along -z), got {pol_c[0]}")
    height, width = int(size[0]), int(size[1])
    params = np.concatenate([[centre[0], centre[1], c, d, e], pol_c, inv_c])
    return Camera("omni", width, height, params)
