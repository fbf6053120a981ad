"""The LED event model against a literal per-pixel reference and its claimed statistics."""

import math

import numpy as np
import pytest

from evproc.sim.events import SensorSettings, edge_keys, edges_to_events, threshold_map

W, H = 64, 48


def _static_led(freq_hz, duration_us, uv, sigma, peak, duty=0.5, settings=None, seed=3):
    """Edges of one LED fixed at ``uv`` over [0, duration_us) and the events they make."""
    s = settings or SensorSettings()
    period = 1e6 / freq_hz
    k = np.arange(int(duration_us / period))
    t_edge = np.concatenate([k * period, (k + duty) * period])
    rising = np.concatenate([np.ones(k.size, bool), np.zeros(k.size, bool)])
    kk = np.concatenate([k, k])
    n = t_edge.size
    thr = threshold_map(seed, W, H, s)
    ev = edges_to_events(
        t_edge_us=t_edge, uv=np.tile(uv, (n, 1)), sigma_px=np.full(n, sigma), peak=np.full(n, peak),
        rising=rising, t_on_us=np.full(n, duty * period), t_off_us=np.full(n, (1 - duty) * period),
        key=edge_keys(seed, np.zeros(n, np.int64), kk, rising), thresholds=thr, settings=s)
    return ev, thr, t_edge, rising


def _reference(t_edge, rising, uv, sigma, peak, t_on, t_off, thr, s):
    """Literal model from the events.py docstring, one pixel and one edge at a time (no jitter)."""
    out = []
    for te, up in zip(t_edge, rising):
        for y in range(H):
            for x in range(W):
                contrast = peak * math.exp(-((x - uv[0]) ** 2 + (y - uv[1]) ** 2) / (2 * sigma**2))
                if contrast < s.min_contrast:
                    continue
                dl = math.log(1 + contrast)
                tau = s.tau_min_us + s.tau_bg_us / (1 + contrast)
                a, b = t_on / tau, t_off / tau
                x_hi = dl * (1 - math.exp(-a)) / (1 - math.exp(-(a + b)))
                x_lo = x_hi * math.exp(-b)
                c = thr[y, x]
                n = min(int((x_hi - x_lo) / c), s.max_events_per_edge)
                prev = -1e300
                for j in range(1, n + 1):
                    span = (dl - x_lo) if up else x_hi
                    dt = max(-tau * math.log(1 - j * c / span) + s.latency_us, prev + s.refractory_us)
                    dt = min(dt, (t_on if up else t_off) - 1.0)
                    prev = dt
                    out.append((math.floor(te + dt), x, y, int(up)))
    return sorted(out)


@pytest.mark.parametrize("freq_hz", [1000.0, 4000.0])
def test_events_match_literal_reference(rng, freq_hz):
    s = SensorSettings(jitter_frac=0.0)
    uv = rng.uniform([10, 10], [W - 10, H - 10])
    sigma, peak = rng.uniform(0.7, 2.0), rng.uniform(2.0, 80.0)
    ev, thr, t_edge, rising = _static_led(freq_hz, 3000, uv, sigma, peak, settings=s)
    period = 1e6 / freq_hz
    ref = _reference(t_edge, rising, uv, sigma, peak, 0.5 * period, 0.5 * period, thr, s)
    got = sorted(zip(ev[0].tolist(), ev[1].tolist(), ev[2].tolist(), ev[3].tolist()))
    assert got == ref


