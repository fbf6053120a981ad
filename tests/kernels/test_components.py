"""Labelling against scipy.ndimage.label (incl. adversarial masks) and statistics against numpy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi
from oracle import adversarial_masks, assert_close, check_batched, oracle_test, random_mask

from evproc.kernels.components import (LabelSettings, component_stats, ellipse_axes, label_mask,
                                       label_pixels)

SHAPE = (21, 26)
STRUCT = {4: None, 8: np.ones((3, 3), int)}


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal up to relabelling: the label pairs form a bijection and backgrounds coincide."""
    if ((a == 0) != (b == 0)).any():
        return False
    pairs = np.unique(np.stack([a[a > 0], b[b > 0]]), axis=1)
    return len(np.unique(pairs[0])) == len(np.unique(pairs[1])) == pairs.shape[1]


@oracle_test(batch_shapes=[(), (2, 2)], dtypes=[np.float64])
@pytest.mark.parametrize("connectivity", [4, 8])
def test_label_mask_matches_scipy(rng, batch_shape, dtype, connectivity):
    mask = random_mask(rng, batch_shape + SHAPE, float(rng.uniform(0.3, 0.6)))
    settings = LabelSettings(connectivity=connectivity, max_components=SHAPE[0] * SHAPE[1])

    def kernel(m):
        labels, res = label_mask(m, settings)
        assert np.asarray(res.converged).all() and not np.asarray(res.overflow).any()
        return labels, res.n_components

    def oracle(m):
        lab, n = ndi.label(m, structure=STRUCT[connectivity])
        return lab.astype(np.int32), np.int32(n)

    # Labels are not just the same partition: FastSV roots are raster-first pixels, as scipy's.
    check_batched(kernel, oracle, (mask,), batch_shape, 2, dtype)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_adversarial_masks(connectivity):
    masks = adversarial_masks()
    stack = np.stack(list(masks.values()))
    labels, res = label_mask(stack, LabelSettings(connectivity=connectivity, max_components=2048, max_iter=64))
    assert np.asarray(res.converged).all()
    for k, name in enumerate(masks):
        ref, n = ndi.label(stack[k], structure=STRUCT[connectivity])
        assert int(res.n_components[k]) == n, name
        assert same_partition(np.asarray(labels[k]), ref), name
        assert (np.asarray(labels[k]) == ref).all(), name


def test_overflow_flags(rng):
    mask = adversarial_masks()["isolated_pixels"]
    labels, res = label_mask(mask, LabelSettings(max_components=10))
    assert bool(res.overflow) and int(res.n_components) == int(mask.sum())
    assert int(np.asarray(labels).max()) == 10 and int((np.asarray(labels) > 0).sum()) == 10
    # The first 10 components keep scipy's (raster-first) labels; every other pixel is background 0.
    ref, _ = ndi.label(mask)
    np.testing.assert_array_equal(np.asarray(labels), np.where(ref <= 10, ref, 0))
    _, res2 = label_mask(np.ones((8, 8), bool), LabelSettings(), max_pixels=20)
    assert bool(res2.overflow)
    with pytest.raises(ValueError, match="connectivity"):
        LabelSettings(connectivity=6)


def test_label_pixels_on_a_sparse_subset(rng):
    """Sparse input as counting gives it: sorted ids with padding, a validity mask on top."""
    h, w = 30, 40
    ids = np.sort(rng.choice(h * w, 500, replace=False)).astype(np.int32)
    ids = np.concatenate([ids, np.full(12, h * w, np.int32)])
    valid = rng.random(ids.size) < 0.7
    res = label_pixels(ids, valid, w, h, LabelSettings(max_components=1000))
    img = np.zeros(h * w, bool)
    img[ids[valid & (ids < h * w)]] = True
    ref = ndi.label(img.reshape(h, w), structure=STRUCT[8])[0].reshape(-1)
    got = np.zeros(h * w, np.int64)
    lab = np.asarray(res.labels)
    got[ids[ids < h * w]] = lab[ids < h * w]
    assert (got == ref).all() and (lab[~valid] == 0).all()


