"""The tone bank on per-blob 1 us signals against a numpy DFT over the events (brute force) and the
per-event tone_bank; the binned spectrum from the same signal against blob_frequency, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from oracle import assert_close

from evproc.kernels._static import pad_events
from evproc.kernels.frequency import (SpectrumSettings, blob_events, blob_frequency, signal_blob_frequency,
                                      tone_bank)
from evproc.kernels.tones import blob_signal, signal_tone_bank


def blobs(rng, span_us, n_blobs, n):
    """Events of n_blobs blobs: half square waves at random frequencies, half random times."""
    t, p, seg = [], [], []
    for b in range(1, n_blobs + 1):
        if b % 2:
            f = rng.uniform(500, 6000)
            edges = np.arange(rng.uniform(0, 1e6 / f), span_us, 0.5e6 / f)
            tb = (edges[:, None] + rng.uniform(0, 30, (edges.size, 4))).ravel()
            pb = np.repeat(np.arange(edges.size) % 2, 4)
        else:
            tb, pb = rng.uniform(0, span_us, n), rng.integers(0, 2, n)
        keep = tb < span_us
        t.append(tb[keep].astype(np.int64)), p.append(pb[keep]), seg.append(np.full(keep.sum(), b))
    t, p, seg = (np.concatenate(a) for a in (t, p, seg))
    order = np.argsort(t, kind="stable")
    return t[order], p[order], seg[order]


@pytest.mark.parametrize("span_us,rows", [(20_480, 8), (5_003, 5)])
def test_signal_tone_bank_matches_numpy_dft(rng, span_us, rows):
    """A span that is a multiple of the matmul block and one that is not (padded)."""
    t, p, seg = blobs(rng, span_us, rows - 1, 400)  # the last row stays empty
    ch = pad_events(t, np.zeros_like(t), np.zeros_like(t), p)
    segp = np.zeros(ch.size, np.int32)
    segp[: t.size] = seg
    sig = np.asarray(blob_signal(ch, segp, rows, span_us))
    ref = np.zeros((rows, span_us))
    np.add.at(ref, (seg - 1, t), np.where(p == 1, 1.0, -1.0))
    np.testing.assert_array_equal(sig, ref)

    freqs = np.array([523.25, 1000.0, 2500.0, 3999.9, 6100.0])
    n = np.bincount(seg, minlength=rows + 1)[1:].astype(np.float64)
    best, coherence, snr = (np.asarray(a) for a in signal_tone_bank(sig, n, freqs))
    sign = np.where(p == 1, 1.0, -1.0)
    for b in range(rows):
        sel = seg == b + 1
        s_f = np.exp(-2j * np.pi * np.outer(freqs, t[sel]) * 1e-6) @ sign[sel]
        nb = max(sel.sum(), 1)
        # Up to float64 rounding of the phases and of the summation order: ~1e-13 of n in |S|.
        np.testing.assert_allclose(coherence[b], np.abs(s_f) ** 2 / nb**2, rtol=0, atol=1e-11)
        np.testing.assert_allclose(snr[b], np.abs(s_f) ** 2 / nb, rtol=0, atol=1e-11 * nb)
        assert best[b] == (int(np.argmax(np.abs(s_f))) if sel.any() else 0)
    per_event = [np.asarray(a) for a in tone_bank(ch, segp, freqs, rows)]
    np.testing.assert_array_equal(best, per_event[0])
    np.testing.assert_allclose(coherence, per_event[1], rtol=0, atol=1e-11)


def test_signal_blob_frequency_identical_to_blob_frequency(rng):
    """The spectrum of the 1 us signal's 10 us bins, on fewer rows than max_blobs, is blob_frequency's."""
    s = SpectrumSettings(bin_us=10, n_bins=2048, max_blobs=16, min_freq_hz=400.0, max_freq_hz=6000.0)
    span_us = s.n_bins * s.bin_us
    t, p, seg = blobs(rng, span_us, 5, 800)
    ch = pad_events(t, np.zeros_like(t), np.zeros_like(t), p)
    segp = np.zeros(ch.size, np.int32)
    segp[: t.size] = seg
    want = blob_frequency(ch, segp, s)
    rows = 8
    sig = blob_signal(ch, segp, rows, span_us).reshape(rows, s.n_bins, s.bin_us).sum(axis=-1)
    got = signal_blob_frequency(sig, blob_events(ch, segp, s)[:rows], s)
    for name in ("freq_hz", "power", "snr", "n_events"):
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name))[:rows],
                                      err_msg=name)
    assert np.isfinite(np.asarray(got.freq_hz)[:5]).all() and np.isnan(np.asarray(got.freq_hz)[5:]).all()


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="signal_tone_bank"):
        signal_tone_bank(np.zeros((2, 10)), np.zeros(3), np.ones(2))
    with pytest.raises(ValueError, match="signal_blob_frequency"):
        signal_blob_frequency(np.zeros((2, 10)), np.zeros(2), SpectrumSettings(n_bins=16))
    assert_close(np.asarray(blob_signal(pad_events(np.arange(4), np.zeros(4), np.zeros(4), np.ones(4)),
                                        np.ones(1024, np.int32), 1, 3)), np.ones((1, 3)))
