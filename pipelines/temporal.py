"""Temporal post-processing of per-window positions, shared by all pipelines.

Runs after the chunks are merged (it carries state from window to window, so running it on
the merged series in time order keeps results independent of the chunking). Three stages,
each switchable: outlier gating (the ring papers' post-processing that drops a detection
jumping too far from the previous one), the alpha filter of stereo-indoor-positioning
eq. (8), and an offline constant-velocity Kalman filter with Rauch-Tung-Striebel smoothing.
Loops run over output windows (10-1000 Hz), never over events.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLAG_GATED = np.uint32(1)
"""poses.parquet flags bit 0: rejected by the outlier gate."""
FLAG_SMOOTHED = np.uint32(2)
"""Bit 1: position replaced by the alpha filter or the Kalman smoother."""
FLAG_AMBIGUOUS = np.uint32(4)
"""Bit 2: the pose solver had several near-equal solutions."""
FLAG_OVERFLOW = np.uint32(8)
"""Bit 3: the window exceeded a detection capacity (active pixels or blobs); some were not analysed."""
FLAG_PRIOR_DOMINATED = np.uint32(16)
"""Bit 4 (batch estimator): fewer than 2 LEDs in the window; the motion prior carries the pose."""
FLAG_PREDICTED = np.uint32(32)
"""Bit 5 (batch estimator): no LED in the window; the pose is the motion prior's prediction."""


@dataclass(frozen=True)
class GateSettings:
    """Reject a position too far from the last accepted one (ring papers' jump rejection)."""

    enabled: bool = True
    """Whether the gate runs."""
    max_jump_m: float = 0.5
    """Allowed distance from the last accepted position at zero time gap, m."""
    max_speed_mps: float = 15.0
    """Allowed growth of the jump with the time since the last accepted position, m/s."""
    reset_after: int = 5
    """Consecutive rejections after which the gate accepts again (the track was lost), windows."""


@dataclass(frozen=True)
class AlphaSettings:
    """Exponential smoothing y_n = a x_n + (1 - a) y_(n-1), stereo-indoor-positioning eq. (8)."""

    enabled: bool = False
    """Whether the alpha filter runs."""
    alpha: float = 0.09
    """Weight of the new measurement (the paper's 0.09), 1."""


@dataclass(frozen=True)
class KalmanSettings:
    """Offline constant-velocity Kalman filter + RTS smoother, per axis, white-acceleration model."""

    enabled: bool = False
    """Whether the smoother runs."""
    accel_psd: float = 4.0
    """Power spectral density of the white acceleration, m^2/s^3."""
    meas_sigma_m: float = 0.05
    """Position measurement standard deviation, m."""
    init_speed_sigma_mps: float = 5.0
    """Prior standard deviation of the initial speed, m/s."""


@dataclass(frozen=True)
class TemporalSettings:
    """All temporal post-processing, applied in order: gate, alpha filter, Kalman smoother."""

    gate: GateSettings = field(default_factory=GateSettings)
    """Outlier gate."""
    alpha: AlphaSettings = field(default_factory=AlphaSettings)
    """Alpha filter (eq. 8)."""
    kalman: KalmanSettings = field(default_factory=KalmanSettings)
    """Kalman filter + RTS smoother."""


def _check(t_us: np.ndarray, pos: np.ndarray, valid: np.ndarray) -> None:
    if pos.ndim != 2 or t_us.shape != pos.shape[:1] or valid.shape != t_us.shape:
        raise ValueError(f"temporal: expected t_us (N,), pos (N, D), valid (N,); got "
                         f"{t_us.shape}, {pos.shape}, {valid.shape}")
    if t_us.size > 1 and np.any(np.diff(t_us) <= 0):
        raise ValueError("temporal: t_us must be strictly increasing")


def gate_outliers(t_us: np.ndarray, pos: np.ndarray, valid: np.ndarray, settings: GateSettings) -> np.ndarray:
    """Accepted mask (N,): valid and within max_jump_m + max_speed_mps * dt of the last accepted.

    t_us (N,) int64 us; pos (N, D) m; valid (N,) bool.
    """
    _check(t_us, pos, valid)
    accepted = valid.copy()
    if not settings.enabled:
        return accepted
    last, last_t, misses = None, 0, 0
    for i in np.flatnonzero(valid):
        if last is not None and misses < settings.reset_after:
            allowed = settings.max_jump_m + settings.max_speed_mps * (t_us[i] - last_t) * 1e-6
            if np.linalg.norm(pos[i] - last) > allowed:
                accepted[i] = False
                misses += 1
                continue
        last, last_t, misses = pos[i], t_us[i], 0
    return accepted


