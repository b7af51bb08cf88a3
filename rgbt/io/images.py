"""Image files to arrays, one place: the bit depth is kept, the pixel budget is checked from the header before
decoding (:mod:`rgbt.io.budget`), and a file that cannot be read is named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rgbt.errors import ImageBudgetError, ImageReadError
from rgbt.io.budget import check_pixel_budget, max_image_pixels
from rgbt.utils import IMAGE_SUFFIXES

__all__ = ["IMAGE_SUFFIXES", "ImageReadError", "decode_image", "imdecode", "read_file_bytes", "read_image"]


def read_file_bytes(p: Path) -> bytes:
    """The bytes of an image file; a missing or unreadable file raises ``ImageReadError`` naming it."""
    if not p.is_file():
        raise ImageReadError(f"{p}: no such image file")
    try:
        return p.read_bytes()
    except OSError as e:
        raise ImageReadError(f"{p}: cannot read image file ({e.strerror or e})") from None


def imdecode(data: bytes, name: str | Path, *, max_pixels: float | None = None) -> np.ndarray | None:
    """``cv2.imdecode(data, IMREAD_UNCHANGED)`` behind the pixel budget; None where OpenCV cannot decode it.

    The header's claimed size is checked first (``check_pixel_budget``), so OpenCV never allocates for a
    bomb; an OpenCV error (``cv2.error``) becomes an ``ImageReadError`` naming ``name``.

    Raises:
        ImageBudgetError: over the pixel limit, or less data than the claimed size needs.
        ImageReadError: no readable size in the header, or OpenCV failed.
    """
    check_pixel_budget(data, max_pixels, name=name)
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        reason = (str(e).strip().splitlines() or ["OpenCV error"])[-1]
        raise ImageReadError(f"{name}: cannot decode image (OpenCV: {reason})") from None
    if img is not None and img.shape[0] * img.shape[1] > max_image_pixels(max_pixels):
        # the header and the decoder disagree (a multi-image file?): keep the promise anyway
        raise ImageBudgetError(f"{name}: decoded to {img.shape[1]}x{img.shape[0]} pixels, over the limit of "
                               f"{int(max_image_pixels(max_pixels))} pixels")
    return img


def decode_image(data: bytes, p: Path, *, max_pixels: float | None = None) -> np.ndarray:
    """Decode an encoded image (any format OpenCV reads) at its own depth: (H, W) grey or (H, W, 3) RGB.

    An alpha channel is dropped; ``p`` only names the file in the ``ImageReadError`` of undecodable data.
    The claimed size is checked against the pixel budget before decoding (``max_pixels``: see
    :func:`rgbt.io.max_image_pixels`).

    Raises:
        ImageBudgetError: over the pixel limit, or less data than the claimed size needs.
        ImageReadError: not a decodable image.
    """
    img = imdecode(data, p, max_pixels=max_pixels)
    if img is None:
        raise ImageReadError(f"{p}: cannot decode image (corrupt or unsupported format)")
    if img.ndim == 3:
        img = img[..., :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.shape[2] == 3 else img[..., 0]
    return img


def read_image(path: str | Path, *, color: bool | None = None, max_pixels: float | None = None) -> np.ndarray:
    """Read an image without changing its bit depth.

    Returns (H, W) for grey images (uint8 or uint16) or (H, W, 3) RGB (channel order R, G, B).
    ``color=True`` converts grey to RGB, ``color=False`` converts colour to grey (luminance).
    ``max_pixels``: the pixel limit (default 250 MP; see :func:`rgbt.io.max_image_pixels`), checked from the
    header before the file is read whole.

    Raises:
        ImageBudgetError: the header claims more pixels than the limit, or more than the file's data can fill.
        ImageReadError: the file is missing, unreadable or not a decodable image.
    """
    p = Path(path)
    check_pixel_budget(p, max_pixels)  # from the header on disk: a bomb is never read whole or decoded
    img = decode_image(read_file_bytes(p), p, max_pixels=max_pixels)
    if color is True and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif color is False and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img
