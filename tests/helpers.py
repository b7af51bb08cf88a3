"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations

import cv2
import numpy as np


# --- io/calibration
def thermal_field(h: int = 96, w: int = 128) -> np.ndarray:
    """A smooth scalar field in [0, 1] with a gradient, a hot blob and a cold blob."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = 0.5 * x / (w - 1) + 0.2 * y / (h - 1)
    f += 0.35 * np.exp(-((x - 0.7 * w) ** 2 + (y - 0.4 * h) ** 2) / (2 * (0.12 * w) ** 2))
    f -= 0.15 * np.exp(-((x - 0.25 * w) ** 2 + (y - 0.7 * h) ** 2) / (2 * (0.1 * w) ** 2))
    return (f - f.min()) / (f.max() - f.min())


def apply_palette(lut: np.ndarray, f: np.ndarray) -> np.ndarray:
    """False-colour uint8 RGB of a scalar field in [0, 1] through a (L, 3) palette curve (nearest entry)."""
    idx = np.clip(np.round(f * (len(lut) - 1)), 0, len(lut) - 1).astype(int)
    return np.clip(np.round(lut[idx]), 0, 255).astype(np.uint8)


def jpeg_bytes(rgb: np.ndarray, quality: int = 92) -> bytes:
    """An (H, W, 3) uint8 RGB image encoded as JPEG."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def rank_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two arrays of the same size."""
    ra = np.argsort(np.argsort(a.ravel())).astype(float)
    rb = np.argsort(np.argsort(b.ravel())).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])
