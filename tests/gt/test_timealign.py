"""Clock offsets (xcorr, PPS) recover known offsets; interpolation never extrapolates or bridges gaps."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from evproc.errors import GroundTruthError
from evproc.gt.timealign import (XcorrSettings, estimate_offset_xcorr, interpolate, offset_from_pps, slerp)
from evproc.gt.trajectory import Trajectory


def _range_signal(t):
    return 30 + 8 * np.sin(0.31 * t) + 3 * np.sin(1.7 * t + 0.4) + 1.5 * np.sin(0.05 * t * t)


def test_xcorr_recovers_a_known_offset(rng):
    offset = float(rng.uniform(-40, 40)) + 1.7e9
    t_cam = np.sort(rng.uniform(0, 60, 1200))
    t_cam = t_cam[(t_cam < 20) | (t_cam > 23)]  # a detection gap
    sig_cam = _range_signal(t_cam) + rng.normal(0, 0.05, t_cam.size)
    t_gt = offset - 15 + np.arange(0, 90, 0.1)  # GNSS at 10 Hz, covering more than the flight
    sig_gt = _range_signal(t_gt - offset) + rng.normal(0, 0.02, t_gt.size)
    est = estimate_offset_xcorr(t_cam, sig_cam, t_gt, sig_gt)
    assert abs(est.offset_s - offset) < 0.005
    assert est.peak_corr > 0.99 and est.sharpness > 0.1
    assert est.method == "xcorr-range" and "offset" in est.describe()


def test_xcorr_on_a_flat_signal_is_ambiguous_or_fails(rng):
    t = np.arange(0, 30, 0.05)
    est = estimate_offset_xcorr(t, 30 + rng.normal(0, 0.1, t.size), t + 100, 30 + rng.normal(0, 0.1, t.size),
                                settings=XcorrSettings())
    assert est.peak_corr < 0.5 or est.sharpness < 0.2


def test_pps_offset(rng):
    offset = 1.7e9 + float(rng.uniform(0, 1))
    utc = np.arange(1.7e9 + 2, 1.7e9 + 40)
    t_cam_us = np.round((utc - offset) * 1e6 + rng.normal(0, 2, utc.size)).astype(np.int64)
    est = offset_from_pps(t_cam_us, coarse_offset_s=offset + 0.3)
    assert abs(est.offset_s - offset) < 5e-6
    assert est.residual_std_s < 5e-6 and est.n_samples == utc.size
    with pytest.raises(GroundTruthError, match="no rising"):
        offset_from_pps(np.array([], np.int64), coarse_offset_s=0.0)


def test_interpolation_matches_scipy_and_never_extrapolates(rng):
    t = np.cumsum(rng.uniform(0.01, 0.03, 300))
    t[150:] += 1.0  # one gap of ~1 s
    p = rng.normal(0, 5, (300, 3))
    q = Rotation.random(300, random_state=rng.integers(1 << 31)).as_quat()
    gt = Trajectory(t, p, q)
    tq = rng.uniform(t[0] - 0.5, t[-1] + 0.5, 2000)
    out = interpolate(gt, tq, max_gap_s=0.2)
    outside = (tq < t[0]) | (tq > t[-1])
    in_gap = (tq > t[149]) & (tq < t[150])
    np.testing.assert_array_equal(out.valid, ~outside & ~in_gap)
    assert out.n_outside == outside.sum() and out.n_in_gap == in_gap.sum()
    assert np.all(np.isnan(out.positions[~out.valid]))
    v = out.valid
    for k in range(3):
        np.testing.assert_allclose(out.positions[v, k], np.interp(tq[v], t, p[:, k]), atol=1e-12)
    want = Slerp(t, Rotation.from_quat(q))(tq[v]).as_matrix()
    np.testing.assert_allclose(Rotation.from_quat(out.quaternions[v]).as_matrix(), want, atol=1e-9)


def test_slerp_endpoints_and_antipodal_inputs(rng):
    q0 = Rotation.random(50, random_state=1).as_quat()
    q1 = Rotation.random(50, random_state=2).as_quat()
    np.testing.assert_allclose(slerp(q0, -q0, np.full(50, 0.3)) * np.sign(q0[:, 3:]), q0 * np.sign(q0[:, 3:]),
                               atol=1e-12)
    mid = slerp(q0, q1, np.full(50, 0.5))
    a = (Rotation.from_quat(q0).inv() * Rotation.from_quat(mid)).magnitude()
    b = (Rotation.from_quat(mid).inv() * Rotation.from_quat(q1)).magnitude()
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_fft_masked_correlation_matches_brute_force(rng):
    from evproc.gt.timealign import _masked_corr

    a = rng.normal(5, 2, 200)
    b = rng.normal(-3, 1, 500) + np.convolve(rng.normal(0, 1, 500), np.ones(5), "same")
    a[rng.random(200) < 0.2] = np.nan
    b[rng.random(500) < 0.3] = np.nan
    b[:60] = np.nan
    r, n = _masked_corr(a, b)
    assert r.shape == (301,)
    for k in range(301):
        w = b[k:k + 200]
        m = np.isfinite(a) & np.isfinite(w)
        assert n[k] == m.sum()
        if m.sum() > 2:
            assert r[k] == pytest.approx(np.corrcoef(a[m], w[m])[0, 1], abs=1e-9)


def test_speed_over_a_span(rng):
    from evproc.gt.timealign import speed

    t = np.cumsum(rng.uniform(0.01, 0.02, 500))
    p = np.column_stack([3.0 * t, -4.0 * t, np.zeros_like(t)])
    tm, v = speed(t, p, span_s=0.3)
    np.testing.assert_allclose(v, 5.0, rtol=1e-12)
    assert tm.size < t.size and np.all(np.diff(tm) > 0)
