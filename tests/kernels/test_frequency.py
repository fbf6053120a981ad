"""Blink frequency: synthetic square waves (10 Hz .. 20 kHz), a literal per-pixel interval
estimator, numpy FFT / DFT and a literal Goertzel loop as references."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from oracle import assert_close

from evproc.kernels._static import pad_events
from evproc.kernels.frequency import (IntervalSettings, SpectrumSettings, binned_signal, blob_frequency, cos_sin_turns,
                                      goertzel_power, pixel_frequency, tone_bank)


def square_wave_events(rng, freq_hz, span_us, burst=3, jitter_us=None, phase=None):
    """One pixel's events of an LED square wave (50 % duty): ``burst`` ON events at each rising
    edge, ``burst`` OFF events at each falling edge, random (or given, cycles) phase and jitter."""
    period = 1e6 / freq_hz
    jitter_us = min(20.0, period / 20) if jitter_us is None else jitter_us
    phase = rng.uniform() if phase is None else phase
    edges = phase * period + np.arange(-1, span_us / period + 1) * period
    t, p = [], []
    for pol, shift in ((1, 0.0), (0, period / 2)):
        for _ in range(burst):
            t.append(edges + shift + rng.uniform(0, jitter_us, edges.size))
            p.append(np.full(edges.size, pol))
    t, p = np.concatenate(t), np.concatenate(p)
    keep = (t >= 0) & (t < span_us)
    order = np.argsort(t[keep], kind="stable")
    return t[keep].astype(np.int64)[order], p[keep][order]


FREQS = [10.0, 40.0, 1000.0, 4000.0, 20000.0]


def layout(freq_hz):
    """(span_us, bin_us): 20 periods (at least 20 ms), 20 bins per period; the span is a whole
    number of bins, so the spectrum's n_bins * bin_us covers every event."""
    bin_us = max(1, int(1e6 / freq_hz / 20))
    return int(max(20e6 / freq_hz, 20_000)) // bin_us * bin_us, bin_us


@pytest.mark.parametrize("freq_hz", FREQS)
def test_square_waves_are_recovered(rng, freq_hz):
    span_us, bin_us = layout(freq_hz)
    # Three pixels: two see one LED blinking at freq_hz (blob 1), one is uniform noise (blob 2).
    phase = rng.uniform()
    t1, p1 = square_wave_events(rng, freq_hz, span_us, phase=phase)
    t2, p2 = square_wave_events(rng, freq_hz, span_us, phase=phase)
    n3 = t1.size
    t3, p3 = np.sort(rng.integers(0, span_us, n3)), rng.integers(0, 2, n3)
    t = np.concatenate([t1, t2, t3])
    order = np.argsort(t, kind="stable")
    x = np.concatenate([np.zeros(t1.size), np.ones(t2.size), np.full(n3, 2)]).astype(int)[order]
    p = np.concatenate([p1, p2, p3])[order]
    ch = pad_events(t[order], x, np.zeros_like(x), p)
    slot = np.where(np.asarray(ch.valid), np.asarray(ch.x), 4).astype(np.int32)
    freq, n_agree = pixel_frequency(ch, slot, IntervalSettings(min_freq_hz=5.0, max_freq_hz=30_000.0),
                                    max_pixels=4)
    assert abs(float(freq[0]) / freq_hz - 1) < 0.01 and abs(float(freq[1]) / freq_hz - 1) < 0.01
    assert int(n_agree[0]) >= 10 and float(freq[3]) == 0.0

    seg = np.where(np.asarray(ch.valid), np.where(np.asarray(ch.x) == 2, 2, 1), 0).astype(np.int32)
    s = SpectrumSettings(bin_us=bin_us, n_bins=span_us // bin_us, max_blobs=3, min_freq_hz=5.0,
                         max_freq_hz=40_000.0)
    bf = blob_frequency(ch, seg, s)
    resolution_hz = 1e6 / (bin_us * s.n_bins)
    assert abs(float(bf.freq_hz[0]) - freq_hz) <= resolution_hz
    assert float(bf.snr[0]) > 50 * max(float(bf.snr[1]), 1.0)
    assert int(bf.n_events[0]) == t1.size + t2.size and np.isnan(float(bf.freq_hz[2]))

    cands = np.array([0.5, 1.0, 4 / 3, 2.0]) * freq_hz
    best, coherence, snr = tone_bank(ch, seg, cands, max_blobs=3)
    assert int(best[0]) == 1 and float(coherence[0, 1]) > 0.8 and float(snr[1].max()) < 30