def numpy_stats(ids, labels, weights, width, m):
    """Literal per-component numpy statistics (the oracle)."""
    out = {k: [] for k in ("area", "nev", "c", "wc", "bbox", "l", "r", "t", "b", "mom")}
    x, y = ids % width, ids // width
    for k in range(1, m + 1):
        sel = labels == k
        if not sel.any():
            out["area"].append(0), out["nev"].append(0)
            for key in ("c", "wc", "l", "r", "t", "b"):
                out[key].append([np.nan, np.nan] if key in ("c", "wc") else [-1, -1])
            out["bbox"].append([-1] * 4), out["mom"].append([np.nan] * 3)
            continue
        xs, ys, ws = x[sel].astype(float), y[sel].astype(float), weights[sel].astype(float)
        out["area"].append(sel.sum()), out["nev"].append(weights[sel].sum())
        out["c"].append([xs.mean(), ys.mean()])
        out["wc"].append([np.sum(ws * xs) / ws.sum(), np.sum(ws * ys) / ws.sum()] if ws.sum() else [np.nan] * 2)
        out["bbox"].append([xs.min(), ys.min(), xs.max(), ys.max()])
        # Ties: leftmost/rightmost take the smallest y, topmost/bottommost the smallest x.
        for key, (primary, secondary) in (("l", (xs, ys)), ("r", (-xs, ys)), ("t", (ys, xs)), ("b", (-ys, xs))):
            i = np.lexsort((secondary, primary))[0]
            out[key].append([xs[i], ys[i]])
        dx, dy = xs - xs.mean(), ys - ys.mean()
        out["mom"].append([np.mean(dx * dx), np.mean(dx * dy), np.mean(dy * dy)])
    return tuple(np.asarray(out[k], dtype=np.int32 if k in ("area", "nev", "bbox", "l", "r", "t", "b") else float)
                 for k in ("area", "nev", "c", "wc", "bbox", "l", "r", "t", "b", "mom"))


@oracle_test(batch_shapes=[(), (2, 3)])
def test_component_stats_match_numpy(rng, batch_shape, dtype):
    h, w, m = 24, 31, 40
    mask = random_mask(rng, batch_shape + (h, w), 0.35)
    flat = mask.reshape((-1, h * w))
    ids = np.full(flat.shape, h * w, np.int32)
    for i, row in enumerate(flat):
        nz = np.flatnonzero(row)
        ids[i, : nz.size] = nz
    ids = ids.reshape(batch_shape + (h * w,))
    res = label_pixels(ids, ids < h * w, w, h, LabelSettings(max_components=m))
    labels = np.asarray(res.labels)
    weights = rng.integers(0, 9, ids.shape).astype(np.int32)

    def kernel(i, lab, wt):
        s = component_stats(i, lab, wt, w, h, m, dtype=dtype)
        return (s.area_px, s.n_events, s.centroid_xy, s.weighted_centroid_xy, s.bbox, s.leftmost, s.rightmost,
                s.topmost, s.bottommost, s.moments)

    check_batched(kernel, lambda i, lab, wt: numpy_stats(i, lab, wt, w, m), (ids, labels, weights),
                  batch_shape, 1, dtype)


def test_ellipse_axes_match_eigen_decomposition(rng):
    """A filled ellipse with semi-axes a, b has full axes ~2a, 2b; eigen-vectors give the angle."""
    a, b, theta = 9.0, 4.0, 0.4
    yy, xx = np.mgrid[-20:21, -20:21].astype(float)
    u = xx * np.cos(theta) + yy * np.sin(theta)
    v = -xx * np.sin(theta) + yy * np.cos(theta)
    sel = (u / a) ** 2 + (v / b) ** 2 <= 1
    xs, ys = xx[sel], yy[sel]
    cov = np.cov(np.stack([xs, ys]), bias=True)
    major, minor, ang = (float(q) for q in ellipse_axes(np.array([cov[0, 0], cov[0, 1], cov[1, 1]])))
    evals, evecs = np.linalg.eigh(cov)
    assert_close(np.array([major, minor]), 4 * np.sqrt(evals[::-1]), what="axes")
    assert abs(major - 2 * a) < 0.5 and abs(minor - 2 * b) < 0.5
    vx, vy = evecs[:, 1]
    assert abs(np.sin(ang - np.arctan2(vy, vx))) < 1e-9
