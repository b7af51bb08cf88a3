"""Tag quads and coordinates: which hypotheses are sane, tag homographies, detection-scale ↔ full-resolution pixels.

Every buffer sized from corner coordinates has a hard cap, and degenerate hypotheses (non-finite or
absurdly large corners, self-intersecting quads, slivers: :func:`sane_quads`) are dropped before
anything is sized from them. Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = [
    "MAX_BLUR_PX",
    "MIN_TAG_SIDE_PX",
    "homographies_from_corners",
    "resize_image",
    "sane_quads",
    "to_det",
    "to_full",
]

# Hard bounds on every buffer whose size follows from corner coordinates. A tag hypothesis is only
# worked on when sane_quads() accepts it; past that, these caps (here and next to the code they bound)
# hold whatever its corners say.
MIN_TAG_SIDE_PX = 2.0  # a shorter side cannot carry a code
MAX_BLUR_PX = 20.0  # blur sigma used to size profiles and model grids


def sane_quads(quads: np.ndarray, size: tuple[int, int], shape: bool = True) -> np.ndarray:
    """(N,) True where a quad can be a tag seen in an image of ``size`` = (w, h).

    A sane quad has finite corners within the image (a quarter-image margin) and no side longer than the
    image diagonal; with ``shape`` also every side at least ``MIN_TAG_SIDE_PX``, convex (not
    self-intersecting) and not a sliver (area at least 2% of its longest side squared). Anything else is a
    degenerate hypothesis: it is dropped (decoder output, predictions) or left unrefined
    (``refine_corners`` input), never used to size a buffer.
    """
    q = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    if len(q) == 0:
        return np.zeros(0, bool)
    w, h = float(size[0]), float(size[1])
    finite = np.isfinite(q).all(axis=(1, 2))
    q = np.where(np.isfinite(q), q, 0.0)
    mx, my = 0.25 * w + 2.0, 0.25 * h + 2.0
    inside = ((q[..., 0] >= -mx) & (q[..., 0] <= w - 1 + mx) & (q[..., 1] >= -my) & (q[..., 1] <= h - 1 + my)).all(1)
    e = np.roll(q, -1, axis=1) - q
    L = np.linalg.norm(e, axis=2)
    ok = finite & inside & (L.max(axis=1) <= math.hypot(w, h))
    if not shape:
        return ok
    e2 = np.roll(e, -1, axis=1)
    cross = e[..., 0] * e2[..., 1] - e[..., 1] * e2[..., 0]
    convex = (cross > 0).all(axis=1) | (cross < 0).all(axis=1)
    area = 0.5 * np.abs((q[:, :, 0] * np.roll(q[:, :, 1], -1, axis=1) - np.roll(q[:, :, 0], -1, axis=1) * q[:, :, 1])
                        .sum(axis=1))
    return ok & (L.min(axis=1) >= MIN_TAG_SIDE_PX) & convex & (area >= 0.02 * L.max(axis=1) ** 2)


def homographies_from_corners(q: np.ndarray, n: int) -> np.ndarray:
    """(T, 3, 3) homographies tag cells → image from corner arrays (T, 4, 2)."""
    src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32)
    return np.stack([cv2.getPerspectiveTransform(src, qq.astype(np.float32)) for qq in q]).astype(np.float64)


def resize_image(img: np.ndarray, scale: float) -> np.ndarray:
    """An image resized by ``scale`` (area averaging down, bicubic up); the image itself at scale 1."""
    if scale == 1.0:
        return img
    h, w = img.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    return cv2.resize(img, size, interpolation=interp)


def to_full(pts: np.ndarray, det_size: tuple[int, int], full_size: tuple[int, int]) -> np.ndarray:
    """Pixels in a resized image → pixels in the full image (OpenCV centre convention, per axis)."""
    sx, sy = full_size[0] / det_size[0], full_size[1] / det_size[1]
    out = np.array(pts, dtype=np.float64, copy=True)
    out[..., 0] = (out[..., 0] + 0.5) * sx - 0.5
    out[..., 1] = (out[..., 1] + 0.5) * sy - 0.5
    return out


def to_det(pts: np.ndarray, det_size: tuple[int, int], full_size: tuple[int, int]) -> np.ndarray:
    """Pixels in the full image → pixels in a resized one (inverse of :func:`to_full`)."""
    return to_full(pts, full_size, det_size)
