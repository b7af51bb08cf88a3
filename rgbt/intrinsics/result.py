"""What ``calibrate_camera`` returns: per-view reports, rejected corners, coverage, the result, its text.

``format_report`` (the full text, per-view table included) and ``format_brief`` (one line) live here, beside the
result they format (``CameraCalibrationResult.summary`` calls ``format_report``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.calibration import CameraModel
from rgbt.intrinsics.quality import Verdict, format_quality

__all__ = ["CameraCalibrationResult", "Coverage", "RejectedCorner", "ViewReport", "format_brief", "format_report"]


@dataclass
class ViewReport:
    """What happened to one input view.

    ``status`` is ``"used"``, ``"skipped"`` (never usable: unreadable, too few points, degenerate) or
    ``"rejected"`` (an outlier found during calibration). ``rms_px`` is the view's reprojection RMS
    under the final model (for rejected views: with the intrinsics fixed and the board pose refitted,
    where that is possible).
    """

    index: int
    path: str | None
    n_points: int
    status: str
    reason: str = ""
    rms_px: float | None = None
    n_corners_rejected: int = 0

    @property
    def label(self) -> str:
        return Path(self.path).name if self.path else f"view {self.index}"


@dataclass
class RejectedCorner:
    """A single keypoint dropped from a used view (large residual, or detected twice)."""

    view_index: int
    path: str | None
    key: int
    residual_px: float | None
    reason: str


@dataclass
class Coverage:
    """How much of the frame the used points covered.

    ``cells``: (rows, cols) bool grid over the image, True where at least one point fell.
    ``corners_reached``: for each frame corner ("top-left", ...), whether points reached its grid cell.
    ``max_radius_fraction``: largest distance of a point from the image centre / half the diagonal.
    """

    grid: tuple[int, int]  # (cols, rows)
    cells: np.ndarray
    corners_reached: dict[str, bool]
    max_radius_fraction: float

    @property
    def fraction(self) -> float:
        return float(self.cells.mean()) if self.cells.size else 0.0

    @property
    def missing_corners(self) -> list[str]:
        return [k for k, v in self.corners_reached.items() if not v]

    def to_dict(self) -> dict[str, Any]:
        return {
            "grid": list(self.grid),
            "fraction": round(self.fraction, 4),
            "corners_reached": dict(self.corners_reached),
            "max_radius_fraction": round(self.max_radius_fraction, 4),
            "cells": self.cells.astype(int).tolist(),
        }


@dataclass
class CameraCalibrationResult:
    """Everything ``calibrate_camera`` found; ``camera`` is what goes into the calibration file.

    Per used view (same order): ``view_paths``, ``view_indices`` (into the input list),
    ``per_view_rms_px``, ``board_poses`` ((R, t): board frame -> camera frame, metres),
    ``keys`` and ``residuals_px`` (observed - projected, (M, 2)).
    ``std`` holds one standard deviation per estimated parameter: ``fx``, ``fy``, ``cx``, ``cy``
    (pixels) and ``dist_coeffs`` (array, same order as ``camera.dist_coeffs``); ``std_method`` says
    how they were computed. ``verdict``: the quality verdict (``good`` / ``poor`` / ``failed``, reasons and
    evidence; also in ``camera.extra["quality"]``), None when the check was turned off.
    """

    camera: CameraModel
    name: str
    views: list[ViewReport]
    view_paths: list[str | None]
    view_indices: list[int]
    per_view_rms_px: np.ndarray
    board_poses: list[tuple[np.ndarray, np.ndarray]]
    keys: list[np.ndarray]
    residuals_px: list[np.ndarray]
    rejected_corners: list[RejectedCorner]
    std: dict[str, Any]
    std_method: str
    coverage: Coverage
    warnings: list[str] = field(default_factory=list)
    verdict: Verdict | None = None

    @property
    def rms_px(self) -> float:
        return float(self.camera.rms_px or 0.0)

    @property
    def rejected_views(self) -> list[ViewReport]:
        """Views not used, skipped or rejected, each with its reason."""
        return [v for v in self.views if v.status != "used"]

    def summary(self) -> str:
        return format_report(self)


def format_report(result: CameraCalibrationResult, max_views: int | None = None) -> str:
    """Plain-text report: per-view errors, rejected views and corners, parameters with sigmas, warnings."""
    cam = result.camera
    lines = [f"{result.name}: {cam.model}, {cam.width}x{cam.height}, {cam.views_used} views, "
             f"{cam.extra.get('points_used', 0)} points, RMS {cam.rms_px:.3f} px"]
    lines.append("  view                              points  rms px  status")
    shown = result.views if max_views is None else result.views[:max_views]
    for r in shown:
        rms = f"{r.rms_px:6.3f}" if r.rms_px is not None else "     -"
        extra = f" (-{r.n_corners_rejected} corners)" if r.n_corners_rejected else ""
        status = r.status + extra + (f": {r.reason}" if r.reason else "")
        lines.append(f"  {r.label[:32]:<32}  {r.n_points:6d}  {rms}  {status}")
    if max_views is not None and len(result.views) > max_views:
        lines.append(f"  ... {len(result.views) - max_views} more views")
    if result.rejected_corners:
        n = len(result.rejected_corners)
        lines.append(f"  {n} single corner{'s' if n != 1 else ''} rejected:")
        for c in result.rejected_corners[:10]:
            where = Path(c.path).name if c.path else f"view {c.view_index}"
            lines.append(f"    {where} key {c.key}: {c.reason}")
        if n > 10:
            lines.append(f"    ... {n - 10} more")
    K, s = cam.K, result.std
    lines.append(f"  fx {K[0, 0]:.3f} ± {s['fx']:.3f}   fy {K[1, 1]:.3f} ± {s['fy']:.3f}   "
                 f"cx {K[0, 2]:.3f} ± {s['cx']:.3f}   cy {K[1, 2]:.3f} ± {s['cy']:.3f}  (px, one sigma)")
    pairs = zip(cam.dist_coeffs, s["dist_coeffs"], strict=True)
    lines.append("  dist " + "  ".join(f"{d:+.5f}±{e:.5f}" for d, e in pairs))
    cov = result.coverage
    reached = ", ".join(k for k, v in cov.corners_reached.items() if v) or "none"
    lines.append(f"  coverage: {cov.fraction:.0%} of a {cov.grid[0]}x{cov.grid[1]} grid; frame corners reached: "
                 f"{reached}")
    for w in result.warnings:
        lines.append(f"  warning: {w}")
    if result.verdict is not None:
        lines += ["  " + line for line in format_quality(result.verdict.to_dict())]
    return "\n".join(lines)


def format_brief(result: CameraCalibrationResult) -> str:
    """One line: model, size, views and points used, RMS, focal lengths (± one sigma), coverage, the quality
    verdict (with its first reason when not good); then one ``warning:`` line per warning, if any. What
    ``rgbt calibrate`` and ``rgbt calibrate-camera`` print without ``--verbose`` (``format_report`` with it)."""
    cam, s = result.camera, result.std
    K = cam.K
    n_bad = len(result.rejected_views)
    parts = [f"{result.name}: {cam.model}, {cam.width}x{cam.height}, {cam.views_used} views"
             + (f" ({n_bad} not used)" if n_bad else ""),
             f"{cam.extra.get('points_used', 0)} points", f"RMS {cam.rms_px:.3f} px",
             f"fx {K[0, 0]:.1f} ± {s['fx']:.2f}, fy {K[1, 1]:.1f} ± {s['fy']:.2f}",
             f"coverage {result.coverage.fraction:.0%}"]
    v = result.verdict
    if v is not None:
        parts.append(f"quality: {v.status}" + (f" ({v.reasons[0]})" if v.status != "good" and v.reasons else ""))
    lines = [", ".join(parts)]
    lines += [f"  warning: {w}" for w in result.warnings]
    return "\n".join(lines)
