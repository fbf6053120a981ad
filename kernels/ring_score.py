"""How ring-like a set of pixels is, given the ellipse fitted to them (ring-marker candidate scoring).

For points x_i and the conic Q of an ellipse fitted to them (Fitzgibbon, ``ring_conic.fit_ellipse``):
1. residual: RMS Sampson distance ``|h^T Q h| / |grad(h^T Q h)|`` (h = (x, y, 1); the first-order
   geometric distance to the conic, Sampson 1982 / Hartley & Zisserman eq. 4.11), each clipped at
   the minor semi-axis, divided by the
   major semi-axis, so near and far rings compare on one scale (the minor axis would not: a ring
   seen edge-on is thin, and the band's width, motion blur included, is not);
2. hollow (``inner_coverage``): of the pixels inside the ellipse shrunk to ``inner_radius`` of its
   size, the fraction that is set (band-passed): about 0 for an annulus, 1 for a solid blob, whose
   algebraic fit is ~0.7 of its radius;
3. fill: the fraction of ``n_sectors`` equal angular sectors about the ellipse centre (angles taken
   after mapping the ellipse to the unit circle) that hold at least one point; a complete ring
   fills them all, an arc or a blob's edge fewer.
Points are ``(*, N, 2)`` with a mask ``(*, N)``; conics ``(*, 6)`` [A, B, C, D, E, F] in the
points' coordinates. Preconditions: the conic is an ellipse (``fit_ellipse``'s valid flag).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from .ring_conic import conic_matrix, ellipse_parameters


class RingShape(NamedTuple):
    """Shape measures of point sets (each (*,))."""

    residual: Array  # RMS Sampson distance / major semi-axis, 1
    fill: Array  # fraction of angular sectors holding a point, 1
    major_px: Array  # semi-major axis, points' units
    minor_px: Array  # semi-minor axis, points' units
    centre: Array  # (*, 2) ellipse centre


def sampson_distance(points: Array, conic: Array) -> Array:
    """First-order distance (*, N) of points (*, N, 2) to conics (*, 6)."""
    Q = conic_matrix(conic)
    h = jnp.concatenate([points, jnp.ones_like(points[..., :1])], -1)
    qh = jnp.einsum("...ij,...nj->...ni", Q, h)
    f = jnp.sum(h * qh, -1)
    grad = 2.0 * qh[..., :2]
    return jnp.abs(f) / jnp.maximum(jnp.linalg.norm(grad, axis=-1), jnp.finfo(points.dtype).tiny)


def _unit_coordinates(points: Array, centre: Array, axes: Array, angle: Array) -> tuple[Array, Array]:
    """(u, v) (*, N): points along the ellipse's axes over its semi-axes (the ellipse is the unit circle)."""
    rel = points - centre[..., None, :]
    c, s = jnp.cos(angle)[..., None], jnp.sin(angle)[..., None]
    return ((rel[..., 0] * c + rel[..., 1] * s) / axes[..., 0, None],
            (-rel[..., 0] * s + rel[..., 1] * c) / axes[..., 1, None])


@partial(jax.jit, static_argnames=("n_sectors",))
def ring_shape(points: Array, mask: Array, conic: Array, *, n_sectors: int = 16) -> RingShape:
    """Residual and angular fill (see module docstring) of masked points on an ellipse."""
    w = mask.astype(points.dtype)
    n = jnp.maximum(jnp.sum(w, -1), 1.0)
    centre, axes, angle = ellipse_parameters(conic)
    major, minor = axes[..., 0], axes[..., 1]
    # Inside a thin ellipse the conic's gradient vanishes towards the centre and the first-order
    # distance blows up; no point inside lies farther than the minor semi-axis from the ellipse.
    d = jnp.minimum(sampson_distance(points, conic), minor[..., None])
    residual = jnp.sqrt(jnp.sum(w * d * d, -1) / n) / major
    u, v = _unit_coordinates(points, centre, axes, angle)
    sector = jnp.floor((jnp.arctan2(v, u) + jnp.pi) / (2 * jnp.pi) * n_sectors).astype(jnp.int32) % n_sectors
    hit = jnp.any((sector[..., None] == jnp.arange(n_sectors)) & mask[..., None], axis=-2)
    fill = jnp.mean(hit.astype(points.dtype), -1)
    return RingShape(residual, fill, major, minor, centre)


@jax.jit
def inner_coverage(grid_xy: Array, is_set: Array, valid: Array, conic: Array, inner_radius) -> Array:
    """Fraction (*,) of the valid grid pixels (*, G, 2) inside the ellipse shrunk to ``inner_radius``
    that are set (*, G); NaN when none is inside."""
    centre, axes, angle = ellipse_parameters(conic)
    u, v = _unit_coordinates(grid_xy, centre, axes, angle)
    inside = valid & (jnp.hypot(u, v) < inner_radius)
    n_in = jnp.sum(inside, -1)
    return jnp.where(n_in > 0, jnp.sum(inside & is_set, -1) / jnp.maximum(n_in, 1), jnp.nan)
