"""Batched triangulation of points seen by 2+ calibrated cameras, and the stereo disparity formula.

Cameras are given as world-to-camera poses (R_cam_world (*, K, 3, 3), t_cam_world (*, K, 3)) and the
observations as unit bearings (*, K, 3) in each camera frame, with a mask (*, K) for missing views.
- ``triangulate_dlt``: homogeneous DLT (Hartley & Zisserman, "Multiple View Geometry", section 12.2):
  each view gives b x (R X + t) = 0, two independent rows per view; X = right singular vector.
- ``triangulate_midpoint``: the point minimizing the sum of squared distances to the K rays
  (closed form: sum_k (I - d_k d_k^T) (X - o_k) = 0, d_k ray direction, o_k camera centre).
- ``stereo_depth_from_disparity``: Z = f B / d (paper ``stereo-indoor-positioning``, disparity formula).
``reprojection_residual_rad`` gives the RMS angle between observed bearings and the triangulated point.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def _check(bearings: Array, R: Array, t: Array, mask: Array | None):
    bearings, R, t = jnp.asarray(bearings), jnp.asarray(R), jnp.asarray(t)
    if bearings.ndim < 2 or bearings.shape[-1] != 3 or R.shape != (*bearings.shape, 3) or t.shape != bearings.shape:
        raise ValueError(
            f"triangulation: expected bearings (*, K, 3), R (*, K, 3, 3), t (*, K, 3); got "
            f"{bearings.shape}, {R.shape}, {t.shape}"
        )
    mask = jnp.ones(bearings.shape[:-1], bool) if mask is None else jnp.asarray(mask, bool)
    if mask.shape != bearings.shape[:-1]:
        raise ValueError(f"triangulation: mask {mask.shape} must be {bearings.shape[:-1]}")
    b = bearings / jnp.linalg.norm(bearings, axis=-1, keepdims=True)
    return b, R, t, mask


def _rays(b, R, t):
    """World-frame ray directions and camera centres: o = -R^T t, d = R^T b."""
    Rt = jnp.swapaxes(R, -1, -2)
    return jnp.einsum("...ij,...j->...i", Rt, b), -jnp.einsum("...ij,...j->...i", Rt, t)


def triangulate_dlt(bearings: Array, R: Array, t: Array, mask: Array | None = None) -> tuple[Array, Array]:
    """DLT triangulation: points (*, 3) (world frame) and valid (*,) (>= 2 views, finite, in front)."""
    b, R, t, mask = _check(bearings, R, t, mask)
    P = jnp.concatenate([R, t[..., None]], -1)  # (*, K, 3, 4)
    rows = jnp.cross(b[..., None, :], jnp.swapaxes(P, -1, -2))  # (*, K, 4, 3): columns of [b]_x P
    A = jnp.swapaxes(rows, -1, -2) * mask[..., None, None]  # (*, K, 3, 4)
    A = A.reshape(*A.shape[:-3], -1, 4)
    _, _, Vt = jnp.linalg.svd(A, full_matrices=False)
    Xh = Vt[..., -1, :]
    ok = jnp.abs(Xh[..., 3]) > jnp.finfo(Xh.dtype).eps * jnp.linalg.norm(Xh, axis=-1)
    X = Xh[..., :3] / jnp.where(ok, Xh[..., 3], 1)[..., None]
    return X, _valid(X, b, R, t, mask) & ok


def triangulate_midpoint(bearings: Array, R: Array, t: Array, mask: Array | None = None) -> tuple[Array, Array]:
    """Least-squares ray intersection (midpoint for two views): points (*, 3) and valid (*,)."""
    b, R, t, mask = _check(bearings, R, t, mask)
    d, o = _rays(b, R, t)
    w = mask.astype(b.dtype)[..., None, None]
    proj = jnp.eye(3, dtype=b.dtype) - d[..., :, None] * d[..., None, :]
    A = jnp.sum(w * proj, -3)
    rhs = jnp.sum(w[..., 0] * jnp.einsum("...ij,...j->...i", proj, o), -2)
    X = jnp.linalg.solve(A, rhs[..., None])[..., 0]
    return X, _valid(X, b, R, t, mask)


def _valid(X, b, R, t, mask):
    q = jnp.einsum("...kij,...j->...ki", R, X) + t
    in_front = jnp.all(~mask | (jnp.sum(q * b, -1) > 0), -1)
    return (jnp.sum(mask, -1) >= 2) & in_front & jnp.all(jnp.isfinite(X), -1)


def reprojection_residual_rad(X: Array, bearings: Array, R: Array, t: Array, mask: Array | None = None) -> Array:
    """RMS angle (rad) (*,) between observed bearings (*, K, 3) and directions to points X (*, 3)."""
    b, R, t, mask = _check(bearings, R, t, mask)
    q = jnp.einsum("...kij,...j->...ki", R, X) + t
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    ang = jnp.arctan2(jnp.linalg.norm(jnp.cross(q, b), axis=-1), jnp.sum(q * b, -1))
    w = mask.astype(b.dtype)
    return jnp.sqrt(jnp.sum(w * ang * ang, -1) / jnp.maximum(jnp.sum(w, -1), 1))


def stereo_depth_from_disparity(disparity_px: Array, focal_px: float, baseline_m: float) -> Array:
    """Depth Z (m) = f B / d of a rectified stereo pair (stereo-indoor-positioning paper)."""
    d = jnp.asarray(disparity_px)
    return jnp.where(d > 0, focal_px * baseline_m / jnp.where(d > 0, d, 1), jnp.inf)
