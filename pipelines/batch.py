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

Two LEDs whose images lie closer than the blob's extent (a distant drone seen edge-on, a wide
lens) make one connected component, which the frequency decoding gives one LED's identity; the
other LED gets no blob. The component's centroid is then the event-weighted mean of both LEDs'
light, shifted towards the hidden neighbour by its share of the events (bench/RESULTS.md, issue 17:
0.22 of the separation, median, at 18 m with a 392 px lens). The share is read from the blob's
tone coherence |S(f)|^2 / n^2 at its LED's frequency f: the tone power counts only that LED's
events, so a foreign share s lowers the coherence to (1 - s)^2 of the LED's own (its running
median over ``coherence_median_windows`` detections), s = 1 - sqrt(rho) for the ratio rho; its
standard deviation is r / (2 sqrt(rho)), r the spread of the ratios above 1 (1.4826 x their median:
foreign light only lowers the coherence). Against the simulator's truth this share is off by
0.016-0.034 rms on merged blobs. With ``merged_blobs`` the flight is solved twice: the first
solve's poses predict every LED's image, and a blob of LED j whose share exceeds twice its
standard deviation, with a neighbour i that has no blob of its own predicted within the blob's
extent (2 sqrt(A / pi)), is explained as both: its prediction is (1 - s) u_j + s u_i
(:mod:`evproc.kernels.batch_pose`), with the share's standard deviation times u_i - u_j as a
further noise direction. Of several such neighbours, the one whose share-weighted mean lies nearest
the centroid (at the first solve) is taken: a neighbour hidden by the airframe often projects as
near.

The solver starts from the path through the windows' pose hypotheses (every P3P root of a 3-LED
window, the per-window pose of a 4+-LED one) that moves least (:mod:`evproc.pipelines.batch_init`),
interpolated in time between them (linear positions, slerp attitudes) and held at the ends.

