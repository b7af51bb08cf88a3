"""Image files to arrays, one place: the bit depth is kept and a file that cannot be read is named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rgbt.errors import ImageReadError
from rgbt.utils import IMAGE_SUFFIXES

__all__ = ["IMAGE_SUFFIXES", "ImageReadError", "decode_image", "read_file_bytes", "read_image"]


def read_file_bytes(p: Path) -> bytes:
    """The bytes of an image file; a missing or unreadable file raises ``ImageReadError`` naming it."""
    if not p.is_file():
        raise ImageReadError(f"{p}: no such image file")
    try:
        return p.read_bytes()
    except OSError as e:
        raise ImageReadError(f"{p}: cannot read image file ({e.strerror or e})") from None


def decode_image(data: bytes, p: Path) -> np.ndarray:
    """Decode an encoded image (any format OpenCV reads) at its own depth: (H, W) grey or (H, W, 3) RGB.

    An alpha channel is dropped; ``p`` only names the file in the ``ImageReadError`` of undecodable data.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise ImageReadError(f"{p}: cannot decode image (corrupt or unsupported format)")
    if img.ndim == 3:
        img = img[..., :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.shape[2] == 3 else img[..., 0]
    return img


def read_image(path: str | Path, *, color: bool | None = None) -> np.ndarray:
    """Read an image without changing its bit depth.

    Returns (H, W) for grey images (uint8 or uint16) or (H, W, 3) RGB (channel order R, G, B).
    ``color=True`` converts grey to RGB, ``color=False`` converts colour to grey (luminance).

    Raises:
        ImageReadError: the file is missing, unreadable or not a decodable image.
    """
    p = Path(path)
    img = decode_image(read_file_bytes(p), p)
    if color is True and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif color is False and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img
