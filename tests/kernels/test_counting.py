"""Windowed counting against a numpy brute force (np.add.at per window) on fresh random events."""

from __future__ import annotations

import math

import numpy as np
import pytest
from oracle import assert_close

from evproc.kernels._static import bucket_size, gather_1d, pad_events, scatter_1d
from evproc.kernels.counting import CountSettings, count_windows, dense_counts, dense_mask, event_slots


def random_events(rng, n, width, height, span_us, n_hot=0):
    """Uniform noise plus ``n_hot`` busy pixels, time-sorted."""
    t = np.sort(rng.integers(0, span_us, n))
    x = rng.integers(0, width, n)
    y = rng.integers(0, height, n)
    if n_hot:
        hot = rng.integers(0, n, n // 2)
        x[hot] = rng.integers(0, 3, hot.size)
        y[hot] = rng.integers(0, 2, hot.size)
    p = rng.integers(0, 2, n)
    return t, x, y, p


def brute_counts(t, x, y, p, s: CountSettings):
    """(n_windows, 3, H, W) ON / OFF / either counts by np.add.at, window by window."""
    out = np.zeros((s.n_windows, 3, s.height, s.width), np.int64)
    g = math.gcd(s.window_us, s.step_us)
    for k in range(s.n_windows):
        t0 = k * s.step_us
        sel = (t >= t0) & (t < t0 + s.window_us) & (x < s.width) & (y < s.height)
        if s.frame_binary:
            # Papers' binary frames: a pixel counts once per bin with any event of that kind.
            for pol, c in ((1, 0), (0, 1), (None, 2)):
                m = sel if pol is None else sel & (p == pol)
                seen = np.zeros((s.n_bins, s.height, s.width), bool)
                seen[t[m] // g, y[m], x[m]] = True
                if s.frame_runs:
                    # Runs of consecutive set bins inside the window (its first bin has no predecessor).
                    w = seen[t0 // g: (t0 + s.window_us) // g]
                    out[k, c] = w[0] + (w[1:] & ~w[:-1]).sum(axis=0)
                else:
                    out[k, c] = seen.sum(axis=0)
        else:
            for pol, c in ((1, 0), (0, 1)):
                m = sel & (p == pol)
                np.add.at(out[k, c], (y[m], x[m]), 1)
            out[k, 2] = out[k, 0] + out[k, 1]
    return out


def test_bucket_size_is_power_of_two_ish():
    for n in [0, 1, 1000, 1024, 1025, 1537, 3000, 10**6]:
        b = bucket_size(n)
        assert b >= max(n, 1024) and b <= max(1.5 * n, 1024) + 1
        assert b & (b - 1) == 0 or (b // 3) & (b // 3 - 1) == 0
    assert len({bucket_size(n) for n in range(5000, 100_000, 137)}) <= 10
    with pytest.raises(ValueError, match="n must be"):
        bucket_size(-1)


def test_pad_events_masks_padding_and_rejects_bad_input():
    ch = pad_events(np.array([5, 7]), np.array([1, 2]), np.array([3, 4]), np.array([1, 0]))
    assert ch.size == 1024 and ch.valid.sum() == 2 and ch.t_rel.dtype == np.int32
    with pytest.raises(ValueError, match="y has shape"):
        pad_events(np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="t_rel must lie"):
        pad_events(np.array([-1]), np.zeros(1), np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="smaller than the chunk"):
        pad_events(np.zeros(10), np.zeros(10), np.zeros(10), np.zeros(10), size=4)


@pytest.mark.parametrize("window_us,step_us,n_windows,binary,runs", [
    (1000, 1000, 3, False, False), (2500, 1000, 4, False, False), (3000, 1200, 5, True, False),
    (700, 300, 6, False, False), (3000, 1200, 5, True, True), (4000, 400, 7, True, True)])
@pytest.mark.parametrize("width, height", [(23, 17), (97, 41)])  # > and < 2 events per pixel
def test_count_windows_matches_brute_force(rng, window_us, step_us, n_windows, binary, runs, width, height):
    s = CountSettings(width, height, window_us=window_us, step_us=step_us, n_windows=n_windows,
                      max_pixels=width * height, frame_binary=binary, frame_runs=runs)
    t, x, y, p = random_events(rng, 3000, width, height, s.span_us + 500, n_hot=1)
    res = count_windows(pad_events(t, x, y, p), s)
    ref = brute_counts(t, x, y, p, s)
    for c, name in enumerate(("on", "off", "both")):
        got = np.asarray(dense_counts(getattr(res, name), res.pixel_ids, width, height))
        assert_close(got, ref[:, c], what=name)
    active = np.unique(y[t < s.span_us] * width + x[t < s.span_us])
    assert int(res.n_pixels) == active.size and not bool(res.overflow)
    assert_close(np.asarray(res.pixel_ids)[: active.size], active, what="pixel_ids")


def test_from_frames_gives_the_papers_rate(rng):
    """20 binary 4 ms frames: a 40 Hz pixel has an ON and an OFF frame per period -> n ~ 6.4."""
    s = CountSettings.from_frames(8, 8, frame_us=4000, window_frames=20, n_windows=1)
    assert (s.window_us, s.step_us, s.bin_us) == (80_000, 4000, 4000)
    period = 25_000
    starts = np.arange(0, 80_000, period) + int(rng.integers(0, 1000))
    t = np.concatenate([starts + d for d in (0, 30, 60)] + [starts + period // 2 + d for d in (0, 30)])
    p = np.concatenate([np.ones(3 * starts.size), np.zeros(2 * starts.size)]).astype(int)
    o = np.argsort(t)
    res = count_windows(pad_events(t[o], np.full(t.size, 3), np.full(t.size, 4), p[o]), s)
    n = int(res.both[0, 0])
    assert n == np.unique(t[t < s.window_us] // 4000).size  # bursts count once per frame
    assert abs(n * 1e6 / (2 * s.window_us) - 40.0) <= 10.0


def test_overflow_and_ignored_events(rng):
    width, height = 16, 16
    s = CountSettings(width, height, window_us=100, step_us=100, n_windows=2, max_pixels=10)
    t, x, y, p = random_events(rng, 400, width, height, 200)
    res = count_windows(pad_events(t, x, y, p), s)
    assert bool(res.overflow) and int(res.n_pixels) > 10
    kept = np.asarray(res.pixel_ids)
    ref = brute_counts(t, x, y, p, CountSettings(width, height, window_us=100, step_us=100, n_windows=2,
                                                 max_pixels=256))
    got = np.asarray(res.both)
    assert_close(got, ref[:, 2].reshape(2, -1)[:, kept], what="kept pixels still count fully")
    # Off-sensor events and events past the span are ignored, padding never counts.
    t2 = np.array([0, 10, 250, 30])
    x2 = np.array([1, 40, 1, 1])
    y2 = np.array([1, 1, 1, 1])
    res2 = count_windows(pad_events(t2, x2, y2, np.ones(4)), s)
    assert int(res2.n_pixels) == 1 and int(res2.both.sum()) == 2


def test_dense_mask_and_event_slots(rng):
    width, height = 12, 9
    s = CountSettings(width, height, window_us=50, step_us=50, n_windows=1, max_pixels=64)
    t, x, y, p = random_events(rng, 60, width, height, 50)
    ch = pad_events(t, x, y, p)
    res = count_windows(ch, s)
    m = np.asarray(dense_mask(res.both > 1, res.pixel_ids, width, height))
    ref = brute_counts(t, x, y, p, s)[0, 2] > 1
    assert m.dtype == bool and (m[0] == ref).all()
    slot = np.asarray(event_slots(ch, res.pixel_ids, width, height))
    ids = np.asarray(res.pixel_ids)
    assert (ids[slot[: t.size]] == y * width + x).all() and (slot[t.size:] == 64).all()


@pytest.mark.parametrize("width, height", [(12, 9), (37, 5)])
def test_event_slots_match_searchsorted(rng, width, height):
    n_pix = width * height
    P = 48
    listed = np.sort(rng.choice(n_pix, size=int(rng.integers(1, P)), replace=False))
    ids = np.full(P, n_pix, np.int32)
    ids[: listed.size] = listed
    t, x, y, p = random_events(rng, 500, width + 2, height + 1, 50)  # some events off the sensor
    slot = np.asarray(event_slots(pad_events(t, x, y, p), ids, width, height))
    inside = (x < width) & (y < height)
    pix = np.where(inside, y * width + x, n_pix)
    j = np.minimum(np.searchsorted(ids, pix), P - 1)
    expected = np.where(inside & (ids[j] == pix), j, P)
    assert_close(slot[: t.size], expected, what="event slots")
    assert (slot[t.size:] == P).all()


@pytest.mark.parametrize("shape", [(700,), (3, 250)])
def test_scalar_scatter_and_gather_match_numpy(rng, shape):
    """The scalar-form helpers against numpy fancy indexing / ufunc.at, out-of-range entries dropped."""
    n = 97
    table = rng.integers(-50, 50, n).astype(np.int32)
    index = rng.integers(0, n + 20, shape).astype(np.int32)  # ~17 % past the end
    updates = rng.integers(-100, 100, shape).astype(np.int32)
    inside = index < n
    for op, ufunc in (("add", np.add), ("min", np.minimum)):
        ref = table.copy()
        ufunc.at(ref, index[inside], updates[inside])
        assert_close(np.asarray(scatter_1d(table, index, updates, op=op)), ref, what=f"scatter {op}")
    # set with one writer per slot (duplicates would make the written value order-dependent)
    unique = rng.permutation(n + 20)[: int(np.prod(shape)) // 10].astype(np.int32)
    ref = table.copy()
    ref[unique[unique < n]] = 7
    assert_close(np.asarray(scatter_1d(table, unique, 7)), ref, what="scatter set")
    got = np.asarray(gather_1d(table, np.minimum(index, n - 1)))
    assert got.shape == shape and (got == table[np.minimum(index, n - 1)]).all()


def test_bad_chunk_raises():
    ch = pad_events(np.arange(4), np.zeros(4), np.zeros(4), np.ones(4))
    bad = type(ch)(ch.t_rel, ch.x[:10], ch.y, ch.p, ch.valid)
    with pytest.raises(ValueError, match="x has shape"):
        count_windows(bad, CountSettings(4, 4))
    with pytest.raises(ValueError, match="window_us must be > 0"):
        CountSettings(4, 4, window_us=0)


def test_frame_runs_count_an_edge_that_straddles_a_frame_once():
    """A 40 Hz pixel whose edges last 3 ms: four of its seven edges straddle a 4 ms frame boundary, so
    they set 10 of the 20 frames (the papers' rate N n / 2W = 62.5 Hz, out of a 30-55 Hz band); as
    runs of frames the seven edges count 7 (43.75 Hz)."""
    edges = np.arange(0, 80_000, 12_500) + 2_500
    t = np.concatenate([edges + d for d in range(0, 3000, 300)])
    p = np.tile(np.arange(edges.size) % 2 == 0, 10).astype(int)
    o = np.argsort(t, kind="stable")
    chunk = pad_events(t[o], np.full(t.size, 1), np.full(t.size, 2), p[o])
    frames = count_windows(chunk, CountSettings.from_frames(4, 4, n_windows=1))
    runs = count_windows(chunk, CountSettings.from_frames(4, 4, n_windows=1, frame_runs=True))
    assert int(frames.both[0, 0]) == 10 and int(runs.both[0, 0]) == edges.size == 7
    assert int(runs.on[0, 0]) == 4 and int(runs.off[0, 0]) == 3
