"""Umeyama least-squares alignment of point sets (SE(3) / Sim(3)), as evo aligns trajectories.

Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
IEEE PAMI 1991: find ``c, R, t`` minimising ``sum ||y_i - (c R x_i + t)||^2`` (eq. 1); the
solution uses the means (eqs. 34-35), the variance of x (eq. 36), the covariance (eq. 38), its
SVD and the reflection guard S (eq. 43), R = U S V^T (eq. 40), c = tr(D S) / sigma_x^2 (eq. 42),
t = mu_y - c R mu_x (eq. 41).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.errors import EvaluationError


@dataclass(frozen=True)
class Alignment:
    """``y ~ scale * R @ x + t``."""

    rotation: np.ndarray
    """Rotation matrix, shape (3, 3)."""
    translation: np.ndarray
    """Translation, m, shape (3,)."""
    scale: float
    """Scale factor (1 for SE(3))."""

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``(*, 3)``."""
        return self.scale * points @ self.rotation.T + self.translation

    @staticmethod
    def identity() -> "Alignment":
        return Alignment(np.eye(3), np.zeros(3), 1.0)


def umeyama(x: np.ndarray, y: np.ndarray, *, with_scale: bool) -> Alignment:
    """Alignment taking points ``x (N, 3)`` onto ``y (N, 3)`` (Umeyama 1991)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise EvaluationError(f"umeyama: point sets have shapes {x.shape} and {y.shape}, expected equal (N, 3)")
    n = x.shape[0]
    if n < 3:
        raise EvaluationError(f"umeyama: needs >= 3 point pairs, got {n}")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mu_x, y - mu_y
    sigma_x = np.sum(xc * xc) / n
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise EvaluationError("umeyama: points are degenerate (collinear or identical); alignment impossible")
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[2, 2] = -1.0
    r = u @ s @ vt
    c = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0
    t = mu_y - c * r @ mu_x
    return Alignment(r, t, c)
