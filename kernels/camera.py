"""Camera models: batched project (camera-frame points -> pixels) and unproject (pixels -> unit bearings).

Frames: points are in OpenCV's camera frame (x right, y down, z forward); pixels are (u, v) =
(column, row) with integer coordinates at pixel centres (OpenCV's convention).

Models and ``params`` layouts (one flat vector per camera, last axis):

``pinhole-radtan``  ``[fx, fy, cx, cy, k1, k2, p1, p2, k3]`` -- OpenCV's model (``cv2.projectPoints``):
    x = X/Z, r^2 = x^2 + y^2, x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2), ...
    Valid for Z > 0 inside the radius where the radial map r -> r (1 + k1 r^2 + ...) still increases.
``pinhole-equi``    ``[fx, fy, cx, cy, k1, k2, k3, k4]`` -- OpenCV fisheye / Kannala-Brandt:
    theta = angle from the optical axis, theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),
    x_d = theta_d X / sqrt(X^2 + Y^2). Valid over the whole field of view, including points behind the
    image plane (theta > 90 deg, e.g. the thesis's 187-degree lens), up to the first theta where theta_d
    stops increasing.
``omni``            ``[xc, yc, c, d, e, pol[0:8], invpol[0:32]]`` (45 values) -- Scaramuzza's OCamCalib
    model (thesis section 2.2) in OCamCalib's own conventions: ``xc`` is the ROW and ``yc`` the COLUMN of
    the distortion centre (0-based here; the loader converts from the toolbox's 1-based values), the
    affine stretch is [row; col] = [[c, d], [e, 1]] [x; y] + [xc; yc], and OCamCalib's sensor frame is
    (x down, y right, z backward) = (Y, X, -Z) of the OpenCV frame. ``pol`` are the cam2world coefficients
    a0 + a1 rho + ... (ascending, zero padded to 8) and ``invpol`` the world2cam coefficients of
    rho(theta) (ascending, zero padded to 32), theta = atan(z / sqrt(x^2 + y^2)) in OCamCalib's frame.
    Projection starts from ``invpol`` and is then polished by Newton steps on ``pol`` so that project is
    the exact inverse of unproject (OCamCalib's ``invpol`` is only a fit, typically 0.1 px).

Unprojection inverts the distortion with a fixed number of vectorized Newton iterations; ``valid`` is
false where they did not converge or the pixel lies outside the model's monotonic region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

MODELS = ("pinhole-radtan", "pinhole-equi", "omni")
OMNI_N_POL = 8
OMNI_N_INVPOL = 32
N_PARAMS = {"pinhole-radtan": 9, "pinhole-equi": 8, "omni": 5 + OMNI_N_POL + OMNI_N_INVPOL}

_NEWTON_STEPS = 20  # radtan / equi unprojection: quadratic convergence, 20 covers strong distortion
_OMNI_POLISH_STEPS = 6  # omni projection: invpol's guess is within ~1 px, a few steps reach round-off
_MONOTONIC_GRID = 2048  # samples used to find where a radial distortion map stops increasing


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class Camera:
    """A calibrated camera; a jax pytree (model, width, height static; params an array leaf)."""

    model: str
    """One of ``MODELS``."""
    width: int
    """Image width in px."""
    height: int
    """Image height in px."""
    params: Array
    """Model parameters, (N_PARAMS[model],); layouts in the module docstring (px for focal/centre)."""

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"Camera.model: {self.model!r} is not one of {MODELS}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Camera size: width={self.width}, height={self.height} must be positive px")
        params = self.params
        if not hasattr(params, "shape"):
            params = np.asarray(params, dtype=np.float64)
            object.__setattr__(self, "params", params)
        if params.ndim != 1 or params.shape[-1] != N_PARAMS[self.model]:
            raise ValueError(
                f"Camera.params: {self.model} needs shape ({N_PARAMS[self.model]},), got {tuple(params.shape)}"
            )
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    def tree_flatten(self):
        return (self.params,), (self.model, self.width, self.height)

    @classmethod
    def tree_unflatten(cls, aux, children):
        # Bypass __post_init__: jax rebuilds pytrees with tracers or placeholder leaves.
        obj = object.__new__(cls)
        for name, value in zip(("model", "width", "height", "params"), (*aux, *children)):
            object.__setattr__(obj, name, value)
        return obj

    @staticmethod
    def pinhole_from_fov(width: int, height: int, hfov_deg: float, vfov_deg: float) -> "Camera":
        """Undistorted pinhole whose full horizontal/vertical FOV (deg) spans the image's outer pixel edges."""
        if not (0.0 < hfov_deg < 180.0 and 0.0 < vfov_deg < 180.0):
            raise ValueError(f"pinhole_from_fov: FOV must be in (0, 180) deg, got {hfov_deg}, {vfov_deg}")
        fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
        fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2.0)
        # Pixel centres are integers, so the image spans [-0.5, width - 0.5]: its centre is (width - 1) / 2.
        params = np.array([fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, 0, 0, 0, 0, 0], dtype=np.float64)
        return Camera("pinhole-radtan", width, height, params)

    def camera_matrix(self) -> np.ndarray:
        """3x3 intrinsic matrix K (px) of a pinhole model."""
        if self.model == "omni":
            raise ValueError("Camera.camera_matrix: the omni model has no pinhole matrix")
        fx, fy, cx, cy = np.asarray(self.params[:4], dtype=np.float64)
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _check_last(name: str, x: Array, n: int) -> None:
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{name}: expected shape (*, {n}), got {tuple(x.shape)}")


