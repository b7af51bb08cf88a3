"""What a point-target finder returns (:class:`PatternResult`), and the uint8 grey image the finders read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rgbt.utils import to_gray, to_uint8

__all__ = ["PatternResult", "as_u8", "empty_result", "pattern_result"]

@dataclass
class PatternResult:
    """Points found for a point-target board, before wrapping into ``rgbt.detect.Detections``.

    ``keys`` (N,) ascending, ``points`` (N, 2) pixels (OpenCV convention), ``reason`` plain words
    when nothing or little was found, ``info`` how (method, polarity, partial, orientation).
    """

    keys: np.ndarray
    points: np.ndarray
    image_size: tuple[int, int]
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keys)


def pattern_result(keys: np.ndarray, pts: np.ndarray, size: tuple[int, int], reason: str,
                   info: dict[str, Any]) -> PatternResult:
    """A :class:`PatternResult` of keys (N,) and points (N, 2), sorted by key."""
    keys = np.asarray(keys, np.int64).reshape(-1)
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    order = np.argsort(keys, kind="stable")
    return PatternResult(keys[order], pts[order], size, reason, info)


def empty_result(size: tuple[int, int], reason: str, info: dict[str, Any]) -> PatternResult:
    """Nothing found, and why (``reason``)."""
    return PatternResult(np.zeros(0, np.int64), np.zeros((0, 2)), size, reason, info)


def as_u8(gray: np.ndarray) -> np.ndarray:
    """A contiguous (H, W) uint8 image: colour to grey, other dtypes percentile-stretched (0.5–99.5 %)."""
    g = to_gray(np.asarray(gray))
    if g.dtype != np.uint8:
        g = to_uint8(g)
    return np.ascontiguousarray(g)