def test_pixel_frequency_matches_literal_estimator(rng):
    """Random bursty pixels vs a per-pixel Python loop written from the module's definition."""
    P, span_us = 6, 200_000
    t_all, x_all, p_all = [], [], []
    for pix in range(P - 1):
        f = rng.uniform(50, 2000)
        t, p = square_wave_events(rng, f, span_us, burst=int(rng.integers(1, 4)), jitter_us=rng.uniform(0, 300))
        drop = rng.random(t.size) < 0.1
        t_all.append(t[~drop]), p_all.append(p[~drop]), x_all.append(np.full((~drop).sum(), pix))
    t, x, p = (np.concatenate(a) for a in (t_all, x_all, p_all))
    order = np.argsort(t, kind="stable")
    t, x, p = t[order], x[order], p[order]
    s = IntervalSettings(min_freq_hz=40.0, max_freq_hz=3000.0, tolerance=0.05, min_periods=4)
    ch = pad_events(t, x, np.zeros_like(x), p)
    slot = np.where(np.asarray(ch.valid), np.asarray(ch.x), P).astype(np.int32)
    freq, n_agree = pixel_frequency(ch, slot, s, max_pixels=P)

    min_period = 1e6 / s.max_freq_hz
    for pix in range(P):
        periods = []
        for pol in (0, 1):
            ts = t[(x == pix) & (p == pol)]
            starts = [ts[i] for i in range(ts.size) if i == 0 or ts[i] - ts[i - 1] > 0.5 * min_period]
            periods += [b - a for a, b in zip(starts[:-1], starts[1:])
                        if min_period <= b - a <= 1e6 / s.min_freq_hz]
        if not periods:
            assert float(freq[pix]) == 0.0 and int(n_agree[pix]) == 0
            continue
        med = float(np.median(periods))
        agree = sum(abs(q - med) <= s.tolerance * med for q in periods)
        assert int(n_agree[pix]) == agree, pix
        expect = 1e6 / med if agree >= s.min_periods else 0.0
        assert_close(float(freq[pix]), expect, what=f"pixel {pix}")