def _dtype(camera: Camera, x) -> jnp.dtype:
    dt = jnp.result_type(camera.params, x)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.float64


def _safe_div(num: Array, den: Array, ok: Array) -> Array:
    # Double-where keeps both values and gradients finite where ``ok`` is false.
    return jnp.where(ok, num / jnp.where(ok, den, 1), 0)


def _polyval_asc(coeffs: Array, x: Array) -> Array:
    """Horner evaluation of sum_i coeffs[i] x^i (ascending order)."""
    acc = jnp.zeros_like(x) + coeffs[-1]
    for i in range(coeffs.shape[0] - 2, -1, -1):
        acc = acc * x + coeffs[i]
    return acc


def _first_nonincreasing(deriv: Array, grid: Array, default: Array) -> Array:
    """Smallest grid value where a radial map's derivative is <= 0, else ``default``."""
    return jnp.min(jnp.where(deriv <= 0, grid, default))


def _radtan_r_max(k: Array) -> Array:
    k1, k2, k3 = k
    theta = jnp.linspace(0.0, 0.4999 * jnp.pi, _MONOTONIC_GRID, dtype=k.dtype)
    r = jnp.tan(theta)
    r2 = r * r
    deriv = 1 + r2 * (3 * k1 + r2 * (5 * k2 + r2 * 7 * k3))
    return _first_nonincreasing(deriv, r, jnp.asarray(jnp.inf, k.dtype))


def _equi_theta_max(k: Array) -> Array:
    k1, k2, k3, k4 = k
    theta = jnp.linspace(0.0, jnp.pi, _MONOTONIC_GRID, dtype=k.dtype)
    t2 = theta * theta
    deriv = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    return _first_nonincreasing(deriv, theta, jnp.asarray(jnp.pi, k.dtype))


def _radtan_distort(p: Array, x: Array, y: Array) -> tuple[Array, Array]:
    k1, k2, p1, p2, k3 = p[4], p[5], p[6], p[7], p[8]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def _project_radtan(p: Array, pts: Array) -> tuple[Array, Array]:
    X, Y, Z = pts[..., 0], pts[..., 1], pts[..., 2]
    front = Z > 0
    x = _safe_div(X, Z, front)
    y = _safe_div(Y, Z, front)
    xd, yd = _radtan_distort(p, x, y)
    uv = jnp.stack([p[0] * xd + p[2], p[1] * yd + p[3]], axis=-1)
    r = jnp.sqrt(x * x + y * y)
    return uv, front & (r < _radtan_r_max(jnp.stack([p[4], p[5], p[8]])))


def _unproject_radtan(p: Array, uv: Array) -> tuple[Array, Array]:
    xd = (uv[..., 0] - p[2]) / p[0]
    yd = (uv[..., 1] - p[3]) / p[1]
    k1, k2, p1, p2, k3 = p[4], p[5], p[6], p[7], p[8]

    def step(_, xy):
        x, y = xy
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + r2 * 3 * k3)  # d radial / d r2
        fx, fy = _radtan_distort(p, x, y)
        fx, fy = fx - xd, fy - yd
        # Jacobian of the distortion map (OpenCV radtan) w.r.t. (x, y).
        j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        ok = jnp.abs(det) > jnp.finfo(det.dtype).tiny
        dx = _safe_div(j22 * fx - j12 * fy, det, ok)
        dy = _safe_div(j11 * fy - j21 * fx, det, ok)
        return x - dx, y - dy

    x, y = jax.lax.fori_loop(0, _NEWTON_STEPS, step, (xd, yd))
    rx, ry = _radtan_distort(p, x, y)
    tol = 1e3 * jnp.finfo(xd.dtype).eps * (1 + jnp.abs(xd) + jnp.abs(yd))
    converged = (jnp.abs(rx - xd) <= tol) & (jnp.abs(ry - yd) <= tol)
    r = jnp.sqrt(x * x + y * y)
    valid = converged & (r < _radtan_r_max(jnp.stack([k1, k2, k3]))) & jnp.isfinite(r)
    ray = jnp.stack([x, y, jnp.ones_like(x)], axis=-1)
    ray = jnp.where(valid[..., None], ray, jnp.array([0, 0, 1], ray.dtype))
    return ray / jnp.linalg.norm(ray, axis=-1, keepdims=True), valid


def _equi_theta_d(k: Array, theta: Array) -> Array:
    t2 = theta * theta
    return theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def _project_equi(p: Array, pts: Array) -> tuple[Array, Array]:
    X, Y, Z = pts[..., 0], pts[..., 1], pts[..., 2]
    k = p[4:8]
    r_xy = jnp.sqrt(X * X + Y * Y)
    theta = jnp.arctan2(r_xy, Z)
    theta_d = _equi_theta_d(k, theta)
    off_axis = r_xy > 0
    # On the axis theta_d / r_xy -> 1 / Z (the limit of atan(r/Z)/r); only meaningful for Z > 0.
    scale = jnp.where(off_axis, _safe_div(theta_d, r_xy, off_axis), _safe_div(1.0, Z, Z > 0))
    uv = jnp.stack([p[0] * X * scale + p[2], p[1] * Y * scale + p[3]], axis=-1)
    valid = (off_axis | (Z > 0)) & (theta < _equi_theta_max(k))
    return uv, valid


def _unproject_equi(p: Array, uv: Array) -> tuple[Array, Array]:
    xd = (uv[..., 0] - p[2]) / p[0]
    yd = (uv[..., 1] - p[3]) / p[1]
    k = p[4:8]
    theta_d = jnp.sqrt(xd * xd + yd * yd)
    theta_max = _equi_theta_max(k)

    def step(_, theta):
        t2 = theta * theta
        f = _equi_theta_d(k, theta) - theta_d
        df = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
        ok = df > 0
        return jnp.clip(theta - _safe_div(f, df, ok), 0, theta_max)

    theta = jax.lax.fori_loop(0, _NEWTON_STEPS, step, jnp.minimum(theta_d, theta_max))
    tol = 1e3 * jnp.finfo(theta.dtype).eps * (1 + theta_d)
    valid = (jnp.abs(_equi_theta_d(k, theta) - theta_d) <= tol) & (theta < theta_max)
    off_axis = theta_d > 0
    s = jnp.sin(theta)
    ray = jnp.stack(
        [_safe_div(s * xd, theta_d, off_axis), _safe_div(s * yd, theta_d, off_axis), jnp.cos(theta)], axis=-1
    )
    return ray, valid & jnp.isfinite(theta_d)


def _omni_parts(p: Array):
    return p[0], p[1], p[2], p[3], p[4], p[5 : 5 + OMNI_N_POL], p[5 + OMNI_N_POL :]


def _omni_rho_max(p: Array, width: int, height: int) -> Array:
    """Largest metric radius over the image corners (rows 0..h-1, columns 0..w-1, half-pixel margin)."""
    xc, yc, c, d, e, _, _ = _omni_parts(p)
    rows = jnp.array([-0.5, -0.5, height - 0.5, height - 0.5], p.dtype)
    cols = jnp.array([-0.5, width - 0.5, -0.5, width - 0.5], p.dtype)
    xp, yp = _omni_metric(p, rows, cols)
    return jnp.max(jnp.sqrt(xp * xp + yp * yp))


def _omni_metric(p: Array, row: Array, col: Array) -> tuple[Array, Array]:
    # Inverse of the affine stretch [[c, d], [e, 1]] (OCamCalib cam2world).
    xc, yc, c, d, e, _, _ = _omni_parts(p)
    invdet = 1 / (c - d * e)
    return invdet * ((row - xc) - d * (col - yc)), invdet * (-e * (row - xc) + c * (col - yc))


def _project_omni(p: Array, pts: Array, width: int, height: int) -> tuple[Array, Array]:
    xc, yc, c, d, e, pol, invpol = _omni_parts(p)
    norm3 = jnp.linalg.norm(pts, axis=-1)
    unit = pts / jnp.where(norm3 > 0, norm3, 1)[..., None]
    # OCamCalib sensor frame: (x, y, z) = (Y, X, -Z) of the OpenCV frame.
    xo, yo, zo = unit[..., 1], unit[..., 0], -unit[..., 2]
    norm = jnp.sqrt(xo * xo + yo * yo)
    off_axis = norm > 0
    theta = jnp.arctan2(zo, norm)
    rho0 = jnp.maximum(_polyval_asc(invpol, theta), 0)
    dpol = pol[1:] * jnp.arange(1, OMNI_N_POL, dtype=p.dtype)

    def step(_, rho):
        # The bearing of radius rho is (rho, pol(rho)) in the (radial, z) plane: solve norm*pol(rho) = zo*rho.
        f = norm * _polyval_asc(pol, rho) - zo * rho
        df = norm * _polyval_asc(dpol, rho) - zo
        ok = jnp.abs(df) > 0
        return rho - _safe_div(f, df, ok)

    rho = jax.lax.fori_loop(0, _OMNI_POLISH_STEPS, step, rho0)
    x = _safe_div(xo * rho, norm, off_axis)
    y = _safe_div(yo * rho, norm, off_axis)
    row = x * c + y * d + xc
    col = x * e + y + yc
    f_res = norm * _polyval_asc(pol, rho) - zo * rho
    tol = 1e3 * jnp.finfo(p.dtype).eps * (1 + jnp.abs(zo * rho))
    on_axis_ok = ~off_axis & (zo < 0)  # the optical axis looks along -z in OCamCalib's frame
    valid = (norm3 > 0) & (
        on_axis_ok | (off_axis & (jnp.abs(f_res) <= tol) & (rho >= 0) & (rho <= _omni_rho_max(p, width, height)))
    )
    return jnp.stack([col, row], axis=-1), valid


def _unproject_omni(p: Array, uv: Array, width: int, height: int) -> tuple[Array, Array]:
    _, _, _, _, _, pol, _ = _omni_parts(p)
    xp, yp = _omni_metric(p, uv[..., 1], uv[..., 0])
    rho = jnp.sqrt(xp * xp + yp * yp)
    zp = _polyval_asc(pol, rho)
    ray = jnp.stack([yp, xp, -zp], axis=-1)  # back to the OpenCV frame
    n = jnp.linalg.norm(ray, axis=-1, keepdims=True)
    ok = n[..., 0] > 0
    ray = jnp.where(ok[..., None], ray / jnp.where(ok, n[..., 0], 1)[..., None], jnp.array([0, 0, 1], ray.dtype))
    valid = ok & (rho <= _omni_rho_max(p, width, height)) & jnp.isfinite(rho)
    return ray, valid


@partial(jax.jit)
def _project(camera: Camera, points_c: Array) -> tuple[Array, Array]:
    p = camera.params
    if camera.model == "pinhole-radtan":
        return _project_radtan(p, points_c)
    if camera.model == "pinhole-equi":
        return _project_equi(p, points_c)
    return _project_omni(p, points_c, camera.width, camera.height)


@partial(jax.jit)
def _unproject(camera: Camera, pixels: Array) -> tuple[Array, Array]:
    p = camera.params
    if camera.model == "pinhole-radtan":
        return _unproject_radtan(p, pixels)
    if camera.model == "pinhole-equi":
        return _unproject_equi(p, pixels)
    return _unproject_omni(p, pixels, camera.width, camera.height)


def _cast(camera: Camera, x) -> tuple[Camera, Array]:
    dt = _dtype(camera, x)
    x = jnp.asarray(x, dt)
    cam = Camera.tree_unflatten((camera.model, camera.width, camera.height), (jnp.asarray(camera.params, dt),))
    return cam, x


def project(camera: Camera, points_c: Array) -> tuple[Array, Array]:
    """Project camera-frame points (*, 3) to pixels (*, 2) (u = column, v = row) with a validity mask (*,).

    Computed in the wider of the camera's and the points' float dtypes.
    """
    cam, pts = _cast(camera, points_c)
    _check_last("project: points_c", pts, 3)
    return _project(cam, pts)


def unproject(camera: Camera, pixels: Array) -> tuple[Array, Array]:
    """Unproject pixels (*, 2) (u = column, v = row) to unit bearings (*, 3) with a validity mask (*,)."""
    cam, uv = _cast(camera, pixels)
    _check_last("unproject: pixels", uv, 2)
    return _unproject(cam, uv)
