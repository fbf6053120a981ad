"""Batch (offline, whole-flight) pose estimation of the LED constellation: a pose in every window.

Composes the problem of :mod:`evproc.kernels.batch_pose` from the merged per-window results of the
constellation pipeline: the identified blobs of each window (detections: centroid, area, events,
LED id) and its per-window P3P/PnP pose, if any. Per window and LED, the blobs that kept the LED's
identity are merged by event-weighted centroid (as :func:`evproc.pipelines.constellation.assign_leds`
did). The centroid's pixel noise, per axis (bench/RESULTS.md, issue 17, checks it against the
simulator's true projections)::

    sigma^2 = floor^2 + A / (4 pi n) + s^2 / 2

A / (4 pi n) is the variance of the mean of n events spread over a disc of area A (per axis
A / 4 pi). s is a shift in an unknown direction (hence half per axis) that the event spread does
not show: an LED that appears or vanishes within the window (hidden by the airframe) is seen for
a share rho = n / n_ref of it (n_ref: the running median of that LED's counts) and missed in the
window before or after, so its centroid is the mean image position over that share,
s = (1 - rho) / 2 * (image speed) * (window length) off the window centre's; a blob with more
events than its LED's usual count has a foreign share f = (n - n_ref) / n (a merged reflection)
up to its radius away, s = f sqrt(A / pi). The floor is what is left (pixel grid, calibration).

Along the LED's image motion u (px/s) the centroid has a further error: it is the image position
at the mean time of the blob's events, not at the window's centre. A blinking LED's events come
in bursts, one lattice of period 1/f (f: the LED's frequency) for each edge polarity, and a
window holds whole periods of it only by chance: the lattice's phase within the window is
uniform, so the mean event time is off the centre by U(-1/(2f), 1/(2f)), variance 1 / (12 f^2),
and the centroid by u times that (``along_px``, its standard deviation times its direction:
u / (f sqrt 12)). bench/RESULTS.md, issue 17, checks it against the simulator (the along-motion
errors scale with image speed and with 1/f).

Two LEDs whose images lie closer than the blob's extent make one connected component with one
LED's identity; with ``merged_blobs`` the flight is solved twice, the second time with such a
blob explained as both LEDs' light (:mod:`evproc.pipelines.batch_merged`).

The solver starts from the path through the windows' pose hypotheses (every P3P root of a 3-LED
window, the per-window pose of a 4+-LED one) that moves least (:mod:`evproc.pipelines.batch_init`),
interpolated in time between them (linear positions, slerp attitudes) and held at the ends.

Windows from the first to the last one with an identified LED get a pose; those farther than
``max_predict_s`` from any window with an LED do not (a long blind stretch is a guess). Flags:
FLAG_PRIOR_DOMINATED (< 2 LEDs: the motion prior carries the pose), FLAG_PREDICTED (no LED).
Long flights are solved in overlapping segments (:func:`segments`), each segment's core kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from evproc.errors import PipelineError
from evproc.kernels.batch_pose import BatchSettings, Problem, Solution, State, solve_batch
from evproc.kernels.camera import Camera
from evproc.pipelines.batch_init import hypotheses, initial_states
from evproc.pipelines.programs import program
from evproc.pipelines.settings import PoseSettings
from evproc.pipelines.temporal import FLAG_AMBIGUOUS, FLAG_PREDICTED, FLAG_PRIOR_DOMINATED

_MIN_REDUNDANCY = 20.0  # rows of redundancy below which a variance factor is too noisy to use
# One round's variance factor is clipped to this: never below 1, the configured noise is a floor.
# Centroid errors that persist over many windows are partly absorbed by the states, so chi^2 /
# redundancy understates them; lowered, the factor made the bounds overconfident (bench/RESULTS.md,
# issue 17).
_FACTOR_RANGE = (1.0, 100.0)
_CONVERGED = 0.05  # a process-noise factor within this of 1 leaves the solution as it is



@program(static_argnames=("settings",))
def _solve_flat(camera: Camera, x0: State, prob: Problem, settings: BatchSettings) -> tuple:
    """solve_batch with its Solution as plain tuples (an exported program's results must be of
    registered tree types)."""
    sol = solve_batch.__wrapped__(camera, x0, prob, settings)
    return (tuple(sol.state), *sol[1:])


def _solve_batch(camera: Camera, x0: State, prob: Problem, settings: BatchSettings) -> Solution:
    """solve_batch as a pipeline program: a fresh process (the client of every run) loads its
    exported copy instead of tracing and lowering it (bench/RESULTS.md, issue 18)."""
    state, *rest = _solve_flat(camera, x0, prob, settings=settings)
    return Solution(State(*state), *rest)

SIGMA_COLUMNS = ("sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_distance_m")
"""Per-pose 1-sigma marginal position uncertainty columns (camera frame axes and along the line of sight)."""


@dataclass(frozen=True)
class BatchEstimatorSettings:
    """Whole-flight estimation (``estimator: batch``)."""

    solver: BatchSettings = field(default_factory=BatchSettings)
    """Robust loss, weak priors and LM iterations (evproc.kernels.batch_pose)."""
    jerk_psd: float = 4.0
    """White jerk power spectral density of the constant-acceleration prior (the default
    ``solver.motion``), m^2/s^5: Singer's manoeuvre model, an acceleration of rms a and correlation
    time tau driven by white jerk of PSD 2 a^2 / tau; 4 is a quadrotor manoeuvring at 1.4 m/s^2
    rms over 1 s (the same a and tau as ``accel_psd``)."""
    angular_jerk_psd: float = 4.0
    """White angular-jerk power spectral density of the constant-acceleration prior, rad^2/s^5 (as
    ``jerk_psd``: 1 rad/s^2 rms over 0.5 s, the same as ``angular_accel_psd``)."""
    accel_psd: float = 4.0
    """White linear-acceleration power spectral density of the constant-velocity prior
    (``solver.motion: constant_velocity``), m^2/s^3: the low-frequency PSD 2 a^2 tau of an
    acceleration of rms a that decorrelates over tau; 4 is a quadrotor manoeuvring at 1.4 m/s^2
    rms over 1 s."""
    angular_accel_psd: float = 1.0
    """White angular-acceleration power spectral density of the constant-velocity prior, rad^2/s^3
    (as ``accel_psd``: 1 rad/s^2 rms over 0.5 s, a pilot's yaw swings and the tilts that accelerate)."""
    pixel_floor_px: float = 0.01
    """Centroid noise that neither the events' spread nor a partly seen window explains, px (the
    pixel grid's bias of a few-pixel blob's centroid; add a real camera's calibration error here)."""
    coherence_median_windows: int = 100
    """Half-width of the running median of each LED's tone coherence that a merged blob's is
    compared with, detections (2 s at 50 windows/s: merged stretches last 0.4-0.6 s, bench/RESULTS.md,
    issue 17, so they stay a minority of it)."""
    count_median_windows: int = 12
    """Half-width of the running medians of each LED's event counts and image speeds that a blob
    is compared with (the share of a window it was seen in, a merged share), detections."""
    merged_blobs: bool = True
    """Explain a blob with a neighbouring LED predicted within it and without a blob of its own as
    both LEDs' light (:mod:`evproc.pipelines.batch_merged`; a second solve, only where the first
    finds such a blob)."""
    merged_refined: bool = False
    """With ``merged_blobs``: a neighbour whose blob lies outside the merged blob's extent from its
    predicted image (its identity on its ground reflection) counts as without a blob of its own; the
    share's reference median leaves out the blobs a first round finds merged; and the share's
    variance is raised by its AR(1) correlation over the run of merged blobs
    (:func:`evproc.pipelines.batch_merged._merged_share`).
    Each is closer to the simulator's truth, but off by default: four fisheye flights' 1-sigma
    shares went 58.1 / 74.1 / 71.3 / 77.1 -> 60.5 / 75.6 / 79.6 / 83.7 % (each +- 7-11; bench/RESULTS.md,
    issue 17)."""
    calibration_rounds: int = 3
    """Rounds of variance-component estimation: each re-solves with the pixel noise scaled up by the
    measurements' chi^2 / redundancy where that exceeds 1 (Foerstner 1979), so noisier data than
    configured widen the reported sigmas; 0: keep the configured noise, rounds."""
    process_factor_range: tuple[float, float] = (1.0, 1.0)
    """Bounds of the process-noise PSDs, estimated in the calibration rounds, relative to the
    configured ones (:attr:`psds`); (1, 1) keeps them (e.g. (0.01, 100): estimate them from the
    flight; bench/RESULTS.md, issue 17, measures both), 1."""
    max_predict_s: float = 0.5
    """Windows farther than this from any window with an identified LED get no pose, s."""
    segment_s: float = 60.0
    """Core length of one solved segment of a long flight, s."""
    halo_s: float = 2.0
    """Overlap solved on each side of a segment's core and dropped, s (how far one window's
    information reaches through the motion prior; see docs/run.md)."""
    pad_windows: int = 256
    """Windows per segment are padded to a multiple of this (compiled programs are reused), windows."""
    init_roots: bool = True
    """Initialise from every P3P root of the 3-LED windows, the path through them that moves least
    (:mod:`evproc.pipelines.batch_init`); False: from the per-window solver's one pose per window
    (the one it ranks first), along the same path."""
    init_alternative_cost: float = 0.1
    """Cost of keeping, in one window, a P3P root other than the per-window solver's pick, in units
    of a dropped window (:mod:`evproc.pipelines.batch_init`): a run of picks that needs two moves of
    the full reach to join its neighbours is left for the other roots when shorter than 2 / this, 1."""
    init_max_speed_mps: float = 10.0
    """Fastest plausible motion between two per-window poses that initialise the solver, m/s."""
    init_tolerance: float = 0.1
    """... plus this fraction of the distance (the per-window poses' own error), 1."""
    init_min_jump_m: float = 0.3
    """... but never less than this, m."""

    def __post_init__(self) -> None:
        for name in ("jerk_psd", "angular_jerk_psd", "accel_psd", "angular_accel_psd", "pixel_floor_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"batch: {name} must be > 0, got {getattr(self, name)}")

    @property
    def psds(self) -> tuple[float, float]:
        """(translation, rotation) PSDs of the configured motion prior (``solver.motion``)."""
        if self.solver.motion == "constant_acceleration":
            return self.jerk_psd, self.angular_jerk_psd
        return self.accel_psd, self.angular_accel_psd


@dataclass(frozen=True)
class FlightProblem:
    """The per-window arrays of a flight (N windows, L LEDs), in window order."""

    t_us: np.ndarray
    """(N,) window centre times, us."""
    uv: np.ndarray
    """(N, L, 2) identified LED centroids, px (0 where absent)."""
    sigma_px: np.ndarray
    """(N, L) isotropic centroid noise, px."""
    along_px: np.ndarray
    """(N, L, 2) centroid noise along the LED's image motion (direction times standard deviation), px."""
    mask: np.ndarray
    """(N, L) bool: LED j was identified in window k."""
    init: State
    """Initial states (numpy arrays)."""
    flags: np.ndarray
    """(N,) uint32 flags carried from the per-window stage (overflow, ambiguity)."""
    partner: np.ndarray | None = None
    """(N, L) int: the neighbour merged into LED j's blob (column index; j itself: none); None: no merged blob."""
    share: np.ndarray | None = None
    """(N, L) the partner's share of the blob's events, 1."""
    merge_px: np.ndarray | None = None
    """(N, L, 2) the share's uncertainty times the LEDs' predicted separation, px."""


def _running_median(a: np.ndarray, half: int) -> np.ndarray:
    """Median of a (M,) over the 2 half + 1 samples centred on each (fewer at the ends)."""
    if a.size == 0:
        return a.astype(np.float64)
    pad = np.concatenate([np.full(half, np.nan), a.astype(np.float64), np.full(half, np.nan)])
    return np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1), axis=1)