Windows from the first to the last one with an identified LED get a pose; those farther than
``max_predict_s`` from any window with an LED do not (a long blind stretch is a guess). Flags:
FLAG_PRIOR_DOMINATED (< 2 LEDs: the motion prior carries the pose), FLAG_PREDICTED (no LED).
Long flights are solved in overlapping segments (:func:`segments`), each segment's core kept.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from evproc.errors import PipelineError
from evproc.kernels.batch_pose import BatchSettings, Problem, Solution, State, solve_batch
from evproc.kernels.camera import Camera, project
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
    both LEDs' light (module docstring; a second solve, only where the first finds such a blob)."""
    merged_refined: bool = False
    """With ``merged_blobs``: a neighbour whose blob lies outside the merged blob's extent from its
    predicted image (its identity on its ground reflection) counts as without a blob of its own; the
    share's reference median leaves out the blobs a first round finds merged; and the share's
    variance is raised by its AR(1) correlation over the run of merged blobs (:func:`_merged_share`).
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
    partner: np.ndarray | None = None
    share: np.ndarray | None = None
    merge_px: np.ndarray | None = None


def measurements(t_us: np.ndarray, window_us: np.ndarray, blobs: dict[str, np.ndarray], led_ids: np.ndarray,
                 led_freqs_hz: np.ndarray, settings: "BatchEstimatorSettings",
                 predicted_uv: np.ndarray | None = None) -> Measurements:
    """The measurements of the windows ``t_us`` (lengths ``window_us``) from the detection columns of
    LEDs ``led_ids`` blinking at ``led_freqs_hz``; the noise model is the module docstring's.
    ``predicted_uv`` (N, L, 2), px: every LED's image at a solved pose (NaN: none), which places the
    merged blobs (module docstring); None: none are looked for."""
    n, n_led = len(t_us), len(led_ids)
    uv, sigma, mask = np.zeros((n, n_led, 2)), np.ones((n, n_led)), np.zeros((n, n_led), bool)
    along = np.zeros((n, n_led, 2))
    lid = np.asarray(blobs["led_id"])
    keep = np.isin(lid, led_ids)
    if not keep.any():
        return Measurements(uv=uv, sigma_px=sigma, along_px=along, mask=mask)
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
    merged = None
    if predicted_uv is not None and "snr" in blobs:
        # Tone coherence |S(f)|^2 / n^2 of the LED's frequency in its blobs, event-weighted (snr = |S|^2 / n).
        coherence = np.bincount(cell, np.asarray(blobs["snr"], np.float64)[keep], size).reshape(n, n_led) \
            / np.where(mask, wsum, 1.0)
        s_all, sd_all, sd_noise = np.zeros((n, n_led)), np.zeros((n, n_led)), np.zeros((n, n_led))
        paired = np.zeros((n, n_led), bool)
        # With ``merged_refined`` two rounds: the LED's own merged blobs, all lower, pull its reference
        # median down, so the second round's leaves out the blobs the first explains as merged.
        for _ in range(2 if settings.merged_refined else 1):
            for col in range(n_led):
                seen = np.flatnonzero(mask[:, col])
                s_all[seen, col], sd_all[seen, col], sd_noise[seen, col] = _merged_share(
                    coherence[seen, col], settings.coherence_median_windows, exclude=paired[seen, col])
            # Only a share beyond twice its standard deviation is taken as a merge (a 95 % test).
            merged = _merged_neighbours(uv, area, mask, predicted_uv, s_all, mask & (s_all > 2.0 * sd_all),
                                        off_image_free=settings.merged_refined)
            if not np.any(merged[0] != np.arange(n_led)):
                break
            paired = merged[0] != np.arange(n_led)
    partner = np.broadcast_to(np.arange(n_led), (n, n_led)).copy()
    share, merge = np.zeros((n, n_led)), np.zeros((n, n_led, 2))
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
        # the blob's radius away.
        f = np.maximum(ev - n_ref, 0.0) / ev
        if merged is not None:
            # A neighbour merged into the blob: its share of the events shifts the prediction
            # (module docstring). The isotropic term above stays: at a merge's ends the running
            # median mixes merged and own counts (dropped there, the held-out fisheye flight's
            # 1-sigma share fell from 57.6 to 54.5 %, bench/RESULTS.md, issue 17).
            gated = merged[0][seen, col] != col
            s_hat, s_sd = s_all[seen, col], sd_noise[seen, col]
            partner[seen, col] = merged[0][seen, col]
            share[seen, col] = np.where(gated, s_hat, 0.0)
            merge[seen, col] = np.where(gated, s_sd, 0.0)[:, None] * merged[1][seen, col]
        shift = np.hypot(shift, f * np.sqrt(area[seen, col] / np.pi))
        var[seen, col] += 0.5 * shift**2  # a shift in an unknown direction: half per axis
    sigma[mask] = np.sqrt(var[mask])
    if merged is None or np.all(partner == np.arange(n_led)):
        return Measurements(uv=uv, sigma_px=sigma, along_px=along, mask=mask)
    return Measurements(uv=uv, sigma_px=sigma, along_px=along, mask=mask, partner=partner, share=share,
                        merge_px=merge)


def _merged_neighbours(uv: np.ndarray, area: np.ndarray, mask: np.ndarray, predicted_uv: np.ndarray,
                       share: np.ndarray, foreign: np.ndarray, *, off_image_free: bool = False
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(partner (N, L) int, separation (N, L, 2) px) of each identified blob: among the LEDs without
    a blob of their own whose predicted image lies within 2 sqrt(A / pi) of the blob's LED's, the
    one whose share-weighted mean with it, (1 - s) u_j + s u_i, lies nearest the centroid (partner
    j itself and separation 0 where there is none). ``off_image_free``: a neighbour whose blob lies
    farther than that extent from its predicted image counts as without one."""
    n_led = mask.shape[1]
    gap_vec = predicted_uv[:, None, :, :] - predicted_uv[:, :, None, :]  # [k, j, i]: u_i - u_j
    gap = np.linalg.norm(gap_vec, axis=-1)
    extent = 2.0 * np.sqrt(area / np.pi)
    # A neighbour is free when it has no blob of its own at its image: its identity may sit on a
    # blob far from it (its ground reflection, ~105 px below on the held-out fisheye flight: 26 of
    # 121 merged blobs; bench/RESULTS.md, issue 17), which is not its light.
    off = np.linalg.norm(uv - predicted_uv, axis=-1)  # (N, L): LED i's blob from its image
    own = mask[:, None, :] & ((off[:, None, :] <= extent[:, :, None]) | (not off_image_free))  # [k, j, i]
    free = ~own & ~np.eye(n_led, dtype=bool)[None] & np.isfinite(gap)
    near = free & foreign[:, :, None] & (gap < extent[:, :, None])
    miss = predicted_uv[:, :, None, :] + share[:, :, None, None] * gap_vec - uv[:, :, None, :]
    miss = np.where(near, np.linalg.norm(miss, axis=-1), np.inf)
    best = np.argmin(miss, axis=-1)
    hit = np.isfinite(np.take_along_axis(miss, best[..., None], axis=-1)[..., 0])
    partner = np.where(hit, best, np.arange(n_led)[None, :])
    sep = np.where(hit[..., None], np.take_along_axis(gap_vec, best[..., None, None], axis=2)[:, :, 0], 0.0)
    return partner, sep


