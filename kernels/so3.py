"""Rotation helpers (batched, jax): exp/log maps, Hamilton quaternions [x, y, z, w], roll/pitch/yaw.

Conventions: rotation matrices act on column vectors (p_a = R_a_b p_b); quaternions are Hamilton,
stored [x, y, z, w] as in TUM files; roll/pitch/yaw are the intrinsic Z-Y'-X'' angles of R = Rz(yaw)
Ry(pitch) Rx(roll) (aerospace convention, used for the UAV body frame FLU in ENU).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def _check(name: str, x: Array, shape: tuple[int, ...]) -> Array:
    x = jnp.asarray(x)
    if x.shape[x.ndim - len(shape) :] != shape:
        raise ValueError(f"{name}: expected shape (*, {', '.join(map(str, shape))}), got {tuple(x.shape)}")
    return x


def hat(w: Array) -> Array:
    """Skew-symmetric matrices (*, 3, 3) of vectors (*, 3): hat(w) v = w x v."""
    w = _check("hat: w", w, (3,))
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -w[..., 2], w[..., 1]], -1),
            jnp.stack([w[..., 2], z, -w[..., 0]], -1),
            jnp.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def exp(w: Array) -> Array:
    """Rotation matrices (*, 3, 3) of rotation vectors (*, 3) (rad), Rodrigues' formula."""
    w = _check("exp: w", w, (3,))
    theta2 = jnp.sum(w * w, axis=-1)[..., None, None]
    small = theta2 < 1e-12
    safe = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe)
    # Taylor series below 1e-6 rad keep the coefficients exact and differentiable at zero.
    a = jnp.where(small, 1 - theta2 / 6, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24, (1 - jnp.cos(theta)) / safe)
    K = hat(w)
    return jnp.eye(3, dtype=K.dtype) + a * K + b * (K @ K)


def log(R: Array) -> Array:
    """Rotation vectors (*, 3) (rad, angle in [0, pi]) of rotation matrices (*, 3, 3)."""
    R = _check("log: R", R, (3, 3))
    return quat_to_rotvec(from_matrix(R))


def quat_to_rotvec(q: Array) -> Array:
    """Rotation vectors (*, 3) of quaternions (*, 4) [x, y, z, w]."""
    q = _check("quat_to_rotvec: q", q, (4,))
    q = q * jnp.where(q[..., 3:] < 0, -1.0, 1.0)  # angle in [0, pi]
    v, w = q[..., :3], q[..., 3]
    s = jnp.linalg.norm(v, axis=-1)
    small = s < 1e-8
    angle = 2 * jnp.arctan2(s, w)
    scale = jnp.where(small, 2 / jnp.where(small, w, 1), angle / jnp.where(small, 1, s))
    return v * scale[..., None]


def to_matrix(q: Array) -> Array:
    """Rotation matrices (*, 3, 3) of quaternions (*, 4) [x, y, z, w] (normalized here)."""
    q = _check("to_matrix: q", q, (4,))
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def from_matrix(R: Array) -> Array:
    """Unit quaternions (*, 4) [x, y, z, w] with w >= 0 of rotation matrices (*, 3, 3).

    Shepperd's method: the largest of the four candidate pivots avoids cancellation.
    """
    R = _check("from_matrix: R", R, (3, 3))
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    pivots = jnp.stack([tr, m00, m11, m22], -1)
    k = jnp.argmax(pivots, axis=-1)
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    cands = jnp.stack(
        [
            jnp.stack([r21 - r12, r02 - r20, r10 - r01, 1 + tr], -1),
            jnp.stack([1 + m00 - m11 - m22, r01 + r10, r02 + r20, r21 - r12], -1),
            jnp.stack([r01 + r10, 1 - m00 + m11 - m22, r12 + r21, r02 - r20], -1),
            jnp.stack([r02 + r20, r12 + r21, 1 - m00 - m11 + m22, r10 - r01], -1),
        ],
        -2,
    )
    q = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., 3:] < 0, -1.0, 1.0)


def roll_pitch_yaw(R: Array) -> Array:
    """(roll, pitch, yaw) (*, 3) in rad of R = Rz(yaw) Ry(pitch) Rx(roll) (*, 3, 3)."""
    R = _check("roll_pitch_yaw: R", R, (3, 3))
    roll = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = jnp.arctan2(-R[..., 2, 0], jnp.hypot(R[..., 2, 1], R[..., 2, 2]))
    yaw = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], -1)


def from_roll_pitch_yaw(rpy: Array) -> Array:
    """Rotation matrices (*, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll) from (roll, pitch, yaw) (*, 3) in rad."""
    rpy = _check("from_roll_pitch_yaw: rpy", rpy, (3,))
    cr, sr = jnp.cos(rpy[..., 0]), jnp.sin(rpy[..., 0])
    cp, sp = jnp.cos(rpy[..., 1]), jnp.sin(rpy[..., 1])
    cy, sy = jnp.cos(rpy[..., 2]), jnp.sin(rpy[..., 2])
    return jnp.stack(
        [
            jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            jnp.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )
