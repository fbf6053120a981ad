"""Pose of the LED constellation from identified blob centroids: P3P with 3 LEDs, PnP with 4+.

Bearings come from the camera model (``unproject``, so fisheye lenses work). Hypotheses are the
P3P solutions (``evproc.kernels.p3p``, Ding et al. 2023) of every LED triple; each is scored by
the RMS reprojection residual over all identified LEDs, after rejecting poses that put an LED
behind the camera or turn an LED's emission axis away from it (a Lambertian LED facing away
emits nothing towards the camera, thesis Sec. 3.1). With 4+ LEDs the best hypothesis is refined
by Levenberg-Marquardt on the bearing sphere (:func:`refine_pose`). With exactly 3 LEDs P3P's
solutions all reproject exactly; the visibility test usually leaves one, otherwise the pose is
flagged ambiguous (the thesis's P3P ambiguity).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from itertools import combinations

import jax
import jax.numpy as jnp
import numpy as np

from evproc.kernels import so3
from evproc.kernels.camera import Camera, project, unproject
from evproc.kernels.p3p import p3p
from evproc.kernels.pnp import PnpSettings, refine_one
from evproc.pipelines.programs import program
from evproc.pipelines.settings import PoseSettings
from evproc.pipelines.temporal import FLAG_AMBIGUOUS


@dataclass(frozen=True)
class Pose:
    """Body pose in the camera frame: p_cam = R_cam_body p_body + t_cam_body."""

    R_cam_body: np.ndarray
    """(3, 3) rotation."""
    t_cam_body: np.ndarray
    """(3,) body origin in the camera frame, m."""
    residual_px: float
    """RMS reprojection residual over the LEDs used, px."""
    n_leds: int
    """LEDs used."""
    ambiguous: bool
    """Another pose explains the blobs about as well."""
    q_xyzw: tuple[float, float, float, float] | None = None
    """Quaternion of R_cam_body as :func:`quaternion_xyzw` gives it, if already computed."""

    def as_row(self) -> dict[str, object]:
        qx, qy, qz, qw = self.q_xyzw if self.q_xyzw is not None else quaternion_xyzw(self.R_cam_body)
        x, y, z = (float(v) for v in self.t_cam_body)
        return dict(x_m=x, y_m=y, z_m=z, distance_m=float(np.linalg.norm(self.t_cam_body)), qx=qx, qy=qy,
                    qz=qz, qw=qw, n_leds=self.n_leds, residual_px=self.residual_px,
                    flags=int(FLAG_AMBIGUOUS) if self.ambiguous else 0, valid=True)


_from_matrix = jax.jit(so3.from_matrix)


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """Hamilton quaternion (x, y, z, w), w >= 0, of a (3, 3) rotation (``evproc.kernels.so3.from_matrix``)."""
    # numpy in, one list out: a jnp.asarray transfer per call made each call 5x slower (225 vs 40 us CPU).
    return tuple(np.asarray(_from_matrix(np.asarray(R, np.float64))).tolist())


def _scores(camera: Camera, R, t, pixels, points, normals, used, min_facing_cos):
    """(rms (H,) px, plausible (H,) bool, facing (H,) mean cosine) of pose hypotheses over the
    ``used`` (N,) LEDs (inside jit).

    Plausible: every LED in front of the camera, projecting inside the model's domain, and its
    emission axis turned towards the camera by a cosine >= min_facing_cos.
    """
    n = jnp.sum(used)
    p_cam = jnp.einsum("hij,nj->hni", R, points) + t[:, None, :]
    uv, ok = project(camera, p_cam)
    n_cam = jnp.einsum("hij,nj->hni", R, normals)
    cos = jnp.einsum("hni,hni->hn", n_cam, -p_cam) / jnp.maximum(jnp.linalg.norm(p_cam, axis=-1), 1e-12)
    plausible = jnp.all((ok & (p_cam[..., 2] > 0) & (cos >= min_facing_cos)) | ~used, axis=1)
    rms = jnp.sqrt(jnp.sum(jnp.where(used, jnp.sum((uv - pixels[None]) ** 2, axis=-1), 0.0), axis=1) / n)
    return jnp.where(jnp.isfinite(rms), rms, jnp.inf), plausible, jnp.sum(jnp.where(used, cos, 0.0), axis=1) / n


def _refine(R, t, bearings, points, iterations: int, mask=None):
    mask = jnp.ones(points.shape[0], points.dtype) if mask is None else mask
    unit = bearings / jnp.linalg.norm(bearings, axis=-1, keepdims=True)
    return refine_one(R, t, points, unit, mask, PnpSettings(n_iterations=iterations, loss="l2"))[:2]


def refine_pose(R, t, bearings, points, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the bearing-sphere tangent residuals (fisheye-safe), n >= 4 points.

    The kernel's PnP refinement (``evproc.kernels.pnp``) with a plain least-squares loss: the
    hypothesis it starts from was already chosen by the visibility test, so no robust loss is needed.
    """
    f64 = partial(np.asarray, dtype=np.float64)
    R, t = _refine_jit(f64(R), f64(t), f64(bearings), f64(points), iterations)
    return np.asarray(R), np.asarray(t)