def _merged_share(coherence: np.ndarray, half: int, exclude: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(share, its standard deviation, the standard deviation the solve takes) of a neighbour's
    events in an LED's blobs of tone coherence ``coherence`` (M,): the LED's tone power counts only
    its own events, |S(f)|^2 ~ (c n_own)^2, so the coherence |S(f)|^2 / n^2 falls to rho = (1 - s)^2
    of the LED's own, s = 1 - sqrt(rho); its standard deviation r / (2 sqrt(rho)), r the relative
    standard deviation of the LED's own coherence (1.4826 MAD of the deviations d = c / c_med - 1
    above its running median c_med over ``half`` detections each side).

    ``exclude`` (M,) bool: blobs a first round found merged. They are left out of the median (an
    LED's own merges, all lower, pull it down: 27 % of LED 1's reference on the held-out fisheye
    flight, its share 0.038 low; bench/RESULTS.md, issue 17). And the share's error is correlated
    from detection to detection: d, whose departure from the LED's own c_med it is, has a lag-1
    autocorrelation of 0.2-0.97 on the simulated flights (the same bench/RESULTS.md section). With
    d modelled as AR(1) of coefficient phi (the lag-1 autocorrelation of the unmerged d), the
    mean of m consecutive shares has f / m times their variance, f = 1 + 2 sum_(k<m) (1 - k/m)
    phi^k (m the run of merged detections a share lies in), not 1 / m: the solve, which takes the
    shares as independent, gets each one's variance times f (the third value), so it weighs the
    run right. The test of a single share against 0 takes the second value, without f.
    """
    c = np.asarray(coherence, np.float64)
    ex = np.zeros(c.size, bool) if exclude is None else np.asarray(exclude, bool)
    with np.errstate(all="ignore"):  # cells without a coherence: NaN, left out of the medians
        ref = _running_median(np.where(ex, np.nan, c), half)
        ratio = c / ref
    d = ratio - 1.0
    good = np.isfinite(d) & ~ex
    # Foreign light only lowers the coherence: the spread from the deviations above the median
    # (the merged blobs below it would widen a two-sided MAD).
    up = d[good & (d > 0)]
    spread = 1.4826 * np.median(up) if up.size else 0.0
    rho = np.clip(np.where(np.isfinite(ratio), ratio, 1.0), 1e-6, 1.0)
    sd = spread / (2.0 * np.sqrt(rho))
    factor = _ar1_run_factor(ex, _lag1(d, np.flatnonzero(good), spread)) if ex.any() else np.ones(c.size)
    return 1.0 - np.sqrt(rho), sd, sd * np.sqrt(factor)


_MAX_PHI = 0.98  # the AR(1) coefficient at most: its effective-sample factor (1 + phi) / (1 - phi) stays under 100


def _lag1(d: np.ndarray, good: np.ndarray, spread: float) -> float:
    """Lag-1 autocorrelation of d (M,) over consecutive detections both in ``good`` (indices),
    clipped to [0, _MAX_PHI]; d winsorised at 3 ``spread`` (an unflagged merge is an outlier)."""
    both = good[:-1][np.diff(good) == 1]
    if both.size < 5 or not spread > 0:
        return 0.0
    x = np.clip(d, -3 * spread, 3 * spread)
    a, b = x[both], x[both + 1]
    den = np.sqrt(np.sum((a - a.mean()) ** 2) * np.sum((b - b.mean()) ** 2))
    return float(np.clip(np.sum((a - a.mean()) * (b - b.mean())) / den, 0.0, _MAX_PHI)) if den > 0 else 0.0


def _ar1_run_factor(run: np.ndarray, phi: float) -> np.ndarray:
    """(M,) f = 1 + 2 sum_(k<m) (1 - k/m) phi^k of the run of consecutive True ``run`` (M,) bool each
    detection lies in (m its length; 1 outside runs): the variance of the mean of m AR(1) samples
    of coefficient phi, relative to m independent ones."""
    f = np.ones(run.size)
    if phi <= 0:
        return f
    edges = np.flatnonzero(np.diff(np.concatenate([[0], run.astype(np.int8), [0]])))
    for lo, hi in zip(edges[::2], edges[1::2]):
        m = hi - lo
        k = np.arange(1, m)
        f[lo:hi] = 1.0 + 2.0 * np.sum((1.0 - k / m) * phi**k)
    return f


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


def predicted_images(camera: Camera, points_m: np.ndarray, sol: dict[str, np.ndarray]) -> np.ndarray:
    """(N, L, 2) every LED's image at the solved poses ``sol`` (t, R), px (NaN outside the lens's domain)."""
    p = np.einsum("nij,lj->nli", sol["R"], np.asarray(points_m, np.float64)) + sol["t"][:, None]
    uv, ok = project(camera, jnp.asarray(p))
    return np.where(np.asarray(ok)[..., None], np.asarray(uv, np.float64), np.nan)


def with_merged_blobs(prob: FlightProblem, poses: dict[str, np.ndarray], blobs: dict[str, np.ndarray],
                      led_ids: np.ndarray, led_freqs_hz: np.ndarray, predicted_uv: np.ndarray,
                      settings: BatchEstimatorSettings) -> FlightProblem | None:
    """The problem again with its merged blobs placed from ``predicted_uv`` (:func:`predicted_images`
    at a first solve's poses); None when no blob is merged (the first solve stands). It keeps the
    first problem's initial states: solved from the first solution instead, the same minimum took
    67-91 iterations rather than 26-34 (bench/RESULTS.md, issue 17)."""
    window_us = np.asarray(poses["window_t1_us"], np.int64) - np.asarray(poses["window_t0_us"], np.int64)
    meas = measurements(prob.t_us, window_us, blobs, np.asarray(led_ids), np.asarray(led_freqs_hz, np.float64),
                        settings, predicted_uv)
    if meas.partner is None:
        return None
    return dataclasses.replace(prob, uv=meas.uv, sigma_px=meas.sigma_px, along_px=meas.along_px, mask=meas.mask,
                               partner=meas.partner, share=meas.share, merge_px=meas.merge_px)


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
