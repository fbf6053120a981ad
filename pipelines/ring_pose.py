"""Ring position and attitude from one window's ring detection.

``conic`` (exact for a circle seen by a calibrated camera): ring pixels -> bearings (camera model,
so distortion is removed) -> normalised image points -> ellipse fit (Fitzgibbon direct least squares) -> the conic's cone
``x^T Q x = 0``. With eigenvalues l1 >= l2 > 0 > l3 and unit eigenvectors u1, u2, u3, the planes
that cut the cone in a circle have normals ``n = sqrt((l1-l2)/(l1-l3)) u1 +- sqrt((l2-l3)/(l1-l3)) u3``
(the classical two-fold solution, Safaee-Rad et al., IEEE T-RA 1992); the one closest to the
prior normal is kept. The rays through the ring pixels meet that plane in a circle whose radius
fixes the scale from the known diameter, and whose centre is the ring centre.

``papers``: ring-marker-localization-and-attitude.txt eq. (1)-(8) from the key points X_L, X_R
and the field of view, and roll/pitch by eq. (9)-(14), by ``evproc.kernels.ring_papers``.

Roll and pitch are those of the ring plane as seen from the camera: roll about the optical axis
(positive when the ring's right side dips in the image), pitch about the camera x axis (positive
when the ring's far edge rises), both zero for a level ring and a level camera (normal = -y).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from evproc.kernels._static import bucket_size
from evproc.kernels.camera import unproject
from evproc.kernels.ring_conic import circle_pose_from_conic, conic_from_matrix, conic_matrix, fit_ellipse
from evproc.kernels.ring_papers import KeyPoints, key_points_from_conic, papers_ring_pose
from evproc.pipelines.ring_dot import band_dot_radius, tip_dot_radius
from evproc.pipelines.settings import RingSettings


def ellipse_conic(points: np.ndarray) -> np.ndarray | None:
    """3x3 symmetric conic of the ellipse fitted to (n, 2) points (n >= 5), unit Frobenius norm.

    Fitzgibbon's direct least squares by ``evproc.kernels.ring_conic.fit_ellipse``; the points are
    padded to a bucketed length (masked) so ring images of any size share a few compiled programs.
    None when no ellipse fits (degenerate points).
    """
    n = points.shape[0]
    if n < 5:
        return None
    size = bucket_size(n, min_size=64)
    padded = np.zeros((size, 2))
    padded[:n] = points
    conic, ok = fit_ellipse(jnp.asarray(padded), jnp.arange(size) < n)
    if not bool(ok):
        return None
    q = np.asarray(conic_matrix(conic))
    return q / np.linalg.norm(q)


def _ellipse_axes(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(centre (2,), w (2,) ascending 1 / semi-axis^2, v (2, 2) axis directions in columns) of the
    conic x^T q x = 0 (pixels); None where it is not an ellipse."""
    a = q[:2, :2]
    centre = np.linalg.solve(a, -q[:2, 2])
    w, v = np.linalg.eigh(a / (centre @ a @ centre - q[2, 2]))
    if not np.all(w > 0):
        return None
    return centre, w, v


def unit_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and (2, 2) map of a first ellipse fit to (n, 2) points: ``(d - centre) @ to_unit``
    lies on the unit circle for d on the fitted ellipse; None without a fit (or not an ellipse)."""
    q = ellipse_conic(points)
    axes = None if q is None else _ellipse_axes(q)
    if axes is None:
        return None
    centre, w, v = axes
    return centre, v * np.sqrt(w)


def _sectors(points: np.ndarray, centre: np.ndarray, to_unit: np.ndarray, n_angles: int):
    """Each point's angular sector (of ``n_angles``) and radius in the unit-circle frame."""
    u = (points - centre) @ to_unit
    sector = np.floor((np.arctan2(u[:, 1], u[:, 0]) + np.pi) / (2 * np.pi) * n_angles).astype(np.int64) % n_angles
    return sector, np.hypot(u[:, 0], u[:, 1])