_refine_jit = jax.jit(_refine, static_argnames=("iterations",))


def _hypotheses(camera: Camera, pixels, points, normals, used, min_facing_cos):
    """Every P3P root of every LED triple of one window over N padded LEDs (``used`` (N,) the real
    ones) and its scores: (bearings (N, 3), ok_px (N,), R (H, 3, 3), t (H, 3), rms (H,), plausible
    (H,), facing (H,)), H = 4 C(N, 3); ``plausible`` is :func:`_scores`' visibility test and a valid
    root of a triple without padding LEDs."""
    N = points.shape[0]
    bearings, ok_px = unproject(camera, pixels)
    triples = np.array(list(combinations(range(N), 3)))
    R, t, ok = p3p(bearings[triples], points[triples])
    ok &= jnp.all(used[triples], axis=1)[:, None]  # a triple with a padding LED is no hypothesis
    R, t, ok = R.reshape(-1, 3, 3), t.reshape(-1, 3), ok.reshape(-1)
    rms, plausible, facing = _scores(camera, R, t, pixels, points, normals, used, min_facing_cos)
    return bearings, ok_px, R, t, rms, plausible & ok, facing  # invalid P3P roots are no hypotheses at all


@program(static_argnames=("iterations",))
def _solve(camera: Camera, pixels, points, normals, used, min_facing_cos, max_residual_px, ambiguity_ratio, *,
           iterations: int):
    """The whole of :func:`solve_constellation` as one program over N padded LEDs, ``used`` (N,)
    the real ones: one dispatch per window instead of ~8 small ones (5-7 -> ~1 CPU-ms per window),
    and one program per marker size instead of one per number of LEDs found (each costs ~1.5 s of
    tracing and lowering in every process, bench/pipeline.py).

    Returns (found () bool, R (3, 3), t (3,), rms_px (), ambiguous () bool, q_xyzw (4,)).
    """
    n = jnp.sum(used)
    bearings, ok_px, R, t, rms, plausible, facing = _hypotheses(camera, pixels, points, normals, used,
                                                                 min_facing_cos)
    # With 3 LEDs every P3P root reprojects exactly: rank by how squarely the LEDs face the camera.
    # With 4+, the extra LEDs decide: rank by residual.
    key = jnp.where(plausible, jnp.where(n == 3, -facing, rms), jnp.inf)
    best = jnp.argmin(key)
    Rb, tb = R[best], t[best]
    Rr, tr = _refine(Rb, tb, bearings, points, iterations, used.astype(points.dtype))
    rms_r = _scores(camera, Rr[None], tr[None], pixels, points, normals, used, -1.0)[0][0]
    Rb, tb, rms_b = jnp.where(n >= 4, Rr, Rb), jnp.where(n >= 4, tr, tb), jnp.where(n >= 4, rms_r, rms[best])
    distinct = plausible & (jnp.linalg.norm(t - tb, axis=1) > 0.05 * jnp.maximum(jnp.linalg.norm(tb), 1e-9))
    ambiguous = jnp.where(n == 3, jnp.any(distinct), jnp.any(distinct & (rms <= ambiguity_ratio * rms_b + 0.5)))
    found = jnp.all(ok_px | ~used) & jnp.any(plausible) & (rms_b <= max_residual_px)
    return found, Rb, tb, rms_b, ambiguous, so3.from_matrix(Rb)