def test_polarities_alternate_per_pixel_and_follow_edges(rng):
    freq = 2000.0
    ev, _, t_edge, rising = _static_led(freq, 20_000, rng.uniform(20, 40, 2), 1.2, 40.0)
    t, x, y, p = ev
    assert t.size > 1000
    period = 1e6 / freq
    # ON events lie in the ON half of a period, OFF events in the OFF half (after the edge + latency).
    phase = (t % period) / period
    assert np.all(phase[p == 1] < 0.5) and np.all(phase[p == 0] >= 0.5)
    # Per pixel, events grouped by half period: one polarity per group, alternating ON/OFF, and a
    # responsive pixel fires on every edge of a static LED (so bursts per pixel = edges).
    half = (t // (period / 2)).astype(np.int64)
    pix = y.astype(np.int64) * W + x
    order = np.lexsort((t, pix))
    pix, half, pol = pix[order], half[order], p[order]
    new_group = np.concatenate([[True], (pix[1:] != pix[:-1]) | (half[1:] != half[:-1])])
    g_pix, g_half, g_pol = pix[new_group], half[new_group], pol[new_group]
    assert np.array_equal(np.maximum.reduceat(pol, np.flatnonzero(new_group)), g_pol)
    assert np.array_equal(np.minimum.reduceat(pol, np.flatnonzero(new_group)), g_pol)
    same_pix = g_pix[1:] == g_pix[:-1]
    assert np.all(g_pol[1:][same_pix] != g_pol[:-1][same_pix])
    assert np.all(g_half[1:][same_pix] == g_half[:-1][same_pix] + 1)
    n_bursts = np.bincount(g_pix, minlength=W * H)
    assert set(np.unique(n_bursts[n_bursts > 0])) == {t_edge.size}


def test_fewer_events_at_higher_frequency_and_lower_intensity(rng):
    uv = rng.uniform(20, 40, 2)
    per_edge = {}
    for f in (500.0, 4000.0):
        for peak in (3.0, 30.0):
            ev, _, t_edge, _ = _static_led(f, 8000 if f > 1000 else 16000, uv, 1.0, peak)
            per_edge[f, peak] = ev[0].size / t_edge.size
    assert per_edge[4000.0, 3.0] < per_edge[500.0, 3.0]
    assert per_edge[500.0, 3.0] < per_edge[500.0, 30.0]
    assert per_edge[4000.0, 3.0] < per_edge[4000.0, 30.0]
    # Bright pixels are fast (tau ~ tau_min): frequency costs a bright LED relatively less.
    assert per_edge[4000.0, 30.0] / per_edge[500.0, 30.0] > per_edge[4000.0, 3.0] / per_edge[500.0, 3.0]


def test_jitter_grows_as_light_dims(rng):
    uv = rng.uniform(20, 40, 2)
    spread = []
    for peak in (2.0, 50.0):
        ev, _, _, _ = _static_led(200.0, 50_000, uv, 0.6, peak, settings=SensorSettings(max_events_per_edge=1))
        t, x, y, p = ev
        centre = (x == round(uv[0])) & (y == round(uv[1])) & (p == 1)
        spread.append(np.std(t[centre] % 5000))
    assert spread[0] > 3 * spread[1]


def test_event_count_scales_with_blob_size(rng):
    uv = rng.uniform(20, 40, 2)
    small, _, _, _ = _static_led(1000.0, 5000, uv, 0.8, 20.0)
    large, _, _, _ = _static_led(1000.0, 5000, uv, 2.4, 20.0)
    pix = lambda ev: np.unique(ev[2].astype(int) * W + ev[1]).size  # noqa: E731
    assert pix(large) > 4 * pix(small)


def test_same_keys_same_events_different_seed_different_jitter(rng):
    uv = rng.uniform(20, 40, 2)
    a, _, _, _ = _static_led(1000.0, 4000, uv, 1.0, 10.0, seed=5)
    b, _, _, _ = _static_led(1000.0, 4000, uv, 1.0, 10.0, seed=5)
    c, _, _, _ = _static_led(1000.0, 4000, uv, 1.0, 10.0, seed=6)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert not np.array_equal(np.sort(a[0]), np.sort(c[0])) or a[0].size != c[0].size


def test_events_per_edge_follow_inverse_square_with_distance():
    """Thesis eq. 4.2 / Fig. 4.4: events per edge normalised at 1 m fall as 1/d^2 over 1-5 m."""
    from scipy.spatial.transform import Rotation

    from evproc.sim.optics import OpticsSettings, emitters_from_marker, led_images
    from evproc.sim.scenes import CameraSettings, x500_marker

    optics, sensor = OpticsSettings(), SensorSettings()
    cam = CameraSettings().camera()
    emitters = emitters_from_marker(x500_marker(), optics)
    R_ec = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    R_b = Rotation.from_euler("z", -3 * np.pi / 4).as_matrix()[None]  # LED 0 faces the camera
    thr = threshold_map(1, cam.width, cam.height, sensor)
    dists = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    counts = []
    for d in dists:
        img = led_images(cam, R_ec.T, np.zeros(3), R_b, np.array([[0.0, d + 0.25, 0.0]]), emitters, np.array([0]),
                         optics)
        n, period = 40, 1000.0
        k = np.repeat(np.arange(n // 2), 2)
        rising = np.tile([True, False], n // 2)
        ev = edges_to_events(
            t_edge_us=(k + np.where(rising, 0.0, 0.5)) * period, uv=np.tile(img.uv, (n, 1)),
            sigma_px=np.full(n, img.sigma_px[0]), peak=np.full(n, img.peak[0]), rising=rising,
            t_on_us=np.full(n, period / 2), t_off_us=np.full(n, period / 2),
            key=edge_keys(1, np.zeros(n, np.int64), k, rising), thresholds=thr, settings=sensor)
        counts.append(ev[0].size / n)
    slope = np.polyfit(np.log(dists), np.log(counts), 1)[0]
    assert -2.3 < slope < -1.6


def test_sort_slice_matches_lexsort(rng):
    from evproc.sim.events import sort_slice

    n = 20000
    t = rng.integers(900, 2100, n)
    x, y, p = rng.integers(0, 2048, n), rng.integers(0, 2048, n), rng.integers(0, 2, n)
    got = sort_slice(t, x, y, p, 1000, 2000)
    keep = (t >= 1000) & (t < 2000)
    order = np.lexsort((x[keep], p[keep], y[keep], t[keep]))
    for g, ref in zip(got, (t, x, y, p)):
        assert np.array_equal(g, ref[keep][order])


def test_batched_kernel_calls_give_the_same_events(rng, monkeypatch):
    import evproc.sim.events as ev_mod

    uv = rng.uniform(15, 35, 2)
    whole, _, _, _ = _static_led(1000.0, 6000, uv, 1.5, 30.0)
    monkeypatch.setattr(ev_mod, "MAX_SLOTS", 2000)  # forces one edge per kernel call
    batched, _, _, _ = _static_led(1000.0, 6000, uv, 1.5, 30.0)
    assert all(np.array_equal(a, b) for a, b in zip(whole, batched))
