"""Unbiased circle centres: the area centroid of an imaged circle corrected to the image of its centre.

A circle grid detector measures each circle's *area centroid* (``rgbt.detect.points.circles``). Under
perspective the centroid of a projected circle is not the projection of its centre, and lens distortion
makes the difference larger (Song et al., CVPR 2024, "Unbiased Estimator for Distorted Conics in Camera
Calibration"); calibrating on centroids biases the focal length. Here the board's true circle boundary
(points on the 3-D circle of radius r around each centre) is projected through the current lens model and
board pose, and the correction

    c = projection of the centre - area centroid of the projected boundary (a polygon of many points)

is added to the measured centroid. :func:`calibrate_circle_grid` calibrates on the centroids, corrects
them with that model, and calibrates again (a few rounds: the correction depends only weakly on the
parameters, so it converges in two or three).

The circle radius comes from the board file (``circle_diameter_m``, the key ``rgbt.board`` renders
with) or, where the file has none, from the images: the imaged areas the detector measured against the
areas the model predicts.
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
from rgbt.intrinsics.fit import _project
from rgbt.intrinsics.result import CameraCalibrationResult
from rgbt.intrinsics.views import _as_points

__all__ = ["board_circle_radius", "calibrate_circle_grid", "circle_centre_corrections", "unbiased_detections"]

_N_BOUNDARY = 256


def board_circle_radius(board: Board) -> float | None:
    """The circles' radius (metres) from the board file (``circle_diameter_m``), or None where it has none."""
    d = board.extra.get("circle_diameter_m") if board.extra else None
    if d is None:
        return None
    try:
        r = float(d) / 2
    except (TypeError, ValueError):
        raise IntrinsicsError(f"circle_diameter_m must be a number, got {d!r}") from None
    if not 0 < r < board.spacing_m:
        raise IntrinsicsError(f"circle_diameter_m {2 * r:g} does not fit circles {board.spacing_m:g} m apart")
    return r


def _polygon_centroid_area(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area centroids (M, 2) and areas (M,) of closed polygons (M, K, 2) (shoelace)."""
    x, y = p[..., 0], p[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    a = cross.sum(axis=1) / 2
    cx = ((x + xn) * cross).sum(axis=1) / (6 * a)
    cy = ((y + yn) * cross).sum(axis=1) / (6 * a)
    return np.stack([cx, cy], axis=1), np.abs(a)


def _projected_circles(board: Board, keys: np.ndarray, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                       radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projected centres (M, 2), area centroids (M, 2) and areas (M,) px² of the projected circles."""
    keys = np.asarray(keys, np.int64).reshape(-1)
    X0 = board.keypoint_positions(keys)
    th = np.linspace(0.0, 2 * math.pi, _N_BOUNDARY, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1) * radius_m
    pts = (X0[:, None, :] + ring[None]).reshape(-1, 3)
    rvec = cv2.Rodrigues(np.asarray(R, np.float64))[0].reshape(3)
    tvec = np.asarray(t, np.float64).reshape(3)
    model, K, D = camera.model, camera.K, camera.dist_coeffs
    centre = _project(model, X0, rvec, tvec, K, D)
    boundary = _project(model, pts, rvec, tvec, K, D).reshape(len(keys), _N_BOUNDARY, 2)
    cen, area = _polygon_centroid_area(boundary)
    return centre, cen, area


def circle_centre_corrections(board: Board, keys: np.ndarray, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                              radius_m: float | None = None) -> np.ndarray:
    """Per-circle correction (M, 2) px: projected centre minus area centroid of the projected circle.

    Args:
        board: a circles board; keys (M,) its circle keys.
        camera: the lens model; ``R`` (3, 3), ``t`` (3,): board -> camera pose (metres).
        radius_m: the circles' radius (default: the board file's ``circle_diameter_m`` / 2).

    Add it to a measured area centroid to get the image of the circle's centre.
    """
    r = radius_m if radius_m is not None else board_circle_radius(board)
    if r is None:
        raise IntrinsicsError("the circles' radius is unknown: give circle_diameter_m in the board file or radius_m")
    centre, cen, _ = _projected_circles(board, keys, camera, R, t, float(r))
    return centre - cen


# ------------------------------------------------------------------------------------------ views
def _item_points(item: Any) -> tuple[np.ndarray, np.ndarray, str | None] | None:
    if isinstance(item, BaseException):
        return None
    keys, uv, path, _size, _reason = _as_points(item, False)
    return np.asarray(keys, np.int64).reshape(-1), np.asarray(uv, np.float64).reshape(-1, 2), path


def _with_points(item: Any, uv: np.ndarray) -> Any:
    """``item`` with its points replaced (a Detections stays a Detections; tuples become dicts)."""
    if isinstance(item, Detections):
        return replace(item, centres=uv.copy(), info={**item.info, "centre": "unbiased (lens model)"})
    if isinstance(item, dict):
        return {**item, "uv": uv.copy()}
    keys, _uv, path = _item_points(item)  # type: ignore[misc]
    return {"keys": keys, "uv": uv.copy(), "path": path}


def _pose(camera: CameraModel, board: Board, keys: np.ndarray, uv: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray] | None:
    """Board pose of a view the calibration did not use, with the intrinsics held."""
    if len(keys) < 4:
        return None
    X = board.keypoint_positions(keys)
    if camera.model == "fisheye":
        und = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.dist_coeffs)
        ok, rvec, tvec = cv2.solvePnP(X, und.reshape(-1, 2), np.eye(3), None)
    else:
        ok, rvec, tvec = cv2.solvePnP(X, uv, camera.K, camera.dist_coeffs)
    if not ok:
        return None
    return cv2.Rodrigues(rvec)[0], tvec.reshape(3)


