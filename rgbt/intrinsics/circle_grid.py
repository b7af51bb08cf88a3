"""Circle-grid calibration with unbiased centres: ``calibrate_circle_grid``.

1. ``calibrate_camera`` on the detected area centroids (biased: the centroid of an imaged circle is not
   the image of its centre).
2. Rounds (two by default) of: correct every centroid with the current lens model and board pose
   (``rgbt.intrinsics.conics``; each view's pose first refitted so that its projected circles' centroids
   meet the measured ones, from the calibration's pose and both planar-PnP poses, since a weakly
   foreshortened board has two poses that place the centres alike and only the centroid shifts tell
   them apart); ``calibrate_camera`` on the corrected points (outlier views and corners are judged
   there, as for any board, and a view rejected in one round can return in the next); then the joint
   fit (``rgbt.intrinsics.conic_fit``) on the views and points it kept: lens model and poses such that
   every predicted centroid meets the measured one. The correction alone depends on the model beyond
   the outermost centres (the circles' boundaries reach further), where the points leave it free; the
   joint fit is what pins it there.

The circle radius comes from the board file (``circle_diameter_m``) or, where it has none, from the
images (the imaged areas the detector measured against the areas the model predicts).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.detect.result import Detections
from rgbt.errors import IntrinsicsError
from rgbt.intrinsics.api import calibrate_camera
from rgbt.intrinsics.conic_fit import ConicView, fit_conic_calibration
from rgbt.intrinsics.conics import board_circle_radius, circle_centre_corrections, projected_centroids
from rgbt.intrinsics.result import CameraCalibrationResult
from rgbt.intrinsics.views import _as_points

__all__ = ["calibrate_circle_grid", "unbiased_detections"]


def _item_points(item: Any) -> tuple[np.ndarray, np.ndarray, str | None] | None:
    """(keys, uv, path) of an item, None for anything without points (a read error, a message)."""
    if isinstance(item, (BaseException, str)) or item is None:
        return None
    keys, uv, path, _size, _reason = _as_points(item, False)
    return np.asarray(keys, np.int64).reshape(-1), np.asarray(uv, np.float64).reshape(-1, 2), path


def _with_points(item: Any, uv: np.ndarray) -> Any:
    """``item`` with its points replaced (a Detections stays a Detections; tuples become dicts)."""
    if isinstance(item, Detections):
        return replace(item, centres=uv.copy(), info={**item.info, "centre": "unbiased (lens model)"})
    if isinstance(item, dict):
        return {**item, "uv": uv.copy()}
    pts = _item_points(item)
    assert pts is not None
    return {"keys": pts[0], "uv": uv.copy(), "path": pts[2]}


# ------------------------------------------------------------------------------------------- poses
def _pnp_starts(camera: CameraModel, X: np.ndarray, uv: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Both poses a planar target allows from its points (IPPE on undistorted points)."""
    try:
        n, rvecs, tvecs, _err = cv2.solvePnPGeneric(X, camera.undistort_points(uv, to_normalized=True), np.eye(3),
                                                    None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    return [(np.asarray(r, np.float64).reshape(3), np.asarray(t, np.float64).reshape(3))
            for r, t in zip(rvecs[:n], tvecs[:n], strict=True)]


def _refine_pose(camera: CameraModel, board: Board, keys: np.ndarray, uv: np.ndarray, r: float,
                 rvec: np.ndarray, tvec: np.ndarray, iterations: int = 6) -> tuple[np.ndarray, np.ndarray, float]:
    """The pose whose projected circles' area centroids meet the measured ones (fixed point of: correct the
    centroids with this pose, refit the pose to the corrected points); (rvec, tvec, RMS px)."""
    X = board.keypoint_positions(keys)
    rv, tv = rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy()
    for _ in range(iterations):
        centre, cen, _a, _ = projected_centroids(board, keys, camera, rv, tv, r)
        target = uv + centre - cen
        if camera.model == "fisheye":
            norm = camera.undistort_points(target, to_normalized=True)
            rv, tv = cv2.solvePnPRefineLM(X, norm, np.eye(3), None, rv, tv)
        else:
            rv, tv = cv2.solvePnPRefineLM(X, target, camera.K, camera.dist_coeffs, rv, tv)
    _c, cen, _a, _ = projected_centroids(board, keys, camera, rv, tv, r)
    return rv.reshape(3), tv.reshape(3), float(np.sqrt(np.mean(np.sum((uv - cen) ** 2, axis=1))))


def _best_pose(camera: CameraModel, board: Board, keys: np.ndarray, uv: np.ndarray, r: float,
               start: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(rvec, tvec) that best explains a view's measured centroids, or None."""
    if len(keys) < 4:
        return None
    starts = _pnp_starts(camera, board.keypoint_positions(keys), uv)
    if start is not None:
        starts.insert(0, (cv2.Rodrigues(np.asarray(start[0], np.float64))[0].reshape(3),
                          np.asarray(start[1], np.float64).reshape(3)))
    best = None
    for rv, tv in starts:
        try:
            cand = _refine_pose(camera, board, keys, uv, r, rv, tv)
        except cv2.error:
            continue
        if math.isfinite(cand[2]) and (best is None or cand[2] < best[2]):
            best = cand
    return None if best is None else (best[0], best[1])


def _poses(result: CameraCalibrationResult) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    return {int(i): (np.asarray(R), np.asarray(t).reshape(3))
            for i, (R, t) in zip(result.view_indices, result.board_poses, strict=True)}


def _radius(board: Board, radius_m: float | None) -> float:
    r = radius_m if radius_m is not None else board_circle_radius(board)
    if r is None:
        raise IntrinsicsError("the circles' radius is unknown: give circle_diameter_m in the board file or radius_m")
    return float(r)


def unbiased_detections(detections: Sequence[Any], result: CameraCalibrationResult, board: Board,
                        radius_m: float | None = None) -> list[Any]:
    """The items with each circle's measured area centroid corrected to the image of its centre.

    Args:
        detections: the items ``result`` was calibrated from, same order (``Detections``, tuples, dicts or
            read errors, as ``calibrate_camera`` takes them), with *measured* (uncorrected) centroids.
        result: a calibration of those items: its camera is used, and its board poses as starting points
            (each view's pose is refitted to its centroids; views it did not use get one too).
        radius_m: the circles' radius (default: the board file's ``circle_diameter_m`` / 2).

    Returns:
        the items, in order, with corrected points (read errors and views without a pose unchanged).

    Raises:
        IntrinsicsError: the radius is unknown.
    """
    r = _radius(board, radius_m)
    poses = _poses(result)
    out = []
    for i, item in enumerate(detections):
        pts = _item_points(item)
        if pts is None or len(pts[0]) == 0:
            out.append(item)
            continue
        keys, uv, _ = pts
        known = (keys >= 0) & (keys < board.rows * board.cols)
        pose = _best_pose(result.camera, board, keys[known], uv[known], r, poses.get(i))
        if pose is None:
            out.append(item)
            continue
        fix = np.zeros_like(uv)
        fix[known] = circle_centre_corrections(board, keys[known], result.camera, cv2.Rodrigues(pose[0])[0],
                                               pose[1], r)
        out.append(_with_points(item, uv + fix))
    return out


def _estimated_radius(items: Sequence[Any], result: CameraCalibrationResult, board: Board) -> float | None:
    """Circle radius (metres) from the imaged areas the detector measured (``info["circle_area_px"]``)."""
    probe = 0.25 * board.spacing_m
    ratios = []
    for i, (R, t) in _poses(result).items():
        item = items[i] if i < len(items) else None
        areas = item.info.get("circle_area_px") if isinstance(item, Detections) else None
        if not areas or len(areas) != len(item.ids):
            continue
        rvec = cv2.Rodrigues(R)[0]
        _c, _cen, a_pred, _ = projected_centroids(board, item.ids, result.camera, rvec, t, probe)
        a_meas = np.array([np.nan if a is None else a for a in areas], np.float64)
        ok = np.isfinite(a_meas) & (a_pred > 0)
        ratios.extend(np.sqrt(a_meas[ok] / a_pred[ok]).tolist())
    if len(ratios) < 4:
        return None
    return float(np.median(ratios)) * probe


# --------------------------------------------------------------------------------------- the loop
def _joint(items: Sequence[Any], res: CameraCalibrationResult, board: Board, r: float) -> CameraCalibrationResult:
    """The joint fit over the views and points ``res`` used, from its camera and poses, as a result."""
    views = []
    for i, keys, (R, t) in zip(res.view_indices, res.keys, res.board_poses, strict=True):
        k_all, uv_all, _ = _item_points(items[i])  # type: ignore[misc]
        pos = {int(k): j for j, k in enumerate(k_all)}
        sel = np.array([pos[int(k)] for k in keys])
        views.append(ConicView(np.asarray(keys), uv_all[sel], cv2.Rodrigues(np.asarray(R))[0].reshape(3),
                               np.asarray(t).reshape(3)))
    fit = fit_conic_calibration(board, views, res.camera, r)
    per_view = np.array([float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) for e in fit.residuals])
    extra = dict(res.camera.extra)
    extra.update(per_view_rms_px=[round(float(x), 5) for x in per_view], std_fx=fit.std["fx"],
                 std_fy=fit.std["fy"], std_cx=fit.std["cx"], std_cy=fit.std["cy"],
                 std_dist_coeffs=np.asarray(fit.std["dist_coeffs"]).tolist(),
                 std_method="joint fit on circle centroids (Jacobian)")
    camera = CameraModel(res.camera.image_size, fit.camera.K, fit.camera.dist_coeffs, model=res.camera.model,
                         rms_px=fit.rms_px, views_used=res.camera.views_used, extra=extra)
    reports = [replace(v) for v in res.views]
    by_index = {v.index: v for v in reports}
    for i, x in zip(res.view_indices, per_view, strict=True):
        by_index[i].rms_px = float(x)
    poses = [(cv2.Rodrigues(rv)[0], tv.copy()) for rv, tv in zip(fit.rvecs, fit.tvecs, strict=True)]
    return replace(res, camera=camera, views=reports, per_view_rms_px=per_view, board_poses=poses,
                   residuals_px=fit.residuals, std=fit.std, std_method=extra["std_method"])


def calibrate_circle_grid(detections: Sequence[Any], board: Board, model: str = "pinhole-radtan",
                          image_size: tuple[int, int] | None = None, *, rounds: int = 2, joint: bool = True,
                          radius_m: float | None = None, **kwargs: Any) -> CameraCalibrationResult:
    """``calibrate_camera`` with unbiased circle centres (for other board types: ``calibrate_camera`` itself).

    Args:
        detections, board, model, image_size, kwargs: as for ``calibrate_camera``; the detections hold the
            circles' measured area centroids (``rgbt.detect`` gives them).
        rounds: rounds after the first calibration, each: correct the centroids with the current model and
            ``calibrate_camera`` on them (outlier views and corners are judged there, on corrected points,
            so a view rejected in one round can come back in the next), then the joint fit. 0 with
            ``joint=False``: plain centroids, the biased estimate.
        joint: the joint fit on the centroids (``rgbt.intrinsics.conic_fit``) in each round.
        radius_m: the circles' radius; default the board file's ``circle_diameter_m`` / 2, else estimated
            from the imaged circle areas.

    Returns:
        a ``CameraCalibrationResult``; ``camera.extra["circle_centres"]`` says how (radius and its source,
        mean and largest correction, fx and RMS per step). Its residuals are measured minus predicted
        centroids. ``unbiased_detections(detections, result, board)`` gives the corrected points. The
        detections' labels are used as they are: any of a symmetric board's labellings is a valid view for
        one camera; ``rgbt.detect.points.labels.consistent_labels`` makes them one for a whole set.
    """
    if board.type != "circles":
        return calibrate_camera(detections, board, model, image_size, **kwargs)
    items = list(detections)
    res = calibrate_camera(items, board, model, image_size, **kwargs)
    if rounds <= 0 and not joint:
        return res
    source = "given" if radius_m is not None else "board file"
    r = radius_m if radius_m is not None else board_circle_radius(board)
    est = _estimated_radius(items, res, board)
    if r is None:
        r, source = est, "estimated from the imaged circle areas"
    if r is None:
        raise IntrinsicsError("the circles' radius is unknown and could not be measured: give circle_diameter_m "
                              "in the board file")
    history = [{"step": "centroids", "fx": round(float(res.camera.K[0, 0]), 4), "rms_px": round(res.rms_px, 5)}]
    for k in range(rounds):
        res = calibrate_camera(unbiased_detections(items, res, board, r), board, model, image_size, **kwargs)
        history.append({"step": f"corrected {k + 1}", "fx": round(float(res.camera.K[0, 0]), 4),
                        "rms_px": round(res.rms_px, 5), "views": int(res.camera.views_used or 0)})
        if joint:
            res = _joint_or_keep(items, res, board, r, history, f"joint {k + 1}")
    if joint and rounds <= 0:
        res = _joint_or_keep(items, res, board, r, history, "joint")
    shift = _shifts(items, unbiased_detections(items, res, board, r))
    res.camera.extra["circle_centres"] = {
        "method": "area centroids, lens model fitted to the projected circle boundaries (unbiased conic)",
        "radius_m": round(float(r), 6), "radius_source": source,
        "radius_estimated_m": None if est is None else round(est, 6),
        "mean_correction_px": round(float(shift.mean()), 4) if len(shift) else 0.0,
        "max_correction_px": round(float(shift.max()), 4) if len(shift) else 0.0,
        "history": history,
    }
    return res


def _joint_or_keep(items: Sequence[Any], res: CameraCalibrationResult, board: Board, r: float,
                   history: list[dict[str, Any]], step: str) -> CameraCalibrationResult:
    """The joint fit from ``res``; where it fails, ``res`` itself (the failure noted in ``history``)."""
    try:
        out = _joint(items, res, board, r)
    except (cv2.error, np.linalg.LinAlgError, ValueError) as e:
        history.append({"step": step, "failed": f"{type(e).__name__}: {e}"[:200]})
        return res
    history.append({"step": step, "fx": round(float(out.camera.K[0, 0]), 4), "rms_px": round(out.rms_px, 5)})
    return out


def _shifts(items: Sequence[Any], corrected: Sequence[Any]) -> np.ndarray:
    out = []
    for a, b in zip(items, corrected, strict=True):
        pa, pb = _item_points(a), _item_points(b)
        if pa is not None and pb is not None and len(pa[0]):
            out.append(np.linalg.norm(pb[1] - pa[1], axis=1))
    return np.concatenate(out) if out else np.zeros(0)
