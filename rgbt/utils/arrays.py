"""Small array operations shared by detection, board rendering and the report."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["bilinear", "percentiles", "to_gray", "to_uint8"]


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) view of an image: grey input is returned as is, RGB (H, W, 3) as luminance in its own dtype."""
    img = np.asarray(image)
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        rgb = img[..., :3]
        if rgb.dtype in (np.uint8, np.uint16, np.float32):
            return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        return (rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")


def percentiles(img: np.ndarray, pcts: Sequence[float], mask: np.ndarray | None = None) -> np.ndarray:
    """Percentiles of an image on a sub-sampled grid (a million samples at most), ignoring NaNs."""
    step = max(1, int(math.sqrt(img.size / 1.0e6)))
    sub = img[::step, ::step]
    if mask is not None:
        sub = sub[mask[::step, ::step]]
    sub = np.asarray(sub, dtype=np.float64).reshape(-1)
    sub = sub[np.isfinite(sub)]
    if sub.size == 0:
        return np.zeros(len(pcts))
    return np.percentile(sub, pcts)


def to_uint8(img: np.ndarray, low_pct: float = 0.5, high_pct: float = 99.5, *,
             mask: np.ndarray | None = None, invert: bool = False) -> np.ndarray:
    """Percentile stretch of any array to uint8 (each value on its own: (H, W) or (H, W, C) alike).

    ``low_pct`` → 0, ``high_pct`` → 255 (clipped, rounded); NaNs go to the low end; a flat image is all 0
    (255 when inverted). ``mask`` (H, W) bool restricts the percentiles to those pixels.
    """
    lo, hi = percentiles(img, (low_pct, high_pct), mask)
    if not hi > lo:
        return np.full(img.shape, 0 if not invert else 255, np.uint8)
    scale = 255.0 / (hi - lo)
    out = (np.asarray(img, dtype=np.float32) - np.float32(lo)) * np.float32(scale)
    out = np.clip(np.nan_to_num(out, nan=0.0) + 0.5, 0, 255).astype(np.uint8)
    return 255 - out if invert else out


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 2-D array of any dtype at float positions, in float64.

    Args:
        img: (H, W) array (H, W >= 2).
        x, y: positions of any (equal) shape in OpenCV's pixel convention; clamped to the image.

    Returns:
        samples of the shape of ``x``.
    """
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    a = img[y0, x0].astype(np.float64)
    b = img[y0, x0 + 1].astype(np.float64)
    c = img[y0 + 1, x0].astype(np.float64)
    d = img[y0 + 1, x0 + 1].astype(np.float64)
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