def _poses(result: CameraCalibrationResult, items: Sequence[Any]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    return {int(i): (np.asarray(R), np.asarray(t).reshape(3))
            for i, (R, t) in zip(result.view_indices, result.board_poses, strict=True) if i < len(items)}


def unbiased_detections(detections: Sequence[Any], result: CameraCalibrationResult, board: Board,
                        radius_m: float | None = None, measured: Sequence[Any] | None = None) -> list[Any]:
    """Detections with each circle's area centroid corrected to the image of its centre.

    Args:
        detections: the items ``result`` was calibrated from (same order; ``Detections``, tuples, dicts or
            read errors, as ``calibrate_camera`` takes them).
        result: a calibration of those items (its camera and board poses are used; views it did not use
            get a pose with its intrinsics held).
        radius_m: the circles' radius (default: the board file's).
        measured: the uncorrected items, when ``detections`` are corrected ones (the correction is always
            added to the measured centroids).

    Returns:
        the items, in order, with corrected points (read errors and views without a pose unchanged).
    """
    r = radius_m if radius_m is not None else board_circle_radius(board)
    if r is None:
        raise IntrinsicsError("the circles' radius is unknown: give circle_diameter_m in the board file or radius_m")
    base = list(measured) if measured is not None else list(detections)
    poses = _poses(result, base)
    out = []
    for i, item in enumerate(base):
        pts = _item_points(item)
        if pts is None or len(pts[0]) == 0:
            out.append(item)
            continue
        keys, uv, _ = pts
        pose = poses.get(i) or _pose(result.camera, board, keys, uv)
        if pose is None:
            out.append(item)
            continue
        fix = np.zeros_like(uv)
        known = (keys >= 0) & (keys < board.rows * board.cols)
        fix[known] = circle_centre_corrections(board, keys[known], result.camera, *pose, r)
        out.append(_with_points(item, uv + fix))
    return out


def _estimated_radius(items: Sequence[Any], result: CameraCalibrationResult, board: Board) -> float | None:
    """Circle radius (metres) from the imaged areas the detector measured (``info["circle_area_px"]``)."""
    probe = 0.25 * board.spacing_m
    poses = _poses(result, items)
    ratios = []
    for i, item in enumerate(items):
        areas = getattr(item, "info", {}).get("circle_area_px") if isinstance(item, Detections) else None
        if i not in poses or not areas or len(areas) != len(item.ids):
            continue
        _c, _cen, a_pred = _projected_circles(board, item.ids, result.camera, *poses[i], probe)
        a_meas = np.array([np.nan if a is None else a for a in areas], np.float64)
        ok = np.isfinite(a_meas) & (a_pred > 0)
        ratios.extend(np.sqrt(a_meas[ok] / a_pred[ok]).tolist())
    if len(ratios) < 4:
        return None
    return float(np.median(ratios)) * probe


def calibrate_circle_grid(detections: Sequence[Any], board: Board, model: str = "pinhole-radtan",
                          image_size: tuple[int, int] | None = None, *, rounds: int = 3,
                          radius_m: float | None = None, **kwargs: Any) -> CameraCalibrationResult:
    """``calibrate_camera`` with unbiased circle centres (for other board types: ``calibrate_camera`` itself).

    Calibrates on the detected area centroids, then ``rounds`` times: corrects every centroid with the
    current lens model and board poses (:func:`unbiased_detections`) and calibrates again.

    Args:
        detections, board, model, image_size, kwargs: as for ``calibrate_camera``.
        rounds: correction rounds after the first calibration (0: plain centroids).
        radius_m: the circles' radius; default the board file's ``circle_diameter_m`` / 2, else estimated
            from the imaged circle areas.

    Returns:
        the last round's ``CameraCalibrationResult``; ``camera.extra["circle_centres"]`` says how
        (radius and its source, rounds, mean and largest correction, fx and RMS per round).
    """
    items = list(detections)
    res = calibrate_camera(items, board, model, image_size, **kwargs)
    if board.type != "circles" or rounds <= 0:
        return res
    source = "given" if radius_m is not None else "board file"
    r = radius_m if radius_m is not None else board_circle_radius(board)
    est = _estimated_radius(items, res, board)
    if r is None:
        r, source = est, "estimated from the imaged circle areas"
    if r is None:
        r, source = 0.25 * board.spacing_m if board.symmetric else 0.25 * math.sqrt(2) * board.spacing_m, "default"
    history = [{"fx": round(float(res.camera.K[0, 0]), 4), "rms_px": round(res.rms_px, 5)}]
    corrected = items
    for _ in range(rounds):
        corrected = unbiased_detections(corrected, res, board, r, measured=items)
        res = calibrate_camera(corrected, board, model, image_size, **kwargs)
        history.append({"fx": round(float(res.camera.K[0, 0]), 4), "rms_px": round(res.rms_px, 5)})
    shifts = [np.linalg.norm(_item_points(c)[1] - _item_points(m)[1], axis=1)  # type: ignore[index]
              for c, m in zip(corrected, items, strict=True) if _item_points(m) is not None and len(_item_points(m)[0])]
    shift = np.concatenate(shifts) if shifts else np.zeros(0)
    res.camera.extra["circle_centres"] = {
        "method": "area centroid corrected by the projected circle boundary (unbiased conic)",
        "radius_m": round(float(r), 6), "radius_source": source,
        "radius_estimated_m": None if est is None else round(est, 6), "rounds": rounds,
        "mean_correction_px": round(float(shift.mean()), 4) if len(shift) else 0.0,
        "max_correction_px": round(float(shift.max()), 4) if len(shift) else 0.0,
        "history": history,
    }
    return res
