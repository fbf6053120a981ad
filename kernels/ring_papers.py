"""The ring-marker papers' method: position and roll/pitch from the ellipse's key points and the FOV.

Implements, as published, "Event-camera based localization and attitude estimation of a UAV with a
ring LED marker" (paper ``ring-marker-localization-and-attitude``, section IV.B-C, eq. (1)-(15); the
localization part is also the method of ``ring-marker-localization``):
    X_O = (X_L + X_R) / 2, Y_O = (Y_L + Y_R) / 2                      (1), (2)
    tan(phi) = 2 X_O tan(HFOV/2) / L                                   (5)
    tan(theta) = 2 Y_O tan(VFOV/2) / H                                 (6)
    rho^2 = (D/2 * X_O / |X_O - X_R|)^2 (1 + 1 / tan^2 phi)            (7)
    x = rho sin(phi) cos(theta), y = rho sin(phi) sin(theta), z = rho cos(phi)   (8)
    tan(r) = (Y_R - Y_L) / (X_R - X_L)                                 (9)
    tan(p) = (Y_T - Y_B) / (X_R - X_L) - tan(theta)                    (14)
    Y_T - Y_B = (1 - tan^2(r) / 2) (Y'_T - Y'_B)   (chord at X = X_O, with roll)   (15)
With ``major_axis`` the key points L, R are the terminals of the ellipse's major axis (Sec. IV-C,
Fig. 6 (c), the points of (9)) and (7) takes half their distance, |X_O - X_R| sqrt(1 + tan^2 r) =
|X_O - X_R| / cos r with r of (9): (7) in the image rotated by the roll, where the ellipse is the
horizontal one (3)-(7) assume.
Image coordinates are the papers': X right and Y UP, both relative to the image centre (px); the
helpers take OpenCV pixels (u right, v down) and convert. (7) is evaluated in the algebraically equal
form rho = D/2 / |X_O - X_R| * sqrt(X_O^2 + f^2), f = L / (2 tan(HFOV/2)) (eq. (4)), which stays
finite at X_O = 0. The papers assume a level marker seen by a level camera and small roll; the exact
method is in ``ring_conic``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class KeyPoints(NamedTuple):
    """Ellipse key points in OpenCV pixels (each (*,) px)."""

    u_left: Array
    v_left: Array
    u_right: Array
    v_right: Array
    v_top: Array  # topmost point (smallest v), or the chord's top at u = X_O for eq. (15)
    v_bottom: Array


class PapersRingPose(NamedTuple):
    """Output of :func:`papers_ring_pose` (each (*,))."""

    rho_m: Array  # radial distance, eq. (7)
    theta_rad: Array  # elevation angle, eq. (6)
    phi_rad: Array  # azimuth angle, eq. (5)
    xyz_m: Array  # (*, 3) the papers' Cartesian coordinates, eq. (8)
    roll_rad: Array  # eq. (9)
    pitch_rad: Array  # eq. (14) (with (15) when roll_correction)


def papers_ring_pose(
    kp: KeyPoints,
    *,
    width_px: int,
    height_px: int,
    hfov_rad: float,
    vfov_rad: float,
    diameter_m: float,
    roll_correction: bool = False,
    major_axis: bool = False,
) -> PapersRingPose:
    """The papers' eq. (1)-(15) from key points; ``roll_correction`` applies (15) to a chord at X_O;
    ``major_axis``: L, R are the major axis's terminals, (7) takes their distance (module docstring)."""
    cu = (width_px - 1) / 2
    cv = (height_px - 1) / 2
    X_L, X_R = kp.u_left - cu, kp.u_right - cu
    Y_L, Y_R = cv - kp.v_left, cv - kp.v_right
    Y_T, Y_B = cv - kp.v_top, cv - kp.v_bottom
    X_O = (X_L + X_R) / 2  # (1)
    Y_O = (Y_L + Y_R) / 2  # (2)
    tan_hf = jnp.tan(hfov_rad / 2)
    tan_vf = jnp.tan(vfov_rad / 2)
    tan_phi = 2 * X_O * tan_hf / width_px  # (5)
    tan_theta = 2 * Y_O * tan_vf / height_px  # (6)
    f = width_px / (2 * tan_hf)  # (4)
    tan_r = (Y_R - Y_L) / (X_R - X_L)  # (9)
    half = jnp.abs(X_O - X_R)
    if major_axis:
        half = half * jnp.sqrt(1 + tan_r * tan_r)  # (7) in the image rotated by the roll r of (9)
    rho = diameter_m / 2 / half * jnp.sqrt(X_O * X_O + f * f)  # (7), see module docstring
    phi = jnp.arctan(tan_phi)
    theta = jnp.arctan(tan_theta)
    xyz = jnp.stack([rho * jnp.sin(phi) * jnp.cos(theta), rho * jnp.sin(phi) * jnp.sin(theta), rho * jnp.cos(phi)], -1)
    chord = Y_T - Y_B
    if roll_correction:
        chord = (1 - tan_r * tan_r / 2) * chord  # (15)
    tan_p = chord / (X_R - X_L) - tan_theta  # (14)
    return PapersRingPose(rho, theta, phi, xyz, jnp.arctan(tan_r), jnp.arctan(tan_p))


def key_points_from_conic(conic_px: Array, chord_at_center: bool = False) -> KeyPoints:
    """Key points of an ellipse conic (*, 6) in pixels: extreme left/right points and either the extreme
    top/bottom points or (``chord_at_center``) the ellipse's top/bottom at u = X_O (for eq. (15))."""
    A, B, C, D, E, F = (conic_px[..., i] for i in range(6))
    # Extreme u: d/dv of the conic vanishes, B u + 2 C v + E = 0 -> substitute v(u), solve the quadratic.
    def extremes(A, B, C, D, E, F):
        # v = -(B u + E) / (2 C); A u^2 + B u v + C v^2 + D u + E v + F = 0.
        a2 = A - B * B / (4 * C)
        a1 = D - B * E / (2 * C)
        a0 = F - E * E / (4 * C)
        disc = jnp.sqrt(a1 * a1 - 4 * a2 * a0)
        u1 = (-a1 - disc) / (2 * a2)
        u2 = (-a1 + disc) / (2 * a2)
        lo, hi = jnp.minimum(u1, u2), jnp.maximum(u1, u2)
        return lo, -(B * lo + E) / (2 * C), hi, -(B * hi + E) / (2 * C)

    u_l, v_l, u_r, v_r = extremes(A, B, C, D, E, F)
    if chord_at_center:
        u0 = (u_l + u_r) / 2
        # C v^2 + (B u0 + E) v + (A u0^2 + D u0 + F) = 0.
        b = B * u0 + E
        c = A * u0 * u0 + D * u0 + F
        disc = jnp.sqrt(b * b - 4 * C * c)
        v1, v2 = (-b - disc) / (2 * C), (-b + disc) / (2 * C)
    else:
        v1, _, v2, _ = extremes(C, B, A, E, D, F)  # swap the roles of u and v
    return KeyPoints(u_l, v_l, u_r, v_r, jnp.minimum(v1, v2), jnp.maximum(v1, v2))
