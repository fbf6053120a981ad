"""Exact ring-marker pose: ellipse fit to the ring's image, circle pose from the conic, roll/pitch.

1. ``fit_ellipse``: Fitzgibbon, Pilu & Fisher, "Direct least square fitting of ellipses" (PAMI 1999),
   min |D a|^2 s.t. a^T C a = 4 A C - B^2 = 1, with Halir & Flusser's (1998) reduction to the quadratic part
   S_r = S1 - S2 S3^-1 S2^T; the 3x3 problem S_r a = lambda C1 a is solved as the symmetric eigenproblem
   L^-1 C1 L^-T b = (1/lambda) b (S_r = L L^T), whose single positive eigenvalue is the ellipse (Sylvester:
   C1 has one positive eigenvalue). Points are centred and scaled first; masked points have weight 0.
2. ``circle_pose_from_conic``: the cone x^T Q x = 0 through the camera centre and the ring image, with
   eigenvalues l1 >= l2 > 0 > l3 of Q (eigenvectors V), is cut in a circle by the planes with normal
   n' ~ (+-sqrt(l1 - l2), 0, sqrt(l2 - l3)) (since Q - l2 I is a pair of planes, Q = l2 I + m m'^T on such a
   plane the cone is a sphere); radius r fixes the plane distance d = r l2 sqrt(l1 - l3) / sqrt(-l1 l3)
   and the centre. Classical two-fold solution (Safaee-Rad et al., IEEE TRA 1992; Chen et al. 2004).
3. ``select_by_prior``: the two solutions are told apart by a prior normal (gravity from the camera pose,
   or the previous window's normal for continuity).
4. ``roll_pitch_from_normal``: tilt of a yaw-free body whose z axis (FLU up) is the ring normal.
Conics are (*, 6) [A, B, C, D, E, F]: A x^2 + B x y + C y^2 + D x + E y + F = 0, in the coordinates of
the points given (pixels, or normalized image coordinates x/z, y/z for ``circle_pose_from_conic``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array


def conic_matrix(conic: Array) -> Array:
    """Symmetric 3x3 matrices (*, 3, 3) of conics (*, 6)."""
    A, B, C, D, E, F = (conic[..., i] for i in range(6))
    return jnp.stack(
        [jnp.stack([A, B / 2, D / 2], -1), jnp.stack([B / 2, C, E / 2], -1), jnp.stack([D / 2, E / 2, F], -1)], -2
    )


def conic_from_matrix(Q: Array) -> Array:
    """Conics (*, 6) of symmetric 3x3 matrices (*, 3, 3)."""
    return jnp.stack([Q[..., 0, 0], 2 * Q[..., 0, 1], Q[..., 1, 1], 2 * Q[..., 0, 2], 2 * Q[..., 1, 2], Q[..., 2, 2]], -1)


def pixel_conic_to_normalized(conic_px: Array, K: Array) -> Array:
    """Conic in normalized coordinates (x = K^-1 u) of a pixel conic (*, 6), K (*, 3, 3): Q = K^T C K."""
    Q = conic_matrix(conic_px)
    return conic_from_matrix(jnp.swapaxes(K, -1, -2) @ Q @ K)


@jax.jit
def fit_ellipse(points: Array, mask: Array) -> tuple[Array, Array]:
    """Direct least-squares ellipse (*, 6) through points (*, N, 2) with mask (*, N); valid (*,) needs >= 5
    points and a proper ellipse. The conic is scaled to unit norm."""
    w = mask.astype(points.dtype)
    n = jnp.sum(w, -1)
    mean = jnp.sum(points * w[..., None], -2) / jnp.maximum(n, 1)[..., None]
    d = (points - mean[..., None, :]) * w[..., None]
    scale = jnp.sqrt(jnp.sum(d * d, (-1, -2)) / jnp.maximum(n, 1))
    scale = jnp.where(scale > 0, scale, 1)
    p = d / scale[..., None, None]
    x, y = p[..., 0], p[..., 1]
    D1 = jnp.stack([x * x, x * y, y * y], -1) * w[..., None]
    D2 = jnp.stack([x, y, jnp.ones_like(x)], -1) * w[..., None]
    S1 = jnp.swapaxes(D1, -1, -2) @ D1
    S2 = jnp.swapaxes(D1, -1, -2) @ D2
    S3 = jnp.swapaxes(D2, -1, -2) @ D2
    eye = jnp.eye(3, dtype=points.dtype)
    tiny = jnp.finfo(points.dtype).eps
    S3 = S3 + tiny * eye
    T = -jnp.linalg.solve(S3, jnp.swapaxes(S2, -1, -2))  # linear part a2 = T a1 (Halir-Flusser)
    Sr = S1 + S2 @ T
    Sr = 0.5 * (Sr + jnp.swapaxes(Sr, -1, -2))
    # A ridge keeps the Cholesky factor defined for exact data, where S_r is singular.
    Sr = Sr + (10 * tiny * jnp.trace(Sr, axis1=-2, axis2=-1) + jnp.finfo(points.dtype).tiny)[..., None, None] * eye
    L = jnp.linalg.cholesky(Sr)
    C1 = jnp.array([[0, 0, 2], [0, -1, 0], [2, 0, 0]], points.dtype)
    Linv = jax.scipy.linalg.solve_triangular(L, jnp.broadcast_to(eye, L.shape), lower=True)
    M = Linv @ C1 @ jnp.swapaxes(Linv, -1, -2)
    mu, vecs = jnp.linalg.eigh(0.5 * (M + jnp.swapaxes(M, -1, -2)))
    b = vecs[..., :, -1]  # the single positive eigenvalue is the largest
    a1_fitz = jnp.einsum("...ji,...j->...i", Linv, b)  # a1 = L^-T b
    # On (near-)exact data S_r is singular and the ridge above limits the Cholesky route to ~1e-5
    # relative accuracy; there the conic is S_r's null vector, which eigh gives to machine precision.
    # Both solve the same problem when the residual vanishes, so switch on S_r's conditioning.
    lam, V = jnp.linalg.eigh(S1 + S2 @ T)
    null = V[..., :, 0]
    exact = lam[..., 0] <= jnp.sqrt(tiny) * jnp.maximum(lam[..., -1], jnp.finfo(points.dtype).tiny)
    a1 = jnp.where(exact[..., None], null, a1_fitz)
    a2 = jnp.einsum("...ij,...j->...i", T, a1)
    conic_n = jnp.concatenate([a1, a2], -1)
    # Undo the normalization p = (u - mean) / scale:  C_u = H^T C_p H.
    mx, my, s = mean[..., 0], mean[..., 1], scale
    z = jnp.zeros_like(s)
    H = jnp.stack(
        [jnp.stack([1 / s, z, -mx / s], -1), jnp.stack([z, 1 / s, -my / s], -1), jnp.stack([z, z, z + 1], -1)], -2
    )
    Q = jnp.swapaxes(H, -1, -2) @ conic_matrix(conic_n) @ H
    conic = conic_from_matrix(Q)
    conic = conic / jnp.linalg.norm(conic, axis=-1, keepdims=True)
    A, B, C = conic[..., 0], conic[..., 1], conic[..., 2]
    valid = (n >= 5) & (4 * A * C - B * B > 0) & (mu[..., -1] > 0) & jnp.all(jnp.isfinite(conic), -1)
    return jnp.where(valid[..., None], conic, 0), valid


def ellipse_parameters(conic: Array) -> tuple[Array, Array, Array]:
    """Centre (*, 2), semi-axes (*, 2) (major, minor) and angle (*,) of the major axis (rad from +x)."""
    A, B, C, D, E, F = (conic[..., i] for i in range(6))
    den = 4 * A * C - B * B
    cx = (B * E - 2 * C * D) / den
    cy = (B * D - 2 * A * E) / den
    F0 = A * cx * cx + B * cx * cy + C * cy * cy + D * cx + E * cy + F  # value at the centre
    q = jnp.sqrt((A - C) ** 2 + B * B)
    l_small, l_big = (A + C - q) / 2, (A + C + q) / 2  # eigenvalues of [[A, B/2], [B/2, C]]
    major = jnp.sqrt(-F0 / l_small)
    minor = jnp.sqrt(-F0 / l_big)
    # Major axis along the eigenvector of the eigenvalue of smaller magnitude (same sign as -F0).
    swap = jnp.abs(l_small) > jnp.abs(l_big)
    major, minor = jnp.where(swap, minor, major), jnp.where(swap, major, minor)
    lam = jnp.where(swap, l_big, l_small)
    # The eigenvector of [[A, B/2], [B/2, C]] for lam is (B/2, lam - A) or, equally, (lam - C, B/2);
    # take the longer: with B = 0 and lam = A (an axis-aligned ellipse, major along x) the first is
    # (0, rounding error), whose angle came out as +-pi/2, the minor axis.
    first = jnp.abs(lam - A) + jnp.abs(B / 2) >= jnp.abs(lam - C) + jnp.abs(B / 2)
    angle = jnp.where(first, jnp.arctan2(lam - A, B / 2), jnp.arctan2(B / 2, lam - C))
    return jnp.stack([cx, cy], -1), jnp.stack([major, minor], -1), angle


@jax.jit
def circle_pose_from_conic(conic_n: Array, radius_m: Array) -> tuple[Array, Array, Array]:
    """Both circle poses from a conic (*, 6) in normalized image coordinates and the circle radius (m).

    Returns centres (*, 2, 3) (camera frame, m), unit normals (*, 2, 3) oriented towards the camera
    (n . c < 0) and valid (*, 2).
    """
    Q = conic_matrix(conic_n)
    Q = Q / jnp.linalg.norm(conic_n, axis=-1)[..., None, None]
    # Signature (+, +, -) is needed; a conic of the other overall sign describes the same cone.
    Q = jnp.where((jnp.linalg.det(Q) > 0)[..., None, None], -Q, Q)
    lam, V = jnp.linalg.eigh(Q)  # ascending: lam[0] < 0 < lam[1] <= lam[2]
    l3, l2, l1 = lam[..., 0], lam[..., 1], lam[..., 2]
    e1, e2, e3 = V[..., :, 2], V[..., :, 1], V[..., :, 0]
    ok = (l3 < 0) & (l2 > 0)
    span = jnp.where(ok, l1 - l3, 1)
    a = jnp.sqrt(jnp.maximum(l1 - l2, 0))
    b = jnp.sqrt(jnp.maximum(l2 - l3, 0))
    d = radius_m * l2 * jnp.sqrt(span) / jnp.sqrt(jnp.where(ok, -l1 * l3, 1))
    centres, normals = [], []
    for sign in (1.0, -1.0):
        m = (a, sign * b)  # (x, z) components of the plane normal m . P = d in the eigenframe
        mp = (a, -sign * b)
        k = (l1 + l3) / (2 * l2 * span)
        cx = -d / (2 * l2) * mp[0] + d * k * m[0]
        cz = -d / (2 * l2) * mp[1] + d * k * m[1]
        c = cx[..., None] * e1 + cz[..., None] * e3
        n = (m[0][..., None] * e1 + m[1][..., None] * e3) / jnp.sqrt(span)[..., None]
        flip = (c[..., 2] < 0)[..., None]  # the cone's other nappe: the centre must be in front
        c = jnp.where(flip, -c, c)
        n = jnp.where((jnp.sum(n * c, -1) > 0)[..., None], -n, n)
        centres.append(c)
        normals.append(n)
    centres = jnp.stack(centres, -2)
    normals = jnp.stack(normals, -2)
    valid = jnp.broadcast_to(ok[..., None], centres.shape[:-1]) & jnp.all(jnp.isfinite(centres), -1)
    return jnp.where(valid[..., None], centres, 0), jnp.where(valid[..., None], normals, 0), valid


def select_by_prior(
    centres: Array, normals: Array, valid: Array, prior_normal: Array, ambiguity_cos: float = 1e-3
) -> tuple[Array, Array, Array, Array]:
    """Pick the solution whose normal is closest (up to sign) to ``prior_normal`` (*, 3); the normal is
    returned with the prior's sign. Returns centre (*, 3), normal (*, 3), valid (*,), ambiguous (*,)
    (both solutions within ``ambiguity_cos`` of each other in |cos| to the prior)."""
    prior = prior_normal / jnp.linalg.norm(prior_normal, axis=-1, keepdims=True)
    dots = jnp.sum(normals * prior[..., None, :], -1)
    score = jnp.where(valid, jnp.abs(dots), -1)
    k = jnp.argmax(score, -1)
    c = jnp.take_along_axis(centres, k[..., None, None], -2)[..., 0, :]
    n = jnp.take_along_axis(normals, k[..., None, None], -2)[..., 0, :]
    dot = jnp.take_along_axis(dots, k[..., None], -1)[..., 0]
    n = jnp.where((dot < 0)[..., None], -n, n)
    ambiguous = jnp.abs(score[..., 0] - score[..., 1]) < ambiguity_cos
    return c, n, jnp.any(valid, -1), ambiguous


# Camera looking horizontally (OpenCV frame) -> FLU reference (x forward, y left, z up).
R_FLU_CAM_LEVEL = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))


def roll_pitch_from_normal(normal_c: Array, R_ref_cam: Array | None = None) -> tuple[Array, Array]:
    """(roll, pitch) (*,) in rad of a yaw-free FLU body whose z axis is ``normal_c`` (*, 3) (camera frame).

    ``R_ref_cam`` (3, 3) maps camera vectors into the FLU reference frame (gravity up; default: a level
    camera, ``R_FLU_CAM_LEVEL``). With R = Ry(pitch) Rx(roll), the body z axis is
    (cos r sin p, -sin r, cos r cos p).
    """
    R_ref_cam = jnp.asarray(R_FLU_CAM_LEVEL if R_ref_cam is None else R_ref_cam, normal_c.dtype)
    n = jnp.einsum("ij,...j->...i", R_ref_cam, normal_c)
    n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
    roll = jnp.arctan2(-n[..., 1], jnp.hypot(n[..., 0], n[..., 2]))
    pitch = jnp.arctan2(n[..., 0], n[..., 2])
    return roll, pitch