def _back(seen: np.ndarray, radius: np.ndarray, centre: np.ndarray, to_unit: np.ndarray, n_angles: int):
    """(K, 2) image points of the ``seen`` sectors' centre angles at ``radius`` in the unit-circle frame."""
    angle = (np.flatnonzero(seen) + 0.5) * (2 * np.pi / n_angles) - np.pi
    return np.stack([np.cos(angle) * radius, np.sin(angle) * radius], axis=1) @ np.linalg.inv(to_unit) + centre


def band_midline(points: np.ndarray, n_angles: int) -> np.ndarray:
    """(K, 2) mid-line of a thick elliptical band of (n, 2) points, K <= n_angles.

    A band of constant pixel width is relatively thicker across the minor axis, so a fit to all
    its pixels comes out too round (range biased by several %). Map the points by a first fit to
    the unit circle, take the inner and outer radius in each of ``n_angles`` angular sectors, and
    map the sectors' mid radii back: the points of the band's centre line. Empty sectors are
    skipped; without a first fit the points are returned unchanged.
    """
    frame = unit_frame(points)
    if frame is None:
        return points
    centre, to_unit = frame
    sector, r = _sectors(points, centre, to_unit, n_angles)
    lo, hi = np.full(n_angles, np.inf), np.full(n_angles, -np.inf)
    np.minimum.at(lo, sector, r)
    np.maximum.at(hi, sector, r)
    seen = np.isfinite(lo)
    return _back(seen, 0.5 * (lo[seen] + hi[seen]), centre, to_unit, n_angles)


def band_ridge(points: np.ndarray, weights: np.ndarray, n_angles: int) -> np.ndarray:
    """(K, 2) ridge of an elliptical band of (n, 2) points with event counts (n,), K <= n_angles.

    A ring's image is its LED curve blurred by the dots' spread: the count of events a pixel
    receives falls off on both sides of the curve, so across the band the count-weighted mean
    position is the curve, also where the band shows no hole (a nearly edge-on ring) and
    ``band_midline``'s inner radius is ~0. As there, the points are mapped by a first fit to the
    unit circle; in each of ``n_angles`` sectors the radius is the mean weighted by the squared
    counts (the bright core dominates the faint rim of stray events); sectors are mapped back.
    """
    frame = unit_frame(points)
    if frame is None:
        return points
    centre, to_unit = frame
    sector, r = _sectors(points, centre, to_unit, n_angles)
    ww = np.asarray(weights, np.float64) ** 2
    sw = np.bincount(sector, ww, n_angles)
    seen = sw > 0
    return _back(seen, np.bincount(sector, ww * r, n_angles)[seen] / sw[seen], centre, to_unit, n_angles)


def tip_curvature_radius(q: np.ndarray) -> float:
    """Radius of curvature (px) of the ellipse x^T q x = 0 (pixels) at its leftmost / rightmost point.

    With semi-axes A >= B and the major axis at angle t to the image x axis, at the point whose
    normal is the x axis: rho = A^2 B^2 / (A^2 cos^2 t + B^2 sin^2 t)^(3/2) (B^2 / A unrotated)."""
    axes = _ellipse_axes(q)
    if axes is None:
        return 0.0
    _, w, v = axes
    big, small = 1.0 / np.sqrt(w[0]), 1.0 / np.sqrt(w[1])
    cos_t, sin_t = v[0, 0], v[1, 0]
    return float(big**2 * small**2 / (big**2 * cos_t**2 + small**2 * sin_t**2) ** 1.5)


def circle_normals(q: np.ndarray) -> np.ndarray:
    """The two unit normals (2, 3) of planes cutting the cone x^T q x = 0 in a circle (sign arbitrary)."""
    _, normals, _ = circle_pose_from_conic(conic_from_matrix(jnp.asarray(q, jnp.float64)), jnp.float64(1.0))
    return np.asarray(normals)


