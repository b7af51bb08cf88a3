"""Image reading: one place that turns a file into an array and names the file when it cannot."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

__all__ = ["ImageReadError", "read_image"]


class ImageReadError(OSError):
    """An image file is missing, unreadable or corrupt. The message names the file."""


def read_image(path: str | Path, *, color: bool | None = None) -> np.ndarray:
    """Read an image without changing its bit depth.

    Returns (H, W) for grey images (uint8 or uint16) or (H, W, 3) RGB (channel order R, G, B).
    ``color=True`` converts grey to RGB, ``color=False`` converts colour to grey (luminance).

    Raises:
        ImageReadError: the file is missing, unreadable or not a decodable image.
    """
    p = Path(path)
    if not p.is_file():
        raise ImageReadError(f"{p}: no such image file")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ImageReadError(f"{p}: cannot decode image (corrupt or unsupported format)")
    if img.ndim == 3:
        img = img[..., :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.shape[2] == 3 else img
    if color is True and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif color is False and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img