def alpha_filter(pos: np.ndarray, valid: np.ndarray, settings: AlphaSettings) -> np.ndarray:
    """Eq. (8) over valid samples, (N, D) -> (N, D); NaN where not valid (the state is held).

    The paper starts from a known initial position; we start from the first valid sample.
    """
    if not 0.0 < settings.alpha <= 1.0:
        raise ValueError(f"temporal: alpha must be in (0, 1], got {settings.alpha!r}")
    out = np.full(pos.shape, np.nan)
    state = None
    for i in np.flatnonzero(valid):
        state = pos[i] if state is None else settings.alpha * pos[i] + (1.0 - settings.alpha) * state
        out[i] = state
    return out


def kalman_smooth(t_us: np.ndarray, pos: np.ndarray, valid: np.ndarray,
                  settings: KalmanSettings) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity filter + RTS smoother; (N, D) positions and (N, D) velocities, m and m/s.

    State per axis s = [p, v]; F = [[1, dt], [0, 1]]; Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    (white acceleration of PSD q); H = [1, 0]; R = sigma^2. All axes share F, Q, R, so they
    share the 2x2 covariance and the D axes are filtered as D columns at once. Windows without
    a measurement are predicted only. Output covers windows from the first valid one on
    (NaN before it).
    """
    _check(t_us, pos, valid)
    n, d = pos.shape
    out_p, out_v = np.full((n, d), np.nan), np.full((n, d), np.nan)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return out_p, out_v
    i0 = idx[0]
    q, r = settings.accel_psd, settings.meas_sigma_m**2
    m = n - i0
    xs_f, ps_f = np.zeros((m, 2, d)), np.zeros((m, 2, 2))
    xs_p, ps_p, fs = np.zeros((m, 2, d)), np.zeros((m, 2, 2)), np.zeros((m, 2, 2))
    x = np.stack([pos[i0], np.zeros(d)])
    p = np.diag([r, settings.init_speed_sigma_mps**2])
    for k in range(m):
        i = i0 + k
        if k > 0:
            dt = (t_us[i] - t_us[i - 1]) * 1e-6
            f = np.array([[1.0, dt], [0.0, 1.0]])
            qk = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
            x, p = f @ x, f @ p @ f.T + qk
            fs[k] = f
        xs_p[k], ps_p[k] = x, p
        if valid[i] and k > 0:
            s = p[0, 0] + r
            gain = p[:, 0] / s
            x = x + np.outer(gain, pos[i] - x[0])
            p = p - np.outer(gain, p[0, :])
        xs_f[k], ps_f[k] = x, p
    xs, ps = xs_f.copy(), ps_f.copy()
    for k in range(m - 2, -1, -1):
        c = ps_f[k] @ fs[k + 1].T @ np.linalg.inv(ps_p[k + 1])
        xs[k] = xs_f[k] + c @ (xs[k + 1] - xs_p[k + 1])
        ps[k] = ps_f[k] + c @ (ps[k + 1] - ps_p[k + 1]) @ c.T
    out_p[i0:], out_v[i0:] = xs[:, 0, :], xs[:, 1, :]
    return out_p, out_v


def apply_temporal(t_us: np.ndarray, pos: np.ndarray, valid: np.ndarray,
                   settings: TemporalSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gate, then alpha filter, then Kalman smoother.

    Returns (pos_out (N, D), valid_out (N,), flags (N,) uint32 with FLAG_GATED/FLAG_SMOOTHED).
    Gated windows lose their position (NaN, not valid); the smoother fills no gaps, it only
    replaces positions of windows that had an accepted measurement.
    """
    t_us, pos, valid = np.asarray(t_us), np.asarray(pos, dtype=np.float64), np.asarray(valid, dtype=bool)
    _check(t_us, pos, valid)
    accepted = gate_outliers(t_us, pos, valid, settings.gate)
    flags = np.where(valid & ~accepted, FLAG_GATED, np.uint32(0)).astype(np.uint32)
    out = np.where(accepted[:, None], pos, np.nan)
    if settings.alpha.enabled:
        out = alpha_filter(out, accepted, settings.alpha)
    if settings.kalman.enabled:
        smoothed, _ = kalman_smooth(t_us, out, accepted, settings.kalman)
        out = np.where(accepted[:, None], smoothed, np.nan)
    if settings.alpha.enabled or settings.kalman.enabled:
        flags |= np.where(accepted, FLAG_SMOOTHED, np.uint32(0)).astype(np.uint32)
    return out, accepted, flags
