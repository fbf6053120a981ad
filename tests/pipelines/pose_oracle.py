"""Test oracle: the pose solver as it was before issue 18 fused it into one program (numpy control
flow around separate small jitted calls). Kept verbatim so tests/pipelines/test_pose_fused.py can
check the fused solver against it on fresh random constellations."""

from __future__ import annotations

from functools import partial
from itertools import combinations

import jax
import jax.numpy as jnp
import numpy as np

from evproc.kernels.camera import Camera, project, unproject
from evproc.kernels.p3p import p3p
from evproc.kernels.pnp import PnpSettings, refine_one
from evproc.pipelines.pose import Pose
from evproc.pipelines.settings import PoseSettings


def _hypotheses(bearings: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All valid P3P solutions over LED triples: R (H, 3, 3), t (H, 3)."""
    triples = np.array(list(combinations(range(len(points)), 3)))
    R, t, ok = p3p(bearings[triples], points[triples])
    R, t, ok = np.asarray(R).reshape(-1, 3, 3), np.asarray(t).reshape(-1, 3), np.asarray(ok).reshape(-1)
    return R[ok], t[ok]


def _scores(camera: Camera, R, t, pixels, points, normals, min_facing_cos: float):
    """(rms (H,) px, plausible (H,) bool, facing (H,) mean cosine) of pose hypotheses.

    Plausible: every LED in front of the camera, projecting inside the model's domain, and its
    emission axis turned towards the camera by a cosine >= min_facing_cos.
    """
    p_cam = np.einsum("hij,nj->hni", R, points) + t[:, None, :]
    uv, ok = project(camera, p_cam)
    uv, ok = np.asarray(uv), np.asarray(ok)
    n_cam = np.einsum("hij,nj->hni", R, normals)
    cos = np.einsum("hni,hni->hn", n_cam, -p_cam) / np.maximum(np.linalg.norm(p_cam, axis=-1), 1e-12)
    plausible = np.all(ok & (p_cam[..., 2] > 0) & (cos >= min_facing_cos), axis=1)
    rms = np.sqrt(np.mean(np.sum((uv - pixels[None]) ** 2, axis=-1), axis=1))
    return np.where(np.isfinite(rms), rms, np.inf), plausible, cos.mean(axis=1)


@partial(jax.jit, static_argnames=("settings",))
def _refine(R, t, bearings, points, settings: PnpSettings):
    mask = jnp.ones(points.shape[0], points.dtype)
    return refine_one(R, t, points, bearings / jnp.linalg.norm(bearings, axis=-1, keepdims=True), mask,
                       settings)[:2]


def refine_pose(R, t, bearings, points, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the bearing-sphere tangent residuals (fisheye-safe), n >= 4 points.

    The kernel's PnP refinement (``evproc.kernels.pnp``) with a plain least-squares loss: the
    hypothesis it starts from was already chosen by the visibility test, so no robust loss is needed.
    """
    R, t = _refine(jnp.asarray(R, jnp.float64), jnp.asarray(t, jnp.float64), jnp.asarray(bearings, jnp.float64),
                   jnp.asarray(points, jnp.float64), PnpSettings(n_iterations=iterations, loss="l2"))
    return np.asarray(R), np.asarray(t)


def solve_constellation(camera: Camera, pixels: np.ndarray, points_body: np.ndarray, normals_body: np.ndarray,
                        settings: PoseSettings) -> Pose | None:
    """Best pose from (n, 2) identified centroids (px) and their (n, 3) LED positions/normals, n >= 3.

    None when no hypothesis passes the visibility test or the residual exceeds max_residual_px.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    bearings, ok = unproject(camera, pixels)
    bearings = np.asarray(bearings)
    if not np.all(np.asarray(ok)):
        return None
    R, t = _hypotheses(bearings, points_body)
    if len(R) == 0:
        return None
    rms, plausible, facing = _scores(camera, R, t, pixels, points_body, normals_body, settings.min_facing_cos)
    if not plausible.any():
        return None
    # With 3 LEDs every P3P root reprojects exactly: rank by how squarely the LEDs face the camera.
    # With 4+, the extra LEDs decide: rank by residual.
    key = -facing if len(points_body) == 3 else rms
    key = np.where(plausible, key, np.inf)
    best = int(np.argmin(key))
    Rb, tb = R[best], t[best]
    if len(points_body) >= 4:
        Rb, tb = refine_pose(Rb, tb, bearings, points_body, settings.pnp_iterations)
        rms_b = float(_scores(camera, Rb[None], tb[None], pixels, points_body, normals_body, -1.0)[0][0])
    else:
        rms_b = float(rms[best])
    if not rms_b <= settings.max_residual_px:
        return None
    distinct = plausible & (np.linalg.norm(t - tb, axis=1) > 0.05 * max(float(np.linalg.norm(tb)), 1e-9))
    if len(points_body) == 3:
        ambiguous = bool(distinct.any())
    else:
        ambiguous = bool(np.any(rms[distinct] <= settings.ambiguity_ratio * rms_b + 0.5))
    return Pose(Rb, tb, rms_b, len(points_body), ambiguous)