@dataclass(frozen=True)
class Measurements:
    """The per-window measurement arrays of N windows and L LEDs (see :class:`FlightProblem`)."""

    uv: np.ndarray
    sigma_px: np.ndarray
    along_px: np.ndarray
    mask: np.ndarray
    area_px: np.ndarray
    """(N, L) summed area of LED j's blobs in window k, px^2 (0 where absent)."""
    coherence: np.ndarray | None = None
    """(N, L) event-weighted tone coherence |S(f)|^2 / n^2 of LED j's blobs at its frequency f, 1;
    None: the detections carry no ``snr``."""


def measurements(t_us: np.ndarray, window_us: np.ndarray, blobs: dict[str, np.ndarray], led_ids: np.ndarray,
                 led_freqs_hz: np.ndarray, settings: "BatchEstimatorSettings") -> Measurements:
    """The measurements of the windows ``t_us`` (lengths ``window_us``) from the detection columns of
    LEDs ``led_ids`` blinking at ``led_freqs_hz``; the noise model is the module docstring's."""
    n, n_led = len(t_us), len(led_ids)
    uv, sigma, mask = np.zeros((n, n_led, 2)), np.ones((n, n_led)), np.zeros((n, n_led), bool)
    along = np.zeros((n, n_led, 2))
    lid = np.asarray(blobs["led_id"])
    keep = np.isin(lid, led_ids)
    if not keep.any():
        return Measurements(uv=uv, sigma_px=sigma, along_px=along, mask=mask, area_px=np.zeros((n, n_led)))
    k = np.searchsorted(t_us, blobs["t_us"][keep])
    if np.any(k >= n) or np.any(t_us[np.minimum(k, n - 1)] != blobs["t_us"][keep]):
        raise PipelineError("batch: detections name windows that the pose table lacks")
    j = np.searchsorted(led_ids, lid[keep])
    cell = k * n_led + j
    w = blobs["n_events"][keep].astype(np.float64)
    size = n * n_led
    wsum = np.bincount(cell, w, size).reshape(n, n_led)
    x = np.bincount(cell, w * blobs["x_px"][keep], size).reshape(n, n_led)
    y = np.bincount(cell, w * blobs["y_px"][keep], size).reshape(n, n_led)
    area = np.bincount(cell, blobs["area_px"][keep].astype(np.float64), size).reshape(n, n_led)
    mask = wsum > 0
    uv[mask] = np.stack([x[mask], y[mask]], axis=1) / wsum[mask, None]
    var = settings.pixel_floor_px**2 + area / (4 * np.pi * np.where(mask, wsum, 1.0))
    ts = np.asarray(t_us, np.float64) * 1e-6
    coherence = None
    if "snr" in blobs:
        # Tone coherence |S(f)|^2 / n^2 of the LED's frequency in its blobs, event-weighted (snr = |S|^2 / n).
        coherence = np.bincount(cell, np.asarray(blobs["snr"], np.float64)[keep], size).reshape(n, n_led) \
            / np.where(mask, wsum, 1.0)
    for col in range(n_led):
        seen = np.flatnonzero(mask[:, col])
        ev = wsum[seen, col]
        n_ref = _running_median(ev, settings.count_median_windows)
        # Image speed, px/s: the running median of the LED's speeds between its detections (robust
        # to a stray blob that took the LED's identity).
        vel = np.diff(uv[seen, col], axis=0) / np.maximum(np.diff(ts[seen]), 1e-9)[:, None]
        step = np.linalg.norm(vel, axis=1)
        speed = _running_median(np.concatenate([step[:1], step]), settings.count_median_windows) \
            if seen.size >= 2 else np.zeros(seen.size)
        # Image velocity at each detection (the mean of the steps before and after it), its
        # direction and the running median speed: the mean-event-time error (module docstring).
        if seen.size >= 2:
            v_pad = np.concatenate([vel[:1], vel, vel[-1:]])
            v_at = 0.5 * (v_pad[:-1] + v_pad[1:])
            u = v_at / np.maximum(np.linalg.norm(v_at, axis=1, keepdims=True), 1e-12)
            along[seen, col] = u * (speed / (led_freqs_hz[col] * np.sqrt(12.0)))[:, None]
        # An LED that appears or vanishes (hidden by the airframe, leaving the image) within a window
        # is seen in it for a share rho ~ n / n_ref of the window, and missed in the window before or
        # after: its centroid is the image position's mean over that share, (1 - rho) / 2 of the
        # window's image motion off the window's centre. Fewer events within a run of detections
        # are a dimmer LED (its emission lobe turning away), which leaves the centroid in place.
        prev_seen = np.zeros(seen.size, bool)
        next_seen = np.zeros(seen.size, bool)
        prev_seen[1:] = np.diff(seen) == 1
        next_seen[:-1] = np.diff(seen) == 1
        rho = np.where(prev_seen & next_seen, 1.0, np.minimum(ev / n_ref, 1.0))
        shift = 0.5 * (1.0 - rho) * speed * window_us[seen] * 1e-6
        # More events than the LED's own: a share f of them is foreign (a merged reflection), up to
        # the blob's radius away. A blob explained as two LEDs' light (batch_merged) keeps this term:
        # at a merge's ends the running median mixes merged and own counts (dropped there, the
        # held-out fisheye flight's 1-sigma share fell from 57.6 to 54.5 %, bench/RESULTS.md, issue 17).
        f = np.maximum(ev - n_ref, 0.0) / ev
        shift = np.hypot(shift, f * np.sqrt(area[seen, col] / np.pi))
        var[seen, col] += 0.5 * shift**2  # a shift in an unknown direction: half per axis
    sigma[mask] = np.sqrt(var[mask])
    return Measurements(uv=uv, sigma_px=sigma, along_px=along, mask=mask, area_px=area, coherence=coherence)



