"""``calibrate_camera``: one camera from many views of a board (views -> fit with rejection -> report)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import CameraModel
from rgbt.errors import IntrinsicsError, TooFewViewsError
from rgbt.intrinsics.coverage import image_coverage
from rgbt.intrinsics.fit import MODELS, _Fit
from rgbt.intrinsics.mismatch import find_board_mismatch
from rgbt.intrinsics.rejection import _calibrate_with_rejection, _report_pos, _rms_with_pose_refit
from rgbt.intrinsics.report import _too_few_message, _warnings
from rgbt.intrinsics.result import CameraCalibrationResult, RejectedCorner, ViewReport
from rgbt.intrinsics.uncertainty import _fit_std
from rgbt.intrinsics.verdict import judge_camera
from rgbt.intrinsics.views import _default_name, _gather_views, _UnreadableImage, _View
from rgbt.utils.residuals import rms as _rms

__all__ = ["calibrate_camera"]


def calibrate_camera(
    detections: Sequence[Any],
    board: Any,
    model: str = "pinhole-radtan",
    image_size: tuple[int, int] | None = None,
    *,
    failures: Sequence[tuple[str, str]] = (),
    name: str | None = None,
    include_centres: bool = False,
    min_points: int = 8,
    min_views: int = 4,
    focal_guess_px: float | None = None,
    view_mad_k: float = 5.0,
    view_floor_ratio: float = 2.0,
    view_floor_px: float = 0.3,
    corner_k: float = 5.0,
    corner_floor_px: float = 0.5,
    max_corner_outlier_fraction: float = 0.2,
    coverage_grid: tuple[int, int] = (8, 6),
    low_views: int = 10,
    reject_outliers: bool = True,
    quality_check: bool = True,
    cv_folds: int = 5,
) -> CameraCalibrationResult:
    """Calibrate one camera from many views of ``board``.

    Args:
        detections: one item per image: ``rgbt.detect.Detections`` (or anything with
            ``.keypoints(include_centres)``, ``.path``, ``.image_size``), an exception from
            ``detect_files`` for an unreadable image (reported, skipped), or a plain
            ``(keys (M,), uv (M, 2)[, path])`` tuple / ``{"keys", "uv", "path"}`` dict.
        board: the ``rgbt.board.Board``; ``board.keypoint_positions(keys)`` gives the 3D points.
        model: ``"pinhole-radtan"`` (k1 k2 p1 p2 k3), ``"pinhole-rational"`` (8 coefficients) or
            ``"fisheye"`` (Kannala-Brandt k1..k4).
        image_size: (width, height); required for plain arrays, checked against detections.
        failures: ``(path, message)`` of images that could not be read, as ``rgbt.detect.detect_files``
            returns them (``dets, bad = detect_files(...)``): reported as skipped views.
        name: names the camera/folder in messages (default: the images' folder or "camera").
        include_centres: also use tag centres (they are not independent of the corners; off by default).
        min_points: views with fewer points are skipped.
        min_views: fewer usable views raise ``TooFewViewsError``; outlier rejection never goes below it.
        focal_guess_px: an optional focal length (pixels) added to the initialisation's starting points.
        view_mad_k, view_floor_ratio, view_floor_px: a view is an outlier when its RMS (over its inlier
            corners) exceeds ``max(median + k·1.4826·MAD, ratio·median, median + floor_px)``, or when
            more than ``max_corner_outlier_fraction`` of its corners are outliers.
        corner_k, corner_floor_px: a corner is an outlier when its residual exceeds
            ``max(corner_k · median residual, corner_floor_px)``.
        coverage_grid: (cols, rows) of the coverage grid.
        low_views: fewer used views than this gives a warning.
        reject_outliers: set False to keep every usable view and corner.
        quality_check: judge the result (``rgbt.intrinsics.verdict.judge_camera``): ``result.verdict`` and
            ``camera.extra["quality"]`` say ``good`` / ``poor`` / ``failed``, why, and the evidence. It only
            adds: no number of the calibration changes. Nothing is refused here; the commands refuse a
            failed verdict (``CalibrationQualityError`` via ``check_calibration_quality`` for files).
        cv_folds: folds of the verdict's cross-validation over views.

    Returns:
        ``CameraCalibrationResult``; its ``camera`` (a ``CameraModel``) carries ``rms_px``,
        ``views_used`` and, in ``extra``, per-view RMS, standard deviations, coverage and warnings.

    Raises:
        TooFewViewsError: fewer than ``min_views`` usable views; says why the others were not usable.
        IntrinsicsError: images of different sizes, an unknown model, or no image size.

    Example::

        board = load_board("configs/paper_metal_vinyl_board.yaml")
        dets, bad = detect_files(["flight/board/thermal"], board, camera="thermal")
        res = calibrate_camera(dets, board, failures=bad, model="pinhole-radtan")
        print(res.summary())                 # per-view RMS, rejections, sigmas, coverage, warnings
        save_camera(res.camera, "thermal.json")
    """
    if model not in MODELS:
        raise IntrinsicsError(f"unknown camera model {model!r}; expected one of {', '.join(MODELS)}")
    items = list(detections) + [_UnreadableImage(str(p), str(msg)) for p, msg in failures]
    views, reports, dropped, size = _gather_views(items, board, include_centres, min_points, image_size)
    name = name or _default_name(items)
    if size is None:
        raise IntrinsicsError(f"{name}: image_size is needed when the views are plain (keys, uv) arrays")
    if len(views) < min_views:
        raise TooFewViewsError(_too_few_message(name, reports, len(items), min_views) + _likely_cause(items, board))

    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # OpenCV's parallel sums make repeated fits differ in the last bits
    rejected: list[_View] = []
    try:
        views, fit, residuals = _calibrate_with_rejection(
            views, reports, dropped, size, model, focal_guess_px, min_views, name, items,
            dict(view_mad_k=view_mad_k, view_floor_ratio=view_floor_ratio, view_floor_px=view_floor_px,
                 corner_k=corner_k, corner_floor_px=corner_floor_px,
                 max_corner_outlier_fraction=max_corner_outlier_fraction, min_points=min_points),
            reject_outliers, rejected)
    except TooFewViewsError as e:  # outliers everywhere: name a wrong board file when the detections show one
        raise TooFewViewsError(str(e) + _likely_cause(items, board)) from None
    finally:
        cv2.setNumThreads(n_threads)
    for v in rejected:  # how far off the rejected views are under the final model
        reports[_report_pos(reports, v.index)].rms_px = _rms_with_pose_refit(model, v, fit.K, fit.D, size)

    std, std_method = _fit_std(model, views, fit)
    result = _result(name, model, size, items, views, reports, dropped, fit, residuals, std, std_method,
                     coverage_grid, low_views)
    if quality_check:
        cv2.setNumThreads(1)
        try:
            result.verdict = judge_camera(model, size, board, items, views, reports, fit, residuals, result.rms_px,
                                          std, result.coverage, cv_folds)
        finally:
            cv2.setNumThreads(n_threads)
        result.camera.extra["quality"] = result.verdict.to_dict()
    return result


def _likely_cause(items: list[Any], board: Any) -> str:
    """``"; most likely cause: ..."`` when the detections contradict the board file, else ``""``."""
    m = find_board_mismatch(items, board)
    return f"; most likely cause: {m.message}" if m is not None and m.severity == "failed" else ""


def _result(name: str, model: str, size: tuple[int, int], items: list[Any], views: list[_View],
            reports: list[ViewReport], dropped: list[RejectedCorner], fit: _Fit, residuals: list[np.ndarray],
            std: dict[str, Any], std_method: str, coverage_grid: tuple[int, int],
            low_views: int) -> CameraCalibrationResult:
    """The camera (with per-view RMS, sigmas, coverage and warnings in ``extra``) and the full result."""
    per_view = np.array([_rms(r) for r in residuals])
    for v, r in zip(views, per_view, strict=True):
        reports[_report_pos(reports, v.index)].rms_px = float(r)
    coverage = image_coverage([v.uv for v in views], size, coverage_grid)
    rms_total = float(np.sqrt(np.mean(np.concatenate([np.sum(r ** 2, axis=1) for r in residuals]))))

    warnings = _warnings(coverage, len(views), len(items), reports, std, fit.K, low_views, coverage_grid)
    camera = CameraModel(
        image_size=size, camera_matrix=fit.K, dist_coeffs=fit.D, model=model, rms_px=rms_total,
        views_used=len(views),
        extra={
            "per_view_rms_px": [round(float(x), 5) for x in per_view],
            "view_paths": [v.path for v in views],
            "std_fx": std["fx"], "std_fy": std["fy"], "std_cx": std["cx"], "std_cy": std["cy"],
            "std_dist_coeffs": std["dist_coeffs"].tolist(),
            "std_method": std_method,
            "coverage": coverage.to_dict(),
            "points_used": int(sum(len(v.keys) for v in views)),
            "rejected_views": [{"path": r.path, "index": r.index, "status": r.status, "reason": r.reason}
                               for r in reports if r.status != "used"],
            "rejected_corners": len(dropped),
            "warnings": list(warnings),
        },
    )
    poses = [(cv2.Rodrigues(r)[0], t.copy()) for r, t in zip(fit.rvecs, fit.tvecs, strict=True)]
    return CameraCalibrationResult(
        camera=camera, name=name, views=reports, view_paths=[v.path for v in views],
        view_indices=[v.index for v in views], per_view_rms_px=per_view, board_poses=poses,
        keys=[v.keys.copy() for v in views], residuals_px=residuals, rejected_corners=dropped,
        std=std, std_method=std_method, coverage=coverage, warnings=warnings,
    )
