"""Median, erosion and dilation against scipy.ndimage on fresh random masks, batched."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage as ndi
from oracle import check_batched, oracle_test, random_mask

from evproc.kernels.morphology import (MorphologySettings, binary_dilation, binary_erosion, binary_median,
                                       clean_mask, structuring_element)

SHAPE = (19, 23)


def random_structure(rng, shape):
    se = rng.random(shape) < 0.6
    se[shape[0] // 2, shape[1] // 2] = True
    return se


@oracle_test(dtypes=[np.float64])
@pytest.mark.parametrize("se_shape", [(3, 3), (1, 5), (5, 3)])
def test_erosion_dilation_match_scipy(rng, batch_shape, dtype, se_shape):
    mask = random_mask(rng, batch_shape + SHAPE, 0.55)
    for se in (random_structure(rng, se_shape), np.ones(se_shape, bool)):
        check_batched(lambda m: binary_erosion(m, se), lambda m: ndi.binary_erosion(m, se), (mask,),
                      batch_shape, 2)
        check_batched(lambda m: binary_dilation(m, se), lambda m: ndi.binary_dilation(m, se), (mask,),
                      batch_shape, 2)


@oracle_test(dtypes=[np.float64])
@pytest.mark.parametrize("size_px", [3, 5])
def test_median_matches_scipy(rng, batch_shape, dtype, size_px):
    mask = random_mask(rng, batch_shape + SHAPE, 0.5)
    check_batched(lambda m: binary_median(m, size_px),
                  lambda m: ndi.median_filter(m, size_px, mode="constant", cval=0), (mask,), batch_shape, 2)


def test_clean_mask_is_algorithm_1_chain(rng):
    mask = random_mask(rng, (4,) + SHAPE, 0.4)
    s = MorphologySettings(median_px=3, erosion_px=3, dilation_px=5, shape="cross")
    ref = [ndi.binary_dilation(ndi.binary_erosion(ndi.median_filter(m, 3, mode="constant"),
                                                  structuring_element("cross", 3)),
                               structuring_element("cross", 5)) for m in mask]
    assert (np.asarray(clean_mask(mask, s)) == np.stack(ref)).all()


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="median_px"):
        MorphologySettings(median_px=4)
    with pytest.raises(ValueError, match="odd"):
        binary_erosion(np.zeros((5, 5), bool), np.ones((2, 3), bool))
    with pytest.raises(ValueError, match=r"\(\*, H, W\)"):
        binary_median(np.zeros(5, bool), 3)
    with pytest.raises(ValueError, match="shape must be"):
        structuring_element("disk", 3)