def circle_in_plane(bearings: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Rays (n, 3) meet the plane n.X = +-1 in front of the camera: (centre (3,), radius, RMS residual).

    The residual is divided by each point's depth, so it is in normalised image units (x f = px).
    """
    d = bearings @ normal
    pts = bearings * (np.sign(np.mean(d)) / d)[:, None]
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = np.stack([pts @ e1, pts @ e2], axis=1)
    # Algebraic circle fit: |p|^2 = 2 c.p + (r^2 - |c|^2), linear in (c, k).
    a = np.column_stack([2 * uv, np.ones(len(uv))])
    sol = np.linalg.lstsq(a, np.sum(uv**2, axis=1), rcond=None)[0]
    c2 = sol[:2]
    r = float(np.sqrt(max(sol[2] + c2 @ c2, 0.0)))
    resid = float(np.sqrt(np.mean(((np.linalg.norm(uv - c2, axis=1) - r) / pts[:, 2]) ** 2)))
    offset = float(np.mean(pts @ normal))
    return c2[0] * e1 + c2[1] * e2 + offset * normal, r, resid


def roll_pitch(normal_cam: np.ndarray) -> tuple[float, float]:
    """Roll (about the optical axis) and pitch (about camera x) of a plane with this normal, rad."""
    n = normal_cam / np.linalg.norm(normal_cam)
    up = n if n[1] < 0 else -n
    return float(np.arctan2(up[0], -up[1])), float(np.arctan2(-up[2], -up[1]))


def tip_walk(det, band: bool = False) -> tuple[float, float, float]:
    """(rho, r_left, r_right): the ring's tip radius of curvature (``tip_radius``) and the dot radius
    at each end: the one the tip walk leaves (``tip_dot_radius``), with ``band`` at least the band's
    (``band_dot_radius``). A window's steps that need them (the conic's scale, the corrected tips of
    either method, the ``auto`` switches by ``walk_supported``) take them from one call."""
    rho = tip_radius(det)
    r_left, r_right = tip_dot_radius(det.pixels_xy, "left", rho), tip_dot_radius(det.pixels_xy, "right", rho)
    if band:
        # The walk's crossing falls short of the dot at a far ring's sparse tips (20 m: 0-1.9 px of
        # ~2.2); the band's runs are never shorter than 2 r where a branch crosses a column whole, and
        # a run broken by a gap between dots is shorter, so the band's radius only errs low, which the
        # larger of the two leaves to the walk.
        r_band = band_dot_radius(det.pixels_xy)
        r_left, r_right = max(r_left, r_band), max(r_right, r_band)
    return rho, r_left, r_right


def walk_supported(det, walk: tuple[float, float, float] | None = None) -> bool:
    """Whether the tip walk measures the LED dot (``tip_dot_radius``): the dot radius it leaves after
    taking off 2 rho is at least the ring's own tip radius of curvature rho (``tip_radius``);
    ``walk``: :func:`tip_walk` of ``det`` where already computed.

    Where rho exceeds it (a ring seen 35-40 deg from its plane at 5 m: rho ~7 px, the walk's crossing
    15.5 px, r 1.5-1.9 px left against a ~4-5 px dot), the crossing is the ring's curvature, not the
    dot, and r + 2 rho under-counts it; the ring then shows its hole and its plane cut is well posed."""
    rho, r_left, r_right = tip_walk(det) if walk is None else walk
    return not rho > 0.5 * (r_left + r_right)


def band_pixels(det) -> np.ndarray:
    """The detection's band-passed pixels before motion compensation where it has them, else its
    ring pixels (what the plane cut and the band's key points fit)."""
    band = getattr(det, "band_pixels_xy", None)
    return det.pixels_xy if band is None else band


def midline_conic(xy: np.ndarray, midline_angles: int) -> np.ndarray | None:
    """The ellipse fitted to the mid-line of ``xy`` in ``midline_angles`` sectors (0: to all of ``xy``)."""
    return ellipse_conic(band_midline(xy, midline_angles) if midline_angles else xy)


def conic_scale_for(det, settings: RingSettings, walk: tuple[float, float, float] | None = None
                    ) -> tuple[str, np.ndarray]:
    """The conic's scale for this window ("tips" or "plane") and the ring pixels to fit.

    ``conic_scale: auto``: the tips where the walk measures the dot (``walk_supported``), else the plane
    cut of the band-passed pixels before motion compensation (the band of all frames, whose ellipse
    the moved image's per-edge pixels thicken at its rim)."""
    if settings.conic_scale != "auto":
        return settings.conic_scale, det.pixels_xy
    if not settings.dot_radius or walk_supported(det, walk):
        return "tips", det.pixels_xy
    return "plane", band_pixels(det)


def conic_pose(det, settings: RingSettings, model) -> dict[str, float] | None:
    """Ring centre (camera frame), distance, roll/pitch and residual by the exact conic method."""
    walk = tip_walk(det, settings.dot_radius_band) if settings.dot_radius else None  # once for the scale and the tips
    scale, pixels = conic_scale_for(det, settings, walk)
    bearings, ok = unproject(model.camera, pixels)
    b = np.asarray(bearings)[np.asarray(ok)]
    if b.shape[0] < 5 or np.any(b[:, 2] <= 1e-6):
        return None
    xy = b[:, :2] / b[:, 2:]
    q = midline_conic(xy, settings.midline_angles)
    if q is None:
        return None
    normals = circle_normals(q)
    prior = np.asarray(settings.prior_normal_cam, float)
    prior /= np.linalg.norm(prior)
    n = normals[int(np.argmax(np.abs(normals @ prior)))]
    n = n if n @ prior >= 0 else -n
    centre, radius, resid = circle_in_plane(b, n)
    if not radius > 0:
        return None
    if scale == "tips":
        # The plane cut of a ring seen nearly edge-on is ill-conditioned (its minor axis, a few px,
        # is below the dots' blur, so the normal is off and the rays' circle 10-25 % too small or
        # large); its tips are not: the rays through the dot-corrected X_L, X_R (``corrected_tips``)
        # meet the plane at the ends of the diameter across the line of sight.
        u_left, u_right = tips_u(det, settings.dot_radius, walk)
        tips = np.asarray(unproject(model.camera, np.array([[u_left, det.left[1]], [u_right, det.right[1]]]))[0])
        d = tips @ n
        if np.any(np.abs(d) < 1e-9):
            return None
        on_plane = tips * (np.sign(np.mean(b @ n)) / d)[:, None]
        tip_radius_plane = 0.5 * float(np.linalg.norm(on_plane[0] - on_plane[1]))
        if not tip_radius_plane > 0:
            return None
        # No pose where the rays' circle disagrees with the tips beyond max_size_disagreement: the
        # normal is then wrong (a mis-fitted ellipse), which also moves the centre.
        if settings.max_size_disagreement > 0 and abs(radius / tip_radius_plane - 1.0) > settings.max_size_disagreement:
            return None
        radius = tip_radius_plane
    c = centre * (0.5 * model.diameter_m / radius)
    # With the plane's own scale: the extreme pixels' range (the papers' eq. (1)-(7), dot-corrected)
    # does not depend on the fit; a conic pose that disagrees with it beyond max_size_disagreement is
    # not reported (the 24 m scene's first window: a far ring's mis-fitted ellipse, range 1.4x).
    if scale == "plane" and settings.max_size_disagreement > 0:
        key_range = papers_pose(det, model, dot_radius=settings.dot_radius, walk=walk,
                                band_dot=settings.dot_radius_band)["distance_m"]
        if abs(float(np.linalg.norm(c)) / key_range - 1.0) > settings.max_size_disagreement:
            return None
    # The body origin sits on the ring axis at the marker's offset along the normal.
    origin = c - n * float(model.center_body_m @ model.normal_body)
    roll, pitch = roll_pitch(n)
    # Omni has no focal length: width / pi px per rad is its equidistant equivalent.
    f_px = float(np.asarray(model.camera.params)[0]) if model.camera.model != "omni" else model.camera.width / np.pi
    return dict(x_m=float(origin[0]), y_m=float(origin[1]), z_m=float(origin[2]),
                distance_m=float(np.linalg.norm(origin)), roll_rad=roll, pitch_rad=pitch,
                residual_px=resid * f_px)


def field_of_view(camera) -> tuple[float, float]:
    """Full horizontal and vertical field of view (Phi, Theta), rad, through the image centre lines."""
    w, h = camera.width, camera.height
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    edges = np.array([[-0.5, cy], [w - 0.5, cy], [cx, -0.5], [cx, h - 0.5]])
    b = np.asarray(unproject(camera, edges)[0])
    return (float(np.arccos(np.clip(b[0] @ b[1], -1, 1))), float(np.arccos(np.clip(b[2] @ b[3], -1, 1))))


def tip_radius(det) -> float:
    """Radius of curvature (px) of the ring's LED curve at its left/right tips: of the ellipse through
    the band's ridge (``band_ridge``, counts per pixel) where the detection has them, else 0."""
    events = getattr(det, "pixel_events", None)
    if events is None or det.pixels_xy.shape[0] < 5:
        return 0.0
    q = ellipse_conic(band_ridge(det.pixels_xy, events, 64))
    return tip_curvature_radius(q) if q is not None else 0.0


def corrected_tips(det, walk: tuple[float, float, float] | None = None) -> tuple[float, float]:
    """X_L, X_R (u, px) of the LED circle's tips: the extreme pixels moved inwards by the dot radius
    (``walk``: :func:`tip_walk` of ``det`` where already computed)."""
    # Eq. (1)-(7) take X_L, X_R on the ring's centre line (the LED centres); the extreme pixels
    # lie one dot image radius beyond it (plus the half pixel of the pixel's own extent).
    _, r_left, r_right = tip_walk(det) if walk is None else walk
    u_left = float(det.left[0]) + r_left - 0.5
    u_right = float(det.right[0]) - r_right + 0.5
    if not u_right > u_left:
        return float(det.left[0]), float(det.right[0])
    return u_left, u_right


def tips_u(det, dot_radius: bool, walk: tuple[float, float, float] | None = None) -> tuple[float, float]:
    """X_L, X_R (u, px): :func:`corrected_tips` where ``dot_radius``, else the extreme pixels'."""
    return corrected_tips(det, walk) if dot_radius else (float(det.left[0]), float(det.right[0]))


def band_key_points(det, midline_angles: int) -> KeyPoints | None:
    """The papers' key points of the ellipse through the band-passed pixels' mid-line (``band_midline``
    in ``midline_angles`` sectors, 0: all pixels), in pixels; None without an ellipse.

    L and R are the terminals of its major axis (ring-marker-localization-and-attitude.txt Sec. IV-C,
    Fig. 6 (c): the points of eq. (9)), for :func:`papers_ring_pose`'s ``major_axis``; T and B its
    topmost and bottommost points (Fig. 6 (b), eq. (14)). The pixels are those the conic's plane cut
    fits (``conic_scale_for``: before motion compensation where the detection has them). The mid-line
    lies half the band's measured thickness inside its outer edge in every sector, so the dot's image
    radius (and the window's motion, which widens the band on both sides alike) is taken off without
    the tip walk, and the points are the fitted conic's, not single pixels'."""
    q = midline_conic(band_pixels(det), midline_angles)
    axes = None if q is None else _ellipse_axes(q)
    if axes is None:
        return None
    centre, w, v = axes
    half = v[:, 0] / np.sqrt(w[0])  # the major semi-axis (w ascending), pointing right
    half = half if half[0] > 0 else -half
    if not half[0] > 0:
        return None
    tb = key_points_from_conic(conic_from_matrix(jnp.asarray(q, jnp.float64)))
    return KeyPoints(u_left=float(centre[0] - half[0]), v_left=float(centre[1] - half[1]),
                     u_right=float(centre[0] + half[0]), v_right=float(centre[1] + half[1]),
                     v_top=float(tb.v_top), v_bottom=float(tb.v_bottom))


def papers_key_points(det, dot_radius: bool = True, walk: tuple[float, float, float] | None = None,
                      band_angles: int | None = None, band_dot: bool = False) -> tuple[KeyPoints, bool]:
    """X_L, Y_L, X_R, Y_R, Y_T, Y_B of eq. (1)-(14) in OpenCV pixels for one detection, and whether
    L, R are the major axis's terminals (``papers_ring_pose``'s ``major_axis``).

    The extreme ring pixels, X_L, X_R moved inwards by the dot radius of the tip walk
    (``corrected_tips``) where ``dot_radius``. With ``band_angles`` (not None) and where the walk does
    not measure the dot (``walk_supported`` false: the ring shows its hole, the ring's own tip
    curvature exceeds the dot radius the walk leaves), the key points of the band's mid-line ellipse
    instead (``band_key_points``, ``band_angles`` sectors): the same per-window choice as the conic's
    ``conic_scale: auto``."""
    if dot_radius:
        walk = tip_walk(det, band_dot) if walk is None else walk
        if band_angles is not None and not walk_supported(det, walk):
            kp = band_key_points(det, band_angles)
            if kp is not None:
                return kp, True
    u_left, u_right = tips_u(det, dot_radius, walk)
    return KeyPoints(u_left=u_left, v_left=float(det.left[1]), u_right=u_right, v_right=float(det.right[1]),
                     v_top=float(det.top[1]), v_bottom=float(det.bottom[1])), False


def papers_pose(det, model, dot_radius: bool = True, bearing: bool = True,
                walk: tuple[float, float, float] | None = None, band_angles: int | None = None,
                band_dot: bool = False) -> dict[str, float]:
    """ring-marker-localization-and-attitude.txt eq. (1)-(15) (``evproc.kernels.ring_papers``).

    Key points by :func:`papers_key_points` (``band_angles``: where the tip walk fails, the major-axis
    terminals of the band's mid-line ellipse, with (7) on their distance); the papers' (x, y, z) of eq. (8) has y up and is returned in the camera
    frame as (x, -y, z); roll/pitch are the papers' eq. (9) and (14).
    """
    fov_h, fov_v = field_of_view(model.camera)
    kp, major_axis = papers_key_points(det, dot_radius=dot_radius, walk=walk, band_angles=band_angles,
                                       band_dot=band_dot)
    u_left, u_right = kp.u_left, kp.u_right
    out = papers_ring_pose(kp, width_px=model.camera.width, height_px=model.camera.height, hfov_rad=fov_h,
                           vfov_rad=fov_v, diameter_m=model.diameter_m, major_axis=major_axis)
    x, y, z = (float(v) for v in np.asarray(out.xyz_m))
    if bearing:
        # Eq. (8) puts y = rho sin(phi) sin(theta), zero on the image's vertical centre line whatever
        # theta: 1-5 % of the range across the line of sight in the ring scenes. The ring centre lies
        # on the camera's ray through the key points' mid-point (X_O, Y_O) of eq. (1), (2).
        # Eq. (7) is the depth f D / (X_R - X_L) of the diameter X_L X_R (eq. (3)-(4)) times the
        # hypotenuse factor sqrt(X_O^2 + f^2) / f = 1 / cos(phi), which leaves Y_O out; the depth
        # itself is rho cos(phi), and the centre is the ray's point at that depth.
        mid = np.array([[0.5 * (u_left + u_right), 0.5 * (float(kp.v_left) + float(kp.v_right))]])
        ray = np.asarray(unproject(model.camera, mid)[0])[0]
        depth = float(out.rho_m) * float(np.cos(out.phi_rad))
        x, y, z = (float(v) for v in depth * ray / ray[2])
        y = -y
    return dict(x_m=x, y_m=-y, z_m=z, distance_m=float(np.linalg.norm([x, y, z])), roll_rad=float(out.roll_rad),
                pitch_rad=float(out.pitch_rad), residual_px=np.nan)


def ring_pose(det, settings: RingSettings, model) -> dict[str, float] | None:
    """Pose row fields for one detection with the configured method."""
    if settings.method == "conic":
        return conic_pose(det, settings, model)
    return papers_pose(det, model, dot_radius=settings.dot_radius, bearing=settings.papers_bearing,
                       band_angles=settings.midline_angles if settings.papers_key_points == "auto" else None,
                       band_dot=settings.dot_radius_band)