@program()
def _roots(camera: Camera, pixels, points, normals, used, min_facing_cos):
    """Every P3P root of every LED triple of W windows ((W, N, 2) pixels, (W, N) ``used``) that
    passes :func:`_scores`' visibility test (over the used LEDs): (R (W, H, 3, 3), t (W, H, 3),
    plausible (W, H)), H = 4 C(N, 3)."""
    def one(px, use):
        _, ok_px, R, t, _, plausible, _ = _hypotheses(camera, px, points, normals, use, min_facing_cos)
        return R, t, plausible & jnp.all(ok_px | ~use)

    return jax.vmap(one)(pixels, used)


def p3p_roots(camera: Camera, pixels: np.ndarray, used: np.ndarray, points_body: np.ndarray,
              normals_body: np.ndarray, settings: PoseSettings, *, pad_windows: int = 64
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All plausible P3P poses of W windows that see exactly 3 LEDs: ``pixels`` (W, L, 2) px of the
    marker's L LEDs, ``used`` (W, L) bool (3 True per row). Returns (R (W, 4, 3, 3), t (W, 4, 3),
    ok (W, 4)): P3P's up to four roots (Ding et al. 2023) that put every LED in front of the camera,
    inside the lens's domain and facing it (``settings.min_facing_cos``), in P3P's order (no
    meaning). :func:`solve_constellation` keeps one of them (the most squarely facing); all of them
    reproject the three LEDs exactly, so only that facing rank and the motion between windows tell
    them apart (:mod:`evproc.pipelines.batch_init`). Windows are padded to a multiple of ``pad_windows``
    (one compiled program per size)."""
    pixels, used = np.asarray(pixels, np.float64), np.asarray(used, bool)
    w, n_led = used.shape
    if np.any(used.sum(axis=1) != 3):
        raise ValueError("p3p_roots: every window must use exactly 3 LEDs")
    size = max(-(-w // pad_windows) * pad_windows, pad_windows)
    px = np.concatenate([pixels, np.zeros((size - w, n_led, 2))])
    use = np.concatenate([used, np.tile(np.arange(n_led) < 3, (size - w, 1))])
    R, t, ok = jax.device_get(_roots(camera, px, np.asarray(points_body, np.float64),
                                     np.asarray(normals_body, np.float64), use, settings.min_facing_cos))
    R, t, ok = R[:w], t[:w], ok[:w]
    # One LED triple per window is used: at most its 4 roots are ok; keep those 4 slots.
    slot = np.argsort(~ok, axis=1, kind="stable")[:, :4]
    take = np.take_along_axis
    return take(R, slot[..., None, None], axis=1), take(t, slot[..., None], axis=1), take(ok, slot, axis=1)


def solve_constellation(camera: Camera, pixels: np.ndarray, points_body: np.ndarray, normals_body: np.ndarray,
                        settings: PoseSettings, *, pad_to: int | None = None) -> Pose | None:
    """Best pose from (n, 2) identified centroids (px) and their (n, 3) LED positions/normals, n >= 3.

    Hypotheses are the P3P solutions of every LED triple, scored as the module docstring says; the
    best (by facing with 3 LEDs, by residual with 4+) is refined with 4+ LEDs. None when a centroid
    does not unproject, no hypothesis passes the visibility test, or the residual exceeds
    max_residual_px. ``pad_to`` (>= n, e.g. the marker's LED count) pads the LEDs so that every n
    runs the same compiled program.
    """
    n = len(points_body)
    size = max(n, pad_to or n)
    f64 = partial(np.asarray, dtype=np.float64)
    # Padding repeats the first LED (finite values), masked out of every sum and test.
    fill = np.r_[np.arange(n), np.zeros(size - n, int)]
    found, R, t, rms, ambiguous, q = jax.device_get(_solve(
        camera, f64(pixels)[fill], f64(points_body)[fill], f64(normals_body)[fill], np.arange(size) < n,
        settings.min_facing_cos, settings.max_residual_px, settings.ambiguity_ratio,
        iterations=settings.pnp_iterations))
    if not found:
        return None
    return Pose(R, t, float(rms), n, bool(ambiguous), tuple(float(v) for v in q))
