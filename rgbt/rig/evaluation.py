"""Evaluation: registration residuals in thermal pixels (RGB pixel → undistort → H → distort → compare),
their statistics, the held-out split, and each camera's per-view RMS and coverage for the report."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.errors import RigError
from rgbt.rig.correspondences import PairPoints
from rgbt.rig.paper import _apply
from rgbt.rig.poses import board_pose
from rgbt.utils.residuals import rms

__all__ = [
    "camera_evidence",
    "coverage",
    "error_stats",
    "evaluate_homography",
    "holdout_split",
    "registration_errors",
    "view_rms",
]


def registration_errors(H: np.ndarray, rgb: CameraModel, thermal: CameraModel, rgb_px: np.ndarray,
                        thermal_px: np.ndarray) -> np.ndarray:
    """End-to-end registration residuals in thermal pixels, (N, 2) = predicted − observed (dx, dy).

    Detected RGB pixel → undistort (RGB model) → H → distort (thermal model) → compare with the detected
    (or true) thermal pixel: what a user sees when the warped RGB is laid over the raw thermal image.
    """
    rgb_px = np.asarray(rgb_px, dtype=np.float64).reshape(-1, 2)
    if len(rgb_px) == 0:
        return np.zeros((0, 2))
    pred = thermal.distort_points(_apply(np.asarray(H, float), rgb.undistort_points(rgb_px)))
    return pred - np.asarray(thermal_px, dtype=np.float64).reshape(-1, 2)


def error_stats(d: np.ndarray) -> dict[str, float]:
    """x, y and total error of residuals (N, 2): RMS, mean (bias), median and max of the length."""
    d = np.asarray(d, dtype=np.float64).reshape(-1, 2)
    if len(d) == 0:
        return {"n_points": 0}
    n = np.linalg.norm(d, axis=1)
    return {"n_points": int(len(d)), "rms_x": float(np.sqrt(np.mean(d[:, 0] ** 2))),
            "rms_y": float(np.sqrt(np.mean(d[:, 1] ** 2))), "rms": rms(d),
            "mean_x": float(d[:, 0].mean()), "mean_y": float(d[:, 1].mean()),
            "median": float(np.median(n)), "max": float(n.max())}


def evaluate_homography(H: np.ndarray | Callable[[PairPoints], np.ndarray], pairs: Sequence[PairPoints],
                        rgb: CameraModel, thermal: CameraModel, keep_points: bool = True) -> dict[str, Any]:
    """Registration error of one homography (or one per pair, a callable) on pairs: overall and per pair.

    Returns ``{"overall": error_stats, "per_pair": [{"pair", **error_stats}], "dx", "dy", "pair_index"}``
    (the point arrays only with ``keep_points``; rounded to 1e-4 px for the calibration file).
    """
    per, ds, idx = [], [], []
    for i, p in enumerate(pairs):
        Hp = H(p) if callable(H) else H
        d = registration_errors(Hp, rgb, thermal, p.rgb_px, p.thermal_px)
        per.append({"pair": p.name, **error_stats(d)})
        ds.append(d)
        idx.append(np.full(len(d), i))
    d = np.concatenate(ds) if ds else np.zeros((0, 2))
    out: dict[str, Any] = {"overall": error_stats(d), "per_pair": per}
    if keep_points:
        out["dx"] = np.round(d[:, 0], 4).tolist()
        out["dy"] = np.round(d[:, 1], 4).tolist()
        out["pair_index"] = np.concatenate(idx).astype(int).tolist() if idx else []
    return out


def holdout_split(names: Sequence[str], fraction: float, seed: int = 0,
                  min_fit: int = 3) -> tuple[list[int], list[int]]:
    """Indices (fit, held-out): a seeded random ``fraction`` of the pairs is held out, keeping ``min_fit``.

    ``fraction=0`` (or too few pairs) holds nothing out: the evaluation then runs on the fitted pairs.
    """
    n = len(names)
    if not 0 <= fraction < 1:
        raise RigError(f"holdout fraction must be in [0, 1), got {fraction}")
    k = int(round(fraction * n))
    k = max(0, min(k, n - min_fit))
    if fraction > 0 and k == 0 and n > min_fit:
        k = 1
    order = np.random.default_rng(seed).permutation(n)
    held = sorted(int(i) for i in order[:k])
    fit = sorted(int(i) for i in order[k:])
    return fit, held


def view_rms(camera: CameraModel, keys: np.ndarray, px: np.ndarray, board: Board) -> float:
    """One view's reprojection RMS (px) with the camera's intrinsics fixed and its board pose refitted."""
    return board_pose(camera, keys, px, board)[2]


def coverage(points: np.ndarray, image_size: tuple[int, int], grid: tuple[int, int] = (8, 6)) -> dict[str, Any]:
    """How much of the image the detected points cover: the fraction of ``grid`` cells (cols, rows) hit.

    Also returns the per-cell counts (rows × cols), for the report's coverage plot.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    w, h = image_size
    gx, gy = grid
    counts = np.zeros((gy, gx), dtype=int)
    if len(p):
        cx = np.clip(((p[:, 0] + 0.5) / w * gx).astype(int), 0, gx - 1)
        cy = np.clip(((p[:, 1] + 0.5) / h * gy).astype(int), 0, gy - 1)
        np.add.at(counts, (cy, cx), 1)
    return {"grid": [gx, gy], "fraction": float((counts > 0).mean()), "counts": counts.tolist()}


def _thin(points: np.ndarray, max_points: int, seed: int = 0) -> np.ndarray:
    if len(points) <= max_points:
        return points
    idx = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
    return points[idx]


def camera_evidence(camera: CameraModel, views: Sequence[tuple[str, np.ndarray, np.ndarray]], board: Board,
                    max_points: int = 6000) -> dict[str, Any]:
    """Per-view RMS and image coverage of one camera's views ``(name, keys, px)`` for the report."""
    per_view, pts = [], []
    for name, keys, px in views:
        if len(keys) < 4:
            per_view.append({"view": name, "n_points": int(len(keys)), "rms_px": None})
            continue
        try:
            r = view_rms(camera, keys, px, board)
        except ValueError:
            r = None
        per_view.append({"view": name, "n_points": int(len(keys)), "rms_px": r})
        pts.append(np.asarray(px, float).reshape(-1, 2))
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    cov = coverage(allp, camera.image_size)
    cov["points"] = np.round(_thin(allp, max_points), 1).tolist()
    return {"per_view": per_view, "coverage": cov}
