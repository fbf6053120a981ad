"""Run kernels against independent numpy/scipy oracles over batch shapes and float dtypes.

jaxlie's tests/utils.py idea: one decorator parametrizes a test over leading batch shapes and
float64/float32; :func:`check_batched` runs the kernel once on the whole batch and the oracle on
every batch element separately, so both the maths and the batching are checked.
"""

from __future__ import annotations

import itertools
from typing import Callable

import numpy as np
import pytest

BATCH_SHAPES = [(), (3,), (2, 3)]
DTYPES = [np.float64, np.float32]
TOLERANCE = {np.dtype(np.float64): 1e-9, np.dtype(np.float32): 1e-4}


def oracle_test(batch_shapes=BATCH_SHAPES, dtypes=DTYPES):
    """Decorator: parametrize a test over ``batch_shape`` and ``dtype`` arguments."""

    def deco(fn):
        fn = pytest.mark.parametrize("batch_shape", batch_shapes, ids=lambda s: "b" + "x".join(map(str, s)))(fn)
        return pytest.mark.parametrize("dtype", dtypes, ids=lambda d: np.dtype(d).name)(fn)

    return deco


def assert_close(actual, expected, dtype=np.float64, what: str = "value") -> None:
    """Equal for ints/bools, relative+absolute tolerance for floats; NaN must match NaN."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    if actual.dtype.kind in "biu" and expected.dtype.kind in "biu":
        bad = np.argwhere(actual != expected)
        assert bad.size == 0, f"{what}: {len(bad)} mismatches, first at {bad[0].tolist()}"
        return
    tol = TOLERANCE[np.dtype(dtype)]
    np.testing.assert_allclose(actual, expected, rtol=tol, atol=tol * 10, equal_nan=True, err_msg=what)


def check_batched(kernel: Callable, oracle: Callable, inputs: tuple, batch_shape: tuple, n_core: int,
                  dtype=np.float64) -> None:
    """``kernel(*inputs)`` on ``(*batch, ...)`` inputs equals ``oracle`` applied per batch element.

    Args:
        kernel: batched function returning an array or a tuple of arrays with leading ``batch_shape``.
        oracle: numpy function of one element's inputs, returning the same structure without batch.
        inputs: arrays with leading ``batch_shape``; the last ``n_core`` axes of each are the element.
        batch_shape: the leading shape.
        n_core: number of trailing axes of an element (unused for checking, documents intent).
        dtype: float tolerance to use.
    """
    out = kernel(*inputs)
    outs = out if isinstance(out, tuple) else (out,)
    for index in itertools.product(*(range(n) for n in batch_shape)):
        element = tuple(np.asarray(a)[index] for a in inputs)
        assert all(e.ndim >= n_core for e in element)
        ref = oracle(*element)
        refs = ref if isinstance(ref, tuple) else (ref,)
        for k, (o, r) in enumerate(zip(outs, refs)):
            assert_close(np.asarray(o)[index], r, dtype, what=f"output {k} at batch index {index}")


def random_mask(rng: np.random.Generator, shape: tuple, density: float) -> np.ndarray:
    """Fresh random bool mask of the given density."""
    return rng.random(shape) < density


def adversarial_masks(h: int = 41, w: int = 47) -> dict[str, np.ndarray]:
    """Masks that break naive labelling: snakes, a spiral, checkerboards, full, empty, borders."""
    masks: dict[str, np.ndarray] = {"snake_rows": _snake(h, w), "snake_cols": _snake(w, h).T.copy(),
                                    "spiral": _spiral(h, w)}
    yy, xx = np.mgrid[:h, :w]
    masks["checkerboard"] = (yy + xx) % 2 == 0
    masks["checkerboard_2px"] = ((yy // 2) + (xx // 2)) % 2 == 0
    masks["diagonals"] = (yy - xx) % 3 == 0
    masks["anti_diagonal_staircase"] = (yy + xx) % 4 == 0
    masks["full"] = np.ones((h, w), bool)
    masks["empty"] = np.zeros((h, w), bool)
    border = np.zeros((h, w), bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    masks["border"] = border
    masks["isolated_pixels"] = (yy % 2 == 0) & (xx % 2 == 0)
    return masks


def _snake(h: int, w: int) -> np.ndarray:
    """One boustrophedon path: every other row full, joined alternately at the right and left."""
    snake = np.zeros((h, w), bool)
    snake[::2, :] = True
    for r in range(1, h, 2):
        snake[r, w - 1 if (r // 2) % 2 == 0 else 0] = True
    return snake


def _spiral(h: int, w: int) -> np.ndarray:
    """One 4-connected path spiralling inwards with one-pixel gaps between its turns."""
    m = np.zeros((h, w), bool)
    dirs = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    y = x = d = 0
    m[0, 0] = True
    while True:
        for _ in range(2):
            dy, dx = dirs[d]
            ny, nx, ay, ax = y + dy, x + dx, y + 2 * dy, x + 2 * dx
            ahead_set = 0 <= ay < h and 0 <= ax < w and m[ay, ax]
            if 0 <= ny < h and 0 <= nx < w and not m[ny, nx] and not ahead_set:
                y, x = ny, nx
                m[y, x] = True
                break
            d = (d + 1) % 4
        else:
            return m
