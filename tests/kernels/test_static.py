"""Blocked prefix count and compaction against np.cumsum / np.flatnonzero on fresh random masks."""

from __future__ import annotations

import numpy as np
import pytest
from oracle import assert_close

from evproc.kernels._static import compact_indices, prefix_count


@pytest.mark.parametrize("shape", [(1,), (16,), (17,), (3, 1000), (2, 3, 333), (2, 64 * 257)])
def test_prefix_count_matches_cumsum(rng, shape):
    mask = rng.random(shape) < rng.uniform(0.05, 0.9)
    assert_close(np.asarray(prefix_count(mask)), np.cumsum(mask, axis=-1), what="prefix count")


@pytest.mark.parametrize("shape", [(17,), (3, 1000), (4, 64 * 100)])
@pytest.mark.parametrize("density", [0.002, 0.05, 0.5])
def test_compact_indices_matches_flatnonzero(rng, shape, density):
    mask = rng.random(shape) < density
    for size in (1, 10, 400):
        idx, count = (np.asarray(a) for a in compact_indices(mask, size))
        true_count = mask.sum(axis=-1)
        assert_close(np.where(true_count <= size, count, true_count), true_count, what="count")
        assert (count[true_count > size] > size).all()
        for row in np.ndindex(shape[:-1]):
            true_pos = np.flatnonzero(mask[row])
            if true_pos.size <= size:
                expected = np.full(size, shape[-1])
                expected[: true_pos.size] = true_pos
                assert_close(idx[row], expected, what=f"row {row} size {size}")
            else:  # overflow: an ascending subset of the True positions
                kept = idx[row][idx[row] < shape[-1]]
                assert np.isin(kept, true_pos).all() and (np.diff(kept) > 0).all()
