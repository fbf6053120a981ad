"""Temporal post-processing against independent references (batch least squares, scipy lfilter)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from evproc.pipelines.temporal import (
    FLAG_GATED, FLAG_SMOOTHED, AlphaSettings, GateSettings, KalmanSettings, TemporalSettings,
    alpha_filter, apply_temporal, gate_outliers, kalman_smooth,
)


def batch_map_positions(t_us, z, valid, s: KalmanSettings):
    """The smoother's mean is the MAP of the linear-Gaussian chain: solve the normal equations."""
    idx = np.flatnonzero(valid)
    i0 = idx[0]
    t = t_us[i0:] * 1e-6
    m = len(t)
    n = 2 * m
    rows, rhs, w = [], [], []

    def add(coeffs, value, weight):
        row = np.zeros(n)
        for j, c in coeffs:
            row[j] = c
        rows.append(row), rhs.append(value), w.append(weight)

    r = s.meas_sigma_m**2
    add([(0, 1.0)], z[i0], 1 / r)
    add([(1, 1.0)], 0.0, 1 / s.init_speed_sigma_mps**2)
    for k in range(1, m):
        dt = t[k] - t[k - 1]
        q = s.accel_psd * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        # Dynamics residual e = x_k - F x_(k-1) ~ N(0, Q): whiten with Q^(-1/2).
        li = np.linalg.cholesky(np.linalg.inv(q))
        f = np.array([[1.0, dt], [0.0, 1.0]])
        blk = np.zeros((2, n))
        blk[:, 2 * k:2 * k + 2] = np.eye(2)
        blk[:, 2 * k - 2:2 * k] = -f
        for row in li.T @ blk:
            rows.append(row), rhs.append(0.0), w.append(1.0)
        if valid[i0 + k]:
            add([(2 * k, 1.0)], z[i0 + k], 1 / r)
    a = np.array(rows) * np.sqrt(np.array(w))[:, None]
    b = np.array(rhs) * np.sqrt(np.array(w))
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    return x[0::2], x[1::2]


@pytest.mark.parametrize("trial", range(4))
def test_rts_equals_batch_least_squares(rng, trial):
    n, d = int(rng.integers(5, 60)), int(rng.integers(1, 4))
    t_us = np.cumsum(rng.integers(1_000, 200_000, size=n)).astype(np.int64)
    z = rng.normal(size=(n, d)).cumsum(axis=0)
    valid = rng.random(n) < 0.8
    valid[int(rng.integers(0, 3))] = True
    s = KalmanSettings(enabled=True, accel_psd=float(rng.uniform(0.1, 10)),
                       meas_sigma_m=float(rng.uniform(0.01, 0.5)), init_speed_sigma_mps=float(rng.uniform(0.5, 5)))
    p, v = kalman_smooth(t_us, z, valid, s)
    i0 = np.flatnonzero(valid)[0]
    assert np.all(np.isnan(p[:i0]))
    for axis in range(d):
        ref_p, ref_v = batch_map_positions(t_us, z[:, axis], valid, s)
        np.testing.assert_allclose(p[i0:, axis], ref_p, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(v[i0:, axis], ref_v, rtol=1e-6, atol=1e-7)


def test_kalman_recovers_constant_velocity_exactly():
    t_us = np.arange(50, dtype=np.int64) * 100_000
    truth = np.stack([1.0 + 2.0 * t_us * 1e-6, -3.0 + 0.5 * t_us * 1e-6, np.full(50, 7.0)], axis=1)
    p, v = kalman_smooth(t_us, truth, np.ones(50, bool),
                         KalmanSettings(enabled=True, accel_psd=1e-12, init_speed_sigma_mps=100.0))
    np.testing.assert_allclose(p, truth, atol=1e-6)
    np.testing.assert_allclose(v[-1], [2.0, 0.5, 0.0], atol=1e-5)


def test_kalman_reduces_noise(rng):
    t_us = np.arange(400, dtype=np.int64) * 10_000
    truth = np.stack([np.sin(t_us * 1e-6), np.cos(t_us * 1e-6), 0.1 * t_us * 1e-6], axis=1)
    z = truth + rng.normal(scale=0.05, size=truth.shape)
    p, _ = kalman_smooth(t_us, z, np.ones(400, bool), KalmanSettings(enabled=True))
    assert np.sqrt(np.mean((p - truth) ** 2)) < 0.5 * np.sqrt(np.mean((z - truth) ** 2))


def test_alpha_filter_matches_lfilter_eq8(rng):
    a = 0.09
    z = rng.normal(size=(200, 2))
    valid = np.ones(200, bool)
    valid[[0, 1]] = False
    out = alpha_filter(z, valid, AlphaSettings(enabled=True, alpha=a))
    for axis in range(2):
        x = z[2:, axis]
        ref, _ = scipy.signal.lfilter([a], [1, -(1 - a)], x[1:], zi=[(1 - a) * x[0]])
        np.testing.assert_allclose(out[3:, axis], ref, rtol=1e-12)
        assert out[2, axis] == x[0]
    assert np.all(np.isnan(out[:2]))


def test_alpha_filter_holds_state_over_gaps():
    z = np.array([[0.0], [10.0], [99.0], [10.0]])
    out = alpha_filter(z, np.array([True, True, False, True]), AlphaSettings(enabled=True, alpha=0.5))
    np.testing.assert_allclose(out[[0, 1, 3], 0], [0.0, 5.0, 7.5])
    assert np.isnan(out[2, 0])


def test_gate_drops_spikes_and_resets_after_loss():
    t_us = np.arange(20, dtype=np.int64) * 100_000
    pos = np.zeros((20, 3))
    pos[:, 0] = 0.1 * np.arange(20)
    pos[[4, 9]] += [5.0, 0, 0]
    pos[14:] += [20.0, 0, 0]
    s = GateSettings(max_jump_m=0.3, max_speed_mps=1.0, reset_after=3)
    acc = gate_outliers(t_us, pos, np.ones(20, bool), s)
    assert np.flatnonzero(~acc).tolist() == [4, 9, 14, 15, 16]
    acc_off = gate_outliers(t_us, pos, np.ones(20, bool), GateSettings(enabled=False))
    assert acc_off.all()


def test_apply_temporal_flags_and_shapes(rng):
    t_us = np.arange(30, dtype=np.int64) * 50_000
    pos = rng.normal(scale=0.01, size=(30, 3))
    pos[7] += 10.0
    valid = np.ones(30, bool)
    valid[3] = False
    out, acc, flags = apply_temporal(t_us, pos, valid, TemporalSettings(kalman=KalmanSettings(enabled=True)))
    assert flags[7] == FLAG_GATED and not acc[7] and np.isnan(out[7]).all()
    assert flags[3] == 0 and np.isnan(out[3]).all()
    assert np.all(flags[acc] == FLAG_SMOOTHED) and np.isfinite(out[acc]).all()


def test_bad_shapes_are_value_errors():
    with pytest.raises(ValueError, match="pos"):
        gate_outliers(np.arange(3), np.zeros(3), np.ones(3, bool), GateSettings())
    with pytest.raises(ValueError, match="increasing"):
        kalman_smooth(np.array([0, 0]), np.zeros((2, 1)), np.ones(2, bool), KalmanSettings())
    with pytest.raises(ValueError, match="alpha"):
        alpha_filter(np.zeros((2, 1)), np.ones(2, bool), AlphaSettings(alpha=0.0))