def build_problem(poses: dict[str, np.ndarray], blobs: dict[str, np.ndarray], led_ids: np.ndarray,
                  led_freqs_hz: np.ndarray, settings: BatchEstimatorSettings, *, model=None,
                  pose: PoseSettings | None = None) -> FlightProblem | None:
    """The flight's problem from merged per-window pose rows and detections (None: nothing to solve).
    With ``model`` (a ConstellationModel: camera, LED positions and normals) and ``settings.init_roots``
    the initial states follow every P3P root of the 3-LED windows (:mod:`evproc.pipelines.batch_init`;
    ``pose``: the per-window solver's settings, its visibility test), else the per-window poses."""
    t_us = np.asarray(poses["t_us"], np.int64)
    if t_us.size > 1 and np.any(np.diff(t_us) <= 0):
        raise PipelineError("batch: pose rows must be in strictly increasing time order")
    window_us = np.asarray(poses["window_t1_us"], np.int64) - np.asarray(poses["window_t0_us"], np.int64)
    meas = measurements(t_us, window_us, blobs, np.asarray(led_ids), np.asarray(led_freqs_hz, np.float64), settings)
    roots = None
    if model is not None and settings.init_roots:
        roots = hypotheses(poses, meas.uv, meas.mask, model.camera, np.asarray(model.led_positions_m, np.float64),
                           np.asarray(model.led_normals, np.float64), pose or PoseSettings())
    init = initial_states(t_us, poses, settings, roots)
    if init is None or not meas.mask.any():
        return None
    return FlightProblem(t_us=t_us, uv=meas.uv, sigma_px=meas.sigma_px, along_px=meas.along_px, mask=meas.mask,
                         init=init, flags=np.asarray(poses["flags"], np.uint32))



