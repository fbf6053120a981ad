"""Binary clean-up of band-passed masks: median filter, erosion, dilation, batched over windows.

ring-marker-localization-and-attitude.txt Algorithm 1 lines 11-12 (``medianBlur`` then
``dilation``) and its Sec. III-B erosion-dilation ("corrosion-dilation") filter. All functions
take ``(*, H, W)`` bool masks (leading axes are batch, e.g. windows) and treat pixels outside the
image as False, as ``scipy.ndimage.binary_erosion`` / ``binary_dilation`` with ``border_value=0``
and ``scipy.ndimage.median_filter(mode="constant", cval=0)``. Structuring elements are static
numpy arrays of odd shape; full rectangles run as two 1-D passes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class MorphologySettings:
    """Clean-up chain median -> erosion -> dilation; static fields (they shape the program); 0 = skip."""

    median_px: int = 3
    """Median filter side, px (odd; 0 skips)."""
    erosion_px: int = 0
    """Erosion structuring-element side, px (odd; 0 skips)."""
    dilation_px: int = 3
    """Dilation structuring-element side, px (odd; 0 skips)."""
    shape: str = "square"
    """Structuring element of erosion and dilation: "square" or "cross"."""

    def __post_init__(self) -> None:
        for name in ("median_px", "erosion_px", "dilation_px"):
            v = getattr(self, name)
            if v < 0 or (v and v % 2 == 0):
                raise ValueError(f"MorphologySettings.{name} must be 0 or odd and positive, got {v}")
        if self.shape not in ("square", "cross"):
            raise ValueError(f"MorphologySettings.shape must be 'square' or 'cross', got {self.shape!r}")


def structuring_element(shape: str, size_px: int) -> np.ndarray:
    """``(size_px, size_px)`` bool element: "square" (all True) or "cross" (centre row and column)."""
    if size_px <= 0 or size_px % 2 == 0:
        raise ValueError(f"structuring_element: size_px must be odd and positive, got {size_px}")
    if shape == "square":
        return np.ones((size_px, size_px), bool)
    if shape == "cross":
        se = np.zeros((size_px, size_px), bool)
        se[size_px // 2, :] = se[:, size_px // 2] = True
        return se
    raise ValueError(f"structuring_element: shape must be 'square' or 'cross', got {shape!r}")


def _check(mask: jax.Array, structure: np.ndarray, name: str) -> tuple[int, int]:
    if mask.ndim < 2:
        raise ValueError(f"{name}: mask must have shape (*, H, W), got {mask.shape}")
    if structure.ndim != 2 or structure.shape[0] % 2 == 0 or structure.shape[1] % 2 == 0:
        raise ValueError(f"{name}: structure must be 2-D with odd sides, got shape {structure.shape}")
    return structure.shape[0] // 2, structure.shape[1] // 2


def _shifted(padded: jax.Array, dy: int, dx: int, ry: int, rx: int, h: int, w: int) -> jax.Array:
    """View of the zero-padded mask at offset (dy, dx): element i is mask[i + (dy, dx)]."""
    return padded[..., ry + dy: ry + dy + h, rx + dx: rx + dx + w]


def _combine(mask: jax.Array, offsets: list[tuple[int, int]], ry: int, rx: int, op) -> jax.Array:
    h, w = mask.shape[-2:]
    pad = [(0, 0)] * (mask.ndim - 2) + [(ry, ry), (rx, rx)]
    padded = jnp.pad(mask, pad)
    out = None
    for dy, dx in offsets:
        s = _shifted(padded, dy, dx, ry, rx, h, w)
        out = s if out is None else op(out, s)
    return out


def _apply(mask: jax.Array, structure: np.ndarray, sign: int, op) -> jax.Array:
    ry, rx = structure.shape[0] // 2, structure.shape[1] // 2
    if structure.all():
        # A full rectangle is separable: a row pass then a column pass.
        rows = _combine(mask, [(0, dx) for dx in range(-rx, rx + 1)], 0, rx, op)
        return _combine(rows, [(dy, 0) for dy in range(-ry, ry + 1)], ry, 0, op)
    offsets = [(sign * (j - ry), sign * (i - rx)) for j, i in zip(*np.nonzero(structure))]
    if not offsets:
        return jnp.zeros_like(mask)
    return _combine(mask, offsets, ry, rx, op)


def binary_erosion(mask: jax.Array, structure: np.ndarray) -> jax.Array:
    """Erosion: ``out[i] = AND over structure offsets o of mask[i + o]`` (outside = False).

    Args:
        mask: ``(*, H, W)`` bool.
        structure: ``(a, b)`` numpy bool, odd sides, centred.

    Returns:
        ``(*, H, W)`` bool, equal to ``scipy.ndimage.binary_erosion(mask, structure)`` per image.
    """
    structure = np.asarray(structure, bool)
    _check(mask, structure, "binary_erosion")
    return _morph(jnp.asarray(mask, jnp.bool_), structure.tobytes(), structure.shape, 1)


def binary_dilation(mask: jax.Array, structure: np.ndarray) -> jax.Array:
    """Dilation: ``out[i] = OR over structure offsets o of mask[i - o]`` (outside = False).

    Args:
        mask: ``(*, H, W)`` bool.
        structure: ``(a, b)`` numpy bool, odd sides, centred.

    Returns:
        ``(*, H, W)`` bool, equal to ``scipy.ndimage.binary_dilation(mask, structure)`` per image.
    """
    structure = np.asarray(structure, bool)
    _check(mask, structure, "binary_dilation")
    return _morph(jnp.asarray(mask, jnp.bool_), structure.tobytes(), structure.shape, -1)


@partial(jax.jit, static_argnums=(1, 2, 3))
def _morph(mask, se_bytes, se_shape, sign):
    structure = np.frombuffer(se_bytes, bool).reshape(se_shape)
    op = jnp.logical_and if sign > 0 else jnp.logical_or
    return _apply(mask, structure, sign, op)


def binary_median(mask: jax.Array, size_px: int = 3) -> jax.Array:
    """Median of a binary image over a ``size_px`` square: True where most of the square is True.

    Args:
        mask: ``(*, H, W)`` bool.
        size_px: odd side of the square, px.

    Returns:
        ``(*, H, W)`` bool, equal to ``scipy.ndimage.median_filter(mask, size_px, mode="constant")``.
    """
    if size_px <= 0 or size_px % 2 == 0:
        raise ValueError(f"binary_median: size_px must be odd and positive, got {size_px}")
    _check(mask, np.ones((size_px, size_px), bool), "binary_median")
    return _median(jnp.asarray(mask, jnp.bool_), size_px)


@partial(jax.jit, static_argnums=(1,))
def _median(mask, size_px):
    box = _apply(mask.astype(jnp.int32), np.ones((size_px, size_px), bool), 1, jnp.add)
    return box > (size_px * size_px) // 2


def clean_mask(mask: jax.Array, settings: MorphologySettings) -> jax.Array:
    """Algorithm 1 post-processing: median, then erosion, then dilation (each skipped when 0).

    Args:
        mask: ``(*, H, W)`` bool band-passed frames.
        settings: static filter sizes.

    Returns:
        ``(*, H, W)`` bool cleaned frames.
    """
    out = jnp.asarray(mask, jnp.bool_)
    if settings.median_px:
        out = binary_median(out, settings.median_px)
    if settings.erosion_px:
        out = binary_erosion(out, structuring_element(settings.shape, settings.erosion_px))
    if settings.dilation_px:
        out = binary_dilation(out, structuring_element(settings.shape, settings.dilation_px))
    return out
