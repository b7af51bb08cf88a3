"""Correspondences: both cameras' keypoints of one pair, intersected by key and undistorted (the paper's
S_RGB ∩ S_Th, eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.calibration import CameraModel

__all__ = ["PairPoints", "match_keypoints", "pair_points"]


@dataclass
class PairPoints:
    """One image pair's common keypoints (S_RGB ∩ S_Th) in both cameras.

    ``rgb_px`` / ``thermal_px`` are the detected (distorted) pixels, ``rgb_und`` / ``thermal_und`` the same
    points undistorted with each camera's own model (same camera matrix). ``rgb_all`` /
    ``thermal_all`` keep every keypoint each camera saw in this pair, ``(keys (K,), px (K, 2))``: the
    pose solver uses all of them, the homographies only the common ones.
    """

    name: str
    keys: np.ndarray  # (M,)
    rgb_px: np.ndarray  # (M, 2)
    thermal_px: np.ndarray  # (M, 2)
    rgb_und: np.ndarray  # (M, 2)
    thermal_und: np.ndarray  # (M, 2)
    rgb_all: tuple[np.ndarray, np.ndarray] | None = None
    thermal_all: tuple[np.ndarray, np.ndarray] | None = None
    rgb_path: str | None = None
    thermal_path: str | None = None

    def __len__(self) -> int:
        return int(len(self.keys))


def match_keypoints(keys_rgb: np.ndarray, uv_rgb: np.ndarray, keys_thermal: np.ndarray, uv_thermal: np.ndarray,
                    rgb: CameraModel, thermal: CameraModel, name: str = "",
                    rgb_path: str | None = None, thermal_path: str | None = None) -> PairPoints:
    """Intersect two cameras' keypoints by key and undistort each side with its own model.

    Args:
        keys_rgb: (K1,) int keys; uv_rgb: (K1, 2) detected RGB pixels. Same for thermal (K2,).
        rgb, thermal: the cameras' models (``CameraModel.undistort_points``).

    Returns:
        PairPoints with the M common keys in ascending order.
    """
    kr = np.asarray(keys_rgb, dtype=np.int64).reshape(-1)
    kt = np.asarray(keys_thermal, dtype=np.int64).reshape(-1)
    ur = np.asarray(uv_rgb, dtype=np.float64).reshape(-1, 2)
    ut = np.asarray(uv_thermal, dtype=np.float64).reshape(-1, 2)
    if len(kr) != len(ur) or len(kt) != len(ut):
        raise ValueError(f"{name or 'pair'}: keys and pixels differ in length")
    common, ir, it = np.intersect1d(kr, kt, assume_unique=False, return_indices=True)
    pr, pt = ur[ir], ut[it]
    return PairPoints(name, common, pr, pt, rgb.undistort_points(pr), thermal.undistort_points(pt),
                      (kr, ur), (kt, ut), rgb_path, thermal_path)


def pair_points(det_rgb: Any, det_thermal: Any, rgb: CameraModel, thermal: CameraModel, name: str | None = None,
                include_centres: bool = True) -> PairPoints:
    """Common keypoints of two ``rgbt.detect.Detections`` (one per camera) of the same moment."""
    kr, ur = det_rgb.keypoints(include_centres=include_centres)
    kt, ut = det_thermal.keypoints(include_centres=include_centres)
    rp, tp = getattr(det_rgb, "path", None), getattr(det_thermal, "path", None)
    if name is None:
        name = Path(rp).stem if rp else ""
    return match_keypoints(kr, ur, kt, ut, rgb, thermal, name, rp and str(rp), tp and str(tp))