def segments(n: int, core: int, halo: int) -> list[tuple[int, int, int, int]]:
    """(lo, hi, core_lo, core_hi) index ranges covering [0, n): cores tile it, each solved over
    [lo, hi) = core widened by ``halo`` on both sides (clipped)."""
    if core < 1 or halo < 0:
        raise PipelineError(f"batch: segment core {core} and halo {halo} windows must be >= 1 and >= 0")
    out = []
    for c0 in range(0, n, core):
        c1 = min(c0 + core, n)
        out.append((max(c0 - halo, 0), min(c1 + halo, n), c0, c1))
    return out


def solve_segment(camera: Camera, points_m: np.ndarray, t_us: np.ndarray, uv: np.ndarray, sigma_px: np.ndarray,
                  along_px: np.ndarray, mask: np.ndarray, init: State, settings: BatchEstimatorSettings, *,
                  partner: np.ndarray | None = None, share: np.ndarray | None = None,
                  merge_px: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Solve one run of windows (arrays as in :class:`FlightProblem`); states and covariances as numpy.

    The run is padded at its end to a multiple of ``pad_windows`` with windows without LEDs or
    anchors, which the prior carries freely and so do not change the estimate of the real ones.
    """
    n = len(t_us)
    if n < 2:
        raise PipelineError("batch: a segment needs at least 2 windows")
    size = -(-n // settings.pad_windows) * settings.pad_windows
    pad = size - n
    step = float(np.median(np.diff(t_us))) * 1e-6
    psd = settings.psds
    dt = np.concatenate([np.diff(t_us) * 1e-6, np.full(pad, step)])

    def ext(a, fill=None):
        a = np.asarray(a)
        tail = np.repeat(a[-1:], pad, axis=0) if fill is None else np.full((pad,) + a.shape[1:], fill, a.dtype)
        return np.concatenate([a, tail], axis=0)

    prob = Problem(uv=jnp.asarray(ext(uv, 0.0)), sigma_px=jnp.asarray(ext(sigma_px, 1.0)),
                   along_px=jnp.asarray(ext(along_px, 0.0)),
                   mask=jnp.asarray(ext(mask, False)), points_m=jnp.asarray(points_m, jnp.float64),
                   dt_s=jnp.asarray(dt), anchored=jnp.asarray(ext(np.ones(n, bool), False)),
                   psd_translation=jnp.float64(psd[0]), psd_rotation=jnp.float64(psd[1]))
    if partner is not None:
        own = np.broadcast_to(np.arange(mask.shape[1]), (pad,) + mask.shape[1:])
        prob = prob._replace(partner=jnp.asarray(np.concatenate([partner, own]), jnp.int32),
                             share=jnp.asarray(ext(share, 0.0)), merge_px=jnp.asarray(ext(merge_px, 0.0)))
    x0 = State(*(jnp.asarray(ext(a), jnp.float64) for a in init))
    sol = _solve_batch(camera, x0, prob, settings.solver)
    scale_px, scale_psd = 1.0, np.ones(2)
    for _ in range(settings.calibration_rounds):
        # Variance components (Foerstner 1979): each group's chi^2 over its redundancy estimates the
        # factor its variances are off by. Pixels: only raised (see _FACTOR_RANGE). Motion prior,
        # translation and rotation apart: its PSDs are rescaled within ``process_factor_range`` of
        # the configured ones, up or down (empirical Bayes on the process noise). Off by default: a
        # flight's departure from constant velocity is smooth, not white, and centroid errors that
        # persist over windows look like motion, so the estimate over-smooths (the 1-sigma bounds of
        # 3-LED windows fell to 43 % on a simulated flight; bench/RESULTS.md, issue 17).
        red_m = float(sol.redundancy_meas)
        f_m = float(np.clip(float(sol.chi2_meas) / red_m, *_FACTOR_RANGE)) if red_m >= _MIN_REDUNDANCY else 1.0
        red_p, chi2_p = np.asarray(sol.redundancy_prior), np.asarray(sol.chi2_prior)
        raw = np.where(red_p >= _MIN_REDUNDANCY, chi2_p / np.maximum(red_p, 1e-12), 1.0)
        new_psd = np.clip(scale_psd * raw, *settings.process_factor_range)
        f_p = new_psd / scale_psd
        if f_m == 1.0 and np.all(np.abs(f_p - 1.0) <= _CONVERGED):  # a re-solve would repeat this solution
            break
        scale_px *= np.sqrt(f_m)
        scale_psd = new_psd
        merge = None if prob.merge_px is None else prob.merge_px * np.sqrt(f_m)
        prob = prob._replace(sigma_px=prob.sigma_px * np.sqrt(f_m), along_px=prob.along_px * np.sqrt(f_m), merge_px=merge,
                             psd_translation=jnp.float64(psd[0] * scale_psd[0]),
                             psd_rotation=jnp.float64(psd[1] * scale_psd[1]))
        sol = _solve_batch(camera, sol.state, prob, settings.solver)
    return {"t": np.asarray(sol.state.t)[:n], "R": np.asarray(sol.state.R)[:n], "v": np.asarray(sol.state.v)[:n],
            "w": np.asarray(sol.state.w)[:n], "a": np.asarray(sol.state.a)[:n],
            "alpha": np.asarray(sol.state.alpha)[:n], "cov": np.asarray(sol.cov)[:n],
            "res": np.asarray(sol.residual_px)[:n],
            "iterations": int(sol.iterations), "pixel_scale": scale_px,
            "process_scale": tuple(float(f) for f in scale_psd)}


def stitch(parts: list[dict[str, np.ndarray]], bounds: list[tuple[int, int, int, int]]) -> dict[str, np.ndarray]:
    """Concatenate each segment's core rows (segments as returned by :func:`segments`)."""
    keys = [k for k in parts[0] if isinstance(parts[0][k], np.ndarray)]
    return {k: np.concatenate([p[k][c0 - lo:c1 - lo] for p, (lo, _, c0, c1) in zip(parts, bounds)]) for k in keys}


def pose_rows(prob: FlightProblem, sol: dict[str, np.ndarray], led_ids: np.ndarray,
              settings: BatchEstimatorSettings) -> dict[str, np.ndarray]:
    """poses.parquet columns of the windows that get a pose (see the module docstring)."""
    from evproc.kernels.so3 import from_matrix

    n_leds = prob.mask.sum(axis=1)
    seen = np.flatnonzero(n_leds > 0)
    ts = prob.t_us.astype(np.float64) * 1e-6
    # Distance in time to the nearest window with an LED.
    pos = np.clip(np.searchsorted(ts[seen], ts), 1, len(seen) - 1) if len(seen) > 1 else np.zeros(len(ts), int)
    near = np.minimum(np.abs(ts - ts[seen][pos]), np.abs(ts - ts[seen][np.maximum(pos - 1, 0)]))
    keep = (np.arange(len(ts)) >= seen[0]) & (np.arange(len(ts)) <= seen[-1]) & (near <= settings.max_predict_s)
    t, R, cov = sol["t"][keep], sol["R"][keep], sol["cov"][keep]
    q = np.asarray(from_matrix(jnp.asarray(R)))
    Cp = cov[:, :3, :3]
    dist = np.linalg.norm(t, axis=1)
    u = t / np.maximum(dist, 1e-12)[:, None]
    m = prob.mask[keep]
    res = sol["res"][keep]
    cnt = m.sum(axis=1)
    rms = np.where(cnt > 0, np.sqrt(np.sum(res**2, axis=(1, 2)) / np.maximum(cnt, 1)), np.nan)
    flags = prob.flags[keep] & ~np.uint32(FLAG_AMBIGUOUS)
    flags |= np.where(cnt < 2, FLAG_PRIOR_DOMINATED, 0).astype(np.uint32)
    flags |= np.where(cnt == 0, FLAG_PREDICTED, 0).astype(np.uint32)
    used = np.array([",".join(str(int(i)) for i in led_ids[row]) for row in m], dtype="U64")
    return {
        "keep": keep, "x_m": t[:, 0].copy(), "y_m": t[:, 1].copy(), "z_m": t[:, 2].copy(), "distance_m": dist,
        "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3], "n_leds": cnt.astype(np.int16),
        "leds_used": used, "residual_px": rms, "flags": flags.astype(np.uint32),
        "sigma_x_m": np.sqrt(Cp[:, 0, 0]), "sigma_y_m": np.sqrt(Cp[:, 1, 1]), "sigma_z_m": np.sqrt(Cp[:, 2, 2]),
        "sigma_distance_m": np.sqrt(np.einsum("ni,nij,nj->n", u, Cp, u)),
    }