def test_binned_signal_and_goertzel_match_references(rng):
    n, bins, bin_us = 4000, 512, 7
    t = np.sort(rng.integers(0, bins * bin_us + 100, n))
    p = rng.integers(0, 2, n)
    seg = rng.integers(0, 4, n)
    ch = pad_events(t, np.zeros(n), np.zeros(n), p)
    segp = np.zeros(ch.size, np.int32)
    segp[:n] = seg
    s = SpectrumSettings(bin_us=bin_us, n_bins=bins, max_blobs=3)
    sig = np.asarray(binned_signal(ch, segp, s))
    ref = np.zeros((3, bins))
    ok = (seg > 0) & (t // bin_us < bins)
    np.add.at(ref, (seg[ok] - 1, t[ok] // bin_us), np.where(p[ok] == 1, 1.0, -1.0))
    assert_close(sig, ref, what="binned signal (thesis Eq. 4.1, signed)")

    freqs = np.array([1000.0, 2500.0, 1e6 / (bin_us * bins) * 37])
    got = np.asarray(goertzel_power(sig, bin_us, freqs))
    lit = np.zeros((3, freqs.size))
    for b in range(3):
        for j, f in enumerate(freqs):
            c = 2 * np.cos(2 * np.pi * f * bin_us * 1e-6)
            s1 = s2 = 0.0
            for v in sig[b]:
                s1, s2 = v + c * s1 - s2, s1
            lit[b, j] = s1 * s1 + s2 * s2 - c * s1 * s2
    assert_close(got, lit, what="goertzel vs literal loop")
    dft = np.abs(np.exp(-2j * np.pi * np.outer(np.arange(bins), freqs) * bin_us * 1e-6).T @ sig.T).T ** 2
    assert_close(got, dft, np.float32, what="goertzel vs DFT")
    assert_close(got[:, 2], np.abs(np.fft.rfft(sig, axis=-1)[:, 37]) ** 2, np.float32, what="bin 37 vs FFT")

    best, coherence, snr = tone_bank(ch, segp, freqs, max_blobs=3)
    sign = np.where(p == 1, 1.0, -1.0)
    for b in range(3):
        sel = seg == b + 1
        s_f = np.exp(-2j * np.pi * np.outer(freqs, t[sel]) * 1e-6) @ sign[sel]
        assert_close(np.asarray(snr[b]), np.abs(s_f) ** 2 / sel.sum(), what="tone bank vs numpy DFT")
        assert_close(np.asarray(coherence[b]), np.abs(s_f) ** 2 / sel.sum() ** 2, what="coherence")
        assert int(best[b]) == int(np.argmax(np.abs(s_f)))

    # blob_frequency's power and SNR from the numpy signal: the signed spectrum at the peak of the
    # running-sum spectrum in the band, over the median signed power of the whole band.
    band_s = SpectrumSettings(bin_us=bin_us, n_bins=bins, max_blobs=3, min_freq_hz=2000.0, max_freq_hz=60_000.0)
    bf = blob_frequency(ch, segp, band_s)
    spec = np.abs(np.fft.rfft(ref - ref.mean(-1, keepdims=True), axis=-1)) ** 2
    kk = np.arange(spec.shape[-1])
    band = (kk * 1e6 / (bin_us * bins) >= 2000.0) & (kk * 1e6 / (bin_us * bins) <= 60_000.0)
    running = np.where(kk > 0, spec / np.where(kk > 0, 4 * np.sin(np.pi * kk / bins) ** 2, 1), 0)
    line = spec[np.arange(3), np.argmax(np.where(band, running, -1), -1)]
    assert_close(np.asarray(bf.power), line, what="blob power vs numpy rfft")
    assert_close(np.asarray(bf.snr), line / np.median(spec[:, band], -1), what="blob SNR vs numpy median")


def test_bad_shapes_raise(rng):
    ch = pad_events(np.arange(10), np.zeros(10), np.zeros(10), np.ones(10))
    with pytest.raises(ValueError, match="segment has shape"):
        blob_frequency(ch, np.zeros(5, np.int32), SpectrumSettings(n_bins=16))
    with pytest.raises(ValueError, match="slot has shape"):
        pixel_frequency(ch, np.zeros(3, np.int32), IntervalSettings(), max_pixels=4)
    with pytest.raises(ValueError, match="freqs_hz must have shape"):
        tone_bank(ch, np.zeros(ch.size, np.int32), np.ones((2, 2)), max_blobs=2)


def test_cos_sin_turns_matches_libm(rng):
    """The one-reduction polynomial against numpy's cos/sin, octant edges and both ends included."""
    turns = np.concatenate([rng.random(200_000), np.arange(9) / 8, np.nextafter(np.arange(1, 9) / 8, 0),
                            [0.0, 1.0, 1e-300, 1 - 2**-53]])
    cos, sin = (np.asarray(a) for a in cos_sin_turns(jnp.asarray(turns)))
    ang = 2 * np.pi * turns
    assert np.max(np.abs(cos - np.cos(ang))) < 2e-15 and np.max(np.abs(sin - np.sin(ang))) < 2e-15


@pytest.mark.parametrize("burst", [1, 3, 9])
def test_pixel_frequency_sorts_only_its_samples_exactly(rng, burst):
    """Burst sizes that put the period samples above 1/2, between 1/4 and 1/2, and below 1/4 of
    the events (each compacted sort size once): same result as the literal per-pixel loop."""
    P, span_us = 5, 100_000
    s = IntervalSettings(min_freq_hz=40.0, max_freq_hz=3000.0, tolerance=0.05, min_periods=3)
    parts = [square_wave_events(rng, rng.uniform(60, 2500), span_us, burst=burst, jitter_us=rng.uniform(0, 40))
             for _ in range(P)]
    t = np.concatenate([a for a, _ in parts])
    x = np.concatenate([np.full(a.size, k) for k, (a, _) in enumerate(parts)])
    p = np.concatenate([b for _, b in parts])
    order = np.argsort(t, kind="stable")
    t, x, p = t[order], x[order], p[order]
    ch = pad_events(t, x, np.zeros_like(x), p)
    slot = np.where(np.asarray(ch.valid), np.asarray(ch.x), P).astype(np.int32)
    freq, n_agree = pixel_frequency(ch, slot, s, max_pixels=P)
    min_period = 1e6 / s.max_freq_hz
    n_samples = 0
    for pix in range(P):
        periods = []
        for pol in (0, 1):
            ts = t[(x == pix) & (p == pol)]
            starts = [ts[i] for i in range(ts.size) if i == 0 or ts[i] - ts[i - 1] > 0.5 * min_period]
            periods += [b - a for a, b in zip(starts[:-1], starts[1:]) if min_period <= b - a <= 1e6 / s.min_freq_hz]
        n_samples += len(periods)
        med = float(np.median(periods))
        agree = sum(abs(q - med) <= s.tolerance * med for q in periods)
        assert int(n_agree[pix]) == agree, pix
        assert_close(float(freq[pix]), 1e6 / med if agree >= s.min_periods else 0.0, what=f"pixel {pix}")
    share = n_samples / ch.t_rel.shape[0]
    assert {1: share > 0.5, 3: 0.25 < share <= 0.5, 9: share <= 0.25}[burst], share
