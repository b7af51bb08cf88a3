"""Residual statistics shared by the one-camera and the rig calibration."""

from __future__ import annotations

import numpy as np

__all__ = ["rms"]


def rms(d: np.ndarray) -> float:
    """Root mean square of 2-D residual vectors (N, 2): ``sqrt(mean(dx² + dy²))``; NaN when N = 0."""
    d = np.asarray(d).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if len(d) else float("nan")
