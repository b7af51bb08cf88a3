"""Depth images registered to one camera, as float32 metres: RealSense / ZED conventions.

- 16-bit integer images (PNG, TIFF) hold millimetres, as RealSense (``z16`` with the default depth scale
  0.001) and ZED (``saveDepth`` PNG) write them; a different unit is ``depth_scale`` metres per count
  (e.g. 0.0001 for a D4xx in high-accuracy mode, 0.00025 for an L515).
- Float images (32-bit TIFF, ``.npy``) hold metres, as ZED's ``MEASURE.DEPTH`` in metres.
- Zero means no depth; so do NaN and ±inf (ZED marks occluded, too-close and too-far pixels with them) and
  negative values. Every such pixel comes back as 0.

Values are Z depths (along the camera's optical axis, not ranges along the ray), as both SDKs give them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rgbt.errors import ImageBudgetError, ImageReadError
from rgbt.io.budget import max_image_pixels
from rgbt.io.images import read_image

__all__ = ["DEPTH_SUFFIXES", "depth_to_metres", "read_depth"]

DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy", ".pgm")
_DEFAULT_SCALE = 0.001  # millimetres


def depth_to_metres(depth: np.ndarray, depth_scale: float | None = None) -> np.ndarray:
    """A depth array as float32 metres, 0 where there is no depth.

    Args:
        depth: ``(H, W)`` integer counts (``depth_scale`` metres each, default 0.001: millimetres) or floats
            (metres; ``depth_scale`` multiplies them when given).

    Returns:
        ``(H, W)`` float32; 0 for zero, negative, NaN and infinite inputs.
    """
    a = np.asarray(depth)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"a depth image must have shape (H, W), got {a.shape}")
    if a.dtype.kind in "ui":
        out = a.astype(np.float32) * np.float32(depth_scale if depth_scale is not None else _DEFAULT_SCALE)
    elif a.dtype.kind == "f":
        out = a.astype(np.float32) * np.float32(depth_scale if depth_scale is not None else 1.0)
    else:
        raise TypeError(f"a depth image must hold integers or floats, got {a.dtype}")
    out[~np.isfinite(out) | (out < 0)] = 0.0
    return out


def read_depth(path: str | Path, depth_scale: float | None = None) -> np.ndarray:
    """Read a depth image file (16-bit PNG/TIFF millimetres, float TIFF or ``.npy`` metres) as float32 metres.

    Raises:
        ImageReadError: the file is missing, unreadable, not an image, has colour channels or a bit depth
            that is not depth (8-bit).
    """
    p = Path(path)
    if p.suffix.lower() == ".npy":
        if not p.is_file():
            raise ImageReadError(f"{p}: no such depth file")
        try:
            arr = np.load(p, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ImageReadError(f"{p}: cannot read depth array ({e})") from None
        if arr.size > max_image_pixels():
            raise ImageBudgetError(f"{p}: depth array of {arr.size} values, over the limit of "
                                   f"{int(max_image_pixels())} pixels")
        arr = np.array(arr)
    else:
        arr = read_image(p)
    if arr.ndim != 2:
        raise ImageReadError(f"{p}: a depth image must have one channel, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        raise ImageReadError(f"{p}: an 8-bit image is not depth (expected 16-bit millimetres or float metres)")
    try:
        return depth_to_metres(arr, depth_scale)
    except (TypeError, ValueError) as e:
        raise ImageReadError(f"{p}: {e}") from None

