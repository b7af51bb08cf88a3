"""Preprocessing before decoding: grey, percentile stretch to uint8, background flattening, polarity.

Thermal boards show tags bright on a dark plate (inverted polarity), unevenly heated; 16-bit and float
counts are stretched by percentiles. :func:`resolve_camera` picks the preprocessing when the camera is
not given.
"""

from __future__ import annotations

import cv2
import numpy as np

from rgbt.errors import DetectionError
from rgbt.utils import to_gray, to_uint8

__all__ = [
    "flatten_background",
    "normalize_to_uint8",
    "prepare",
    "preprocess_thermal",
    "resolve_camera",
    "to_gray",
]


def normalize_to_uint8(img: np.ndarray, low_pct: float = 0.5, high_pct: float = 99.5, *,
                       mask: np.ndarray | None = None, invert: bool = False) -> np.ndarray:
    """Percentile stretch to uint8: ``low_pct`` → 0, ``high_pct`` → 255 (clipped); works for any dtype.

    Args:
        img: (H, W) uint8, uint16 or float image, or (H, W, 3) (converted to luminance); NaNs are mapped to
            the low end.
        low_pct, high_pct: percentiles mapped to 0 and 255.
        mask: optional (H, W) bool; percentiles are taken over these pixels only.
        invert: map ``low_pct`` → 255 instead (for thermal boards whose tags read bright).

    Example:
        >>> normalize_to_uint8(np.array([[1000, 1100], [1200, 1300]], np.uint16), 0, 100).tolist()
        [[0, 85], [170, 255]]
    """
    return to_uint8(to_gray(img), low_pct, high_pct, mask=mask, invert=invert)


def flatten_background(img: np.ndarray, sigma_px: float | None = None) -> np.ndarray:
    """Image minus a wide Gaussian blur of itself (float32): removes uneven heating and vignetting.

    ``sigma_px`` defaults to 8% of the image's larger side, wide against any tag that fits in the frame
    several times. The blur is computed at reduced resolution (it is smooth by construction).
    """
    g = np.asarray(to_gray(img), dtype=np.float32)
    g = np.where(np.isfinite(g), g, np.nanmedian(g) if np.isfinite(g).any() else 0.0).astype(np.float32)
    h, w = g.shape
    sigma = float(sigma_px) if sigma_px else 0.08 * max(h, w)
    f = max(1, int(sigma // 4))
    small = cv2.resize(g, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA) if f > 1 else g
    # odd reflection at the borders keeps a linear trend linear under the blur (a plain mirror bends it,
    # which would leave a bright or dark frame around the image)
    pad = min(int(3 * sigma / f) + 1, max(small.shape) - 1)
    padded = np.pad(small, pad, mode="reflect", reflect_type="odd") if min(small.shape) > 1 else small
    bg = cv2.GaussianBlur(padded, (0, 0), sigma / f, borderType=cv2.BORDER_REPLICATE)
    if padded is not small:
        bg = bg[pad:pad + small.shape[0], pad:pad + small.shape[1]]
    if f > 1:
        bg = cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR)
    return g - bg


def preprocess_thermal(img: np.ndarray, *, invert: bool = False, flatten: bool | float = False,
                       low_pct: float = 0.5, high_pct: float = 99.5) -> np.ndarray:
    """Thermal (or any grey) image → uint8 ready for a detector.

    Args:
        img: (H, W) uint8 / uint16 / float counts, or (H, W, 3) (converted to luminance).
        invert: flip polarity (thermal AprilTag boards show bright tags on a dark plate).
        flatten: subtract a wide blur first (``True`` for the default width, or a sigma in pixels);
            helps unevenly heated boards and vignetting.
        low_pct, high_pct: percentile stretch range.

    Returns:
        (H, W) uint8 at the input's resolution.
    """
    g = to_gray(img)
    if flatten:
        g = flatten_background(g, None if flatten is True else float(flatten))
    return normalize_to_uint8(g, low_pct, high_pct, invert=invert)


def prepare(gray: np.ndarray, camera: str, invert: bool, flatten: bool) -> np.ndarray:
    """Full-resolution uint8 image for the decoder."""
    if camera == "rgb" and gray.dtype == np.uint8 and not flatten:
        return 255 - gray if invert else gray
    return preprocess_thermal(gray, invert=invert, flatten=flatten)


def resolve_camera(img: np.ndarray, camera: str) -> str:
    """``"rgb"`` or ``"thermal"``: ``camera`` itself, or for ``"auto"`` guessed from the image (colour → rgb;
    16-bit, float or grey up to 1280 px → thermal)."""
    if camera in ("rgb", "thermal"):
        return camera
    if camera != "auto":
        raise DetectionError(f"camera must be 'auto', 'rgb' or 'thermal', got {camera!r}")
    if img.ndim == 3 and img.shape[2] >= 3:
        sub = img[::7, ::7, :3].astype(np.int32)
        if np.abs(sub[..., 0] - sub[..., 1]).max() > 2 or np.abs(sub[..., 1] - sub[..., 2]).max() > 2:
            return "rgb"
    # grey: 16-bit / float counts are thermal; 8-bit grey up to SXGA is treated as thermal too (both
    # polarities are tried, which costs little and is harmless for a grey visible camera)
    h, w = img.shape[:2]
    if img.dtype != np.uint8 or max(h, w) <= 1280:
        return "thermal"
    return "rgb"
