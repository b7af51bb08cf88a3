"""One camera's calibration from many views of a board: models, outlier views, uncertainty, coverage.

Data flow, top to bottom:

1. ``_gather_views``: each input (a ``Detections``, an unreadable image reported by ``detect_files``,
   or a plain ``(keys, uv[, path])`` tuple) becomes a view of keypoints matched to board points; views
   with too few points or with all tags on one line are skipped with a reason.
2. ``_initial_guess`` / ``_fit_model``: OpenCV's own planar initialisation is poor under strong
   distortion, so the focal length is first estimated from homographies, several focal guesses are
   refined with a 2-parameter model (f, k1), and the best one seeds the full model
   (``cv2.calibrateCameraExtended`` for pinhole models, ``cv2.fisheye.calibrate`` for Kannala-Brandt;
   a view the fisheye solver refuses is dropped with the solver's reason).
3. ``_calibrate_with_rejection``: the worst view far above the median (median + k·MAD, with a floor)
   is dropped, then single corners with large residuals, refitting after each step.
4. Uncertainty (OpenCV's for pinhole; for fisheye the same Gauss-Newton estimate from the
   ``cv2.fisheye.projectPoints`` Jacobian), coverage of an image grid and of the frame's four corners,
   and warnings in plain words.

Pixels follow OpenCV's convention (centre of the top-left pixel = (0, 0)).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import CAMERA_MODELS, CalibrationError, CameraModel, atomic_write_text, read_json_file

__all__ = [
    "MODELS",
    "IntrinsicsError",
    "TooFewViewsError",
    "ViewReport",
    "RejectedCorner",
    "Coverage",
    "CameraCalibrationResult",
    "calibrate_camera",
    "image_coverage",
    "parameter_std_from_jacobian",
    "format_report",
    "load_camera",
    "save_camera",
]

MODELS = tuple(CAMERA_MODELS)  # "pinhole-radtan", "pinhole-rational", "fisheye"

_MAD_TO_SIGMA = 1.4826
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_CRITERIA_QUICK = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
# cv2.fisheye.calibrate recomputes every pose per iteration; beyond 1e-9 (relative step) nothing changes.
_CRITERIA_FISHEYE = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)


class IntrinsicsError(ValueError):
    """The views cannot give a calibration (inconsistent image sizes, unknown model, a failed fit)."""


class TooFewViewsError(IntrinsicsError):
    """Fewer usable views than needed; the message names the camera and says why views were unusable."""


# ------------------------------------------------------------------------------------ result types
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
    how they were computed.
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

    @property
    def rms_px(self) -> float:
        return float(self.camera.rms_px or 0.0)

    @property
    def rejected_views(self) -> list[ViewReport]:
        """Views not used, skipped or rejected, each with its reason."""
        return [v for v in self.views if v.status != "used"]

    def summary(self) -> str:
        return format_report(self)


# ----------------------------------------------------------------------------------- 1. the views
@dataclass
class _View:
    index: int
    path: str | None
    keys: np.ndarray  # (M,)
    uv: np.ndarray  # (M, 2)
    obj: np.ndarray  # (M, 3)


def _as_points(item: Any, include_centres: bool) -> tuple[np.ndarray, np.ndarray, str | None, Any, str]:
    """(keys, uv, path, image_size or None, detector's reason) from one input item."""
    if hasattr(item, "keypoints"):
        keys, uv = item.keypoints(include_centres=include_centres)
        path = getattr(item, "path", None)
        return (np.asarray(keys), np.asarray(uv, dtype=np.float64), None if path is None else str(path),
                getattr(item, "image_size", None), str(getattr(item, "reason", "") or ""))
    if isinstance(item, dict):
        return (np.asarray(item["keys"]), np.asarray(item["uv"], dtype=np.float64), item.get("path"),
                item.get("image_size"), "")
    if isinstance(item, (tuple, list)) and len(item) in (2, 3):
        path = item[2] if len(item) == 3 else None
        return (np.asarray(item[0]), np.asarray(item[1], dtype=np.float64),
                None if path is None else str(path), None, "")
    raise TypeError(
        f"cannot read keypoints from {type(item).__name__}: expected a Detections, an ImageReadError, "
        "a (keys, uv[, path]) tuple or a dict with 'keys' and 'uv'")


class _UnreadableImage(OSError):
    """An image ``detect_files`` could not read, carried through as a skipped view."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.filename = path

    def __str__(self) -> str:
        return str(self.args[0])


def _error_path(err: BaseException) -> str | None:
    """The file an image error is about: its ``filename``, or the ``PATH: ...`` prefix of its message."""
    name = getattr(err, "filename", None)
    if name:
        return str(name)
    head = str(err).split(": ", 1)[0]
    return head if head != str(err) and Path(head).suffix else None


def _known_keys(board: Any, keys: np.ndarray, valid_ids: set[int] | None) -> np.ndarray:
    """Mask of keys that are points of ``board`` (a detector may report ids of another board)."""
    if valid_ids is not None:
        return np.isin(keys // 5, list(valid_ids))
    try:
        board.keypoint_positions(keys)
        return np.ones(len(keys), dtype=bool)
    except (ValueError, KeyError, IndexError):
        ok = np.zeros(len(keys), dtype=bool)
        for j, k in enumerate(keys):
            try:
                board.keypoint_positions(np.array([k]))
                ok[j] = True
            except (ValueError, KeyError, IndexError):
                pass
        return ok


def _line_check_points(board: Any, keys: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, str]:
    """Points whose spread decides 'all on one line': tag centres for tag boards, else the points."""
    if getattr(board, "type", "") == "apriltag_grid":
        ids = np.unique(keys // 5)
        return board.keypoint_positions(ids * 5 + 4)[:, :2], f"all {len(ids)} tags"
    return obj[:, :2], "all points"


def _is_collinear(xy: np.ndarray, rel_tol: float) -> bool:
    if len(xy) < 3:
        return True
    s = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    return bool(s[0] <= 0 or s[1] / s[0] < rel_tol)


def _gather_views(
    items: Sequence[Any], board: Any, include_centres: bool, min_points: int, image_size: tuple[int, int] | None,
) -> tuple[list[_View], list[ViewReport], list[RejectedCorner], tuple[int, int] | None]:
    views: list[_View] = []
    reports: list[ViewReport] = []
    dropped: list[RejectedCorner] = []
    sizes: dict[tuple[int, int], list[str]] = {}
    valid_ids = set(int(i) for i in board.tag_ids) if getattr(board, "type", "") == "apriltag_grid" else None
    for i, item in enumerate(items):
        if isinstance(item, BaseException):
            reports.append(ViewReport(i, _error_path(item), 0, "skipped", f"unreadable: {item}"))
            continue
        keys, uv, path, size, det_reason = _as_points(item, include_centres)
        label = Path(path).name if path else f"view {i}"
        if size is not None:
            sizes.setdefault((int(size[0]), int(size[1])), []).append(label)
        keys = keys.astype(np.int64).reshape(-1)
        uv = uv.reshape(-1, 2)
        if len(keys) != len(uv):
            raise IntrinsicsError(f"{label}: {len(keys)} keys but {len(uv)} image points")
        ok = np.all(np.isfinite(uv), axis=1) & _known_keys(board, keys, valid_ids)
        keys, uv = keys[ok], uv[ok]
        # A key seen twice (a reflection, a mis-decoded tag) has no single 3D point: drop both copies.
        uniq, counts = np.unique(keys, return_counts=True)
        dup = uniq[counts > 1]
        if len(dup):
            for k in dup:
                dropped.append(RejectedCorner(i, path, int(k), None, "keypoint detected more than once in this view"))
            keep = ~np.isin(keys, dup)
            keys, uv = keys[keep], uv[keep]
        if len(keys) == 0:
            why = "no tags found" + (f" ({det_reason})" if det_reason else "")
            reports.append(ViewReport(i, path, 0, "skipped", why))
            continue
        if len(keys) < min_points:
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      f"only {len(keys)} points (need at least {min_points})"))
            continue
        obj = board.keypoint_positions(keys)
        line_xy, what = _line_check_points(board, keys, obj)
        if _is_collinear(line_xy, 1e-3):
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      f"{what} lie on one line of the board (the view fixes no plane)"))
            continue
        if _is_collinear(uv, 0.02):
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      "points lie on one line in the image (board seen edge-on)"))
            continue
        views.append(_View(i, path, keys, uv, obj))
        reports.append(ViewReport(i, path, len(keys), "used"))
    if len(sizes) > 1:
        parts = []
        for (w, h), names in sorted(sizes.items(), key=lambda kv: -len(kv[1])):
            shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
            parts.append(f"{w}x{h}: {shown}")
        raise IntrinsicsError("images of different sizes cannot be calibrated as one camera: " + "; ".join(parts))
    found = next(iter(sizes)) if sizes else None
    if image_size is not None:
        image_size = (int(image_size[0]), int(image_size[1]))
        if found is not None and found != image_size:
            raise IntrinsicsError(f"image_size {image_size[0]}x{image_size[1]} was given but the detections "
                                  f"come from {found[0]}x{found[1]} images ({', '.join(sizes[found][:3])})")
        found = image_size
    return views, reports, dropped, found


# --------------------------------------------------------------------------------- 2. the fitting
@dataclass
class _Fit:
    K: np.ndarray
    D: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    rms: float
    std_intrinsics: np.ndarray | None = None  # OpenCV's 18-vector for pinhole


def _obj_img(views: list[_View]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return ([v.obj.reshape(-1, 1, 3).astype(np.float64) for v in views],
            [v.uv.reshape(-1, 1, 2).astype(np.float64) for v in views])


def _focal_from_homographies(views: list[_View], size: tuple[int, int]) -> float | None:
    """Zhang's constraints with the principal point at the centre, square pixels and no skew: f in px."""
    cx, cy = (size[0] - 1) / 2, (size[1] - 1) / 2
    T = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    rows, rhs = [], []
    for v in views:
        H, _ = cv2.findHomography(v.obj[:, :2], v.uv, 0)
        if H is None:
            continue
        H = T @ H
        h1, h2 = H[:, 0], H[:, 1]
        # With w = diag(a, a, 1), a = 1/f²: h1ᵀ w h2 = 0 and h1ᵀ w h1 = h2ᵀ w h2.
        rows += [h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2]
        rhs += [-h1[2] * h2[2], -(h1[2] ** 2 - h2[2] ** 2)]
    if not rows:
        return None
    A, b = np.asarray(rows), np.asarray(rhs)
    a = float(A @ b / max(A @ A, 1e-300))
    return 1 / math.sqrt(a) if a > 0 and math.isfinite(a) else None


def _pinhole_calibrate(views: list[_View], size: tuple[int, int], K: np.ndarray, D: np.ndarray, flags: int,
                       criteria: tuple, with_std: bool = True) -> _Fit:
    obj, img = _obj_img(views)
    flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    std_i = None
    if with_std:
        rms, K, D, rvecs, tvecs, std_i, _std_e, _per_view = cv2.calibrateCameraExtended(
            obj, img, size, K.copy(), D.copy(), flags=flags, criteria=criteria)
        std_i = std_i.reshape(-1)
    else:
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, K.copy(), D.copy(), flags=flags,
                                                      criteria=criteria)
    return _Fit(K, D.reshape(-1), [r.reshape(3) for r in rvecs], [t.reshape(3) for t in tvecs], float(rms), std_i)


def _quick_fit(views: list[_View], size: tuple[int, int], f: float) -> _Fit | None:
    """Focal length and k1 only, principal point at the centre: a well-conditioned first step."""
    K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1.0]])
    flags = (cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    try:
        fit = _pinhole_calibrate(views, size, K, np.zeros(5), flags, _CRITERIA_QUICK, with_std=False)
    except cv2.error:
        return None
    return fit if math.isfinite(fit.rms) and fit.K[0, 0] > 0 else None


def _subsample(v: _View, n: int) -> _View:
    if len(v.keys) <= n:
        return v
    i = np.unique(np.linspace(0, len(v.keys) - 1, n).round().astype(int))
    return _View(v.index, v.path, v.keys[i], v.uv[i], v.obj[i])


def _initial_guess(views: list[_View], size: tuple[int, int], focal_guess: float | None) -> _Fit:
    """Best of several focal starting points after a (f, k1) fit; robust to strong distortion."""
    w, h = size
    # Views whose points span no area would sink every start (a solver error); they are dealt with later.
    spread = [v for v in views if np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] > 1.0]
    views = spread if len(spread) >= 3 else views
    f_h = _focal_from_homographies(views, size)
    # The (f, k1) fits only choose a start: a few dozen points per view are plenty and much faster.
    views = [_subsample(v, 40) for v in views]
    seeds = [f for f in (focal_guess, f_h) if f]
    base = f_h or focal_guess or 0.9 * max(w, h)
    seeds += [base * s for s in (0.6, 0.8, 1.25, 1.6)] + [max(w, h) * s for s in (0.5, 1.0, 2.0)]
    best: _Fit | None = None
    for f in seeds:
        if not (0.05 * max(w, h) < f < 50 * max(w, h)):
            continue
        fit = _quick_fit(views, size, f)
        if fit is not None and (best is None or fit.rms < best.rms):
            best = fit
    if best is None:
        raise IntrinsicsError("could not initialise the camera (every starting focal length failed)")
    return best


def _fit_pinhole(views: list[_View], size: tuple[int, int], model: str, start: _Fit, warm: bool = False) -> _Fit:
    """Full pinhole model from ``start``: staged (radtan, then rational) or, ``warm``, refined directly."""
    if warm:
        rational = model == "pinhole-rational"
        n = 8 if rational else 5
        fit = _pinhole_calibrate(views, size, start.K.copy(), start.D.reshape(-1)[:n].copy(),
                                 cv2.CALIB_RATIONAL_MODEL if rational else 0, _CRITERIA)
        fit.D = fit.D[:n]
        return fit
    K, D = start.K.copy(), start.D.reshape(-1)[:5].copy()
    D = np.concatenate([D, np.zeros(5 - len(D))]) if len(D) < 5 else D
    fit = _pinhole_calibrate(views, size, K, D, 0, _CRITERIA)
    if model == "pinhole-rational":
        D8 = np.concatenate([fit.D[:5], np.zeros(3)])
        fit = _pinhole_calibrate(views, size, fit.K, D8, cv2.CALIB_RATIONAL_MODEL, _CRITERIA)
        fit.D = fit.D[:8]
    else:
        fit.D = fit.D[:5]
    return fit


_FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW


def _fisheye_once(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], K0: np.ndarray,
                  D0: np.ndarray, flags: int) -> _Fit:
    rms, K1, D1, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, size, K0.copy(), D0.copy(), flags=flags,
                                                      criteria=_CRITERIA_FISHEYE)
    return _Fit(K1, D1.reshape(-1), [np.asarray(r).reshape(3) for r in rvecs],
                [np.asarray(t).reshape(3) for t in tvecs], float(rms))


def _fisheye_calibrate(views: list[_View], size: tuple[int, int], K: np.ndarray | None, D: np.ndarray | None) -> _Fit:
    obj, img = _obj_img(views)
    if K is None:
        return _fisheye_once(obj, img, size, np.eye(3), np.zeros(4), _FISHEYE_FLAGS)
    D0 = np.zeros(4) if D is None else D.reshape(-1)[:4].copy()
    guess = _FISHEYE_FLAGS | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    # In stages: from a pinhole guess with all four coefficients free, OpenCV's fisheye solver can run
    # away (fx -> 1e5 on real TUM-VI grids); k1 alone first, then everything from there.
    fixed = cv2.fisheye.CALIB_FIX_K2 | cv2.fisheye.CALIB_FIX_K3 | cv2.fisheye.CALIB_FIX_K4
    stage = _fisheye_once(obj, img, size, K, np.array([D0[0], 0.0, 0.0, 0.0]), guess | fixed)
    try:
        full = _fisheye_once(obj, img, size, stage.K, stage.D, guess)
    except cv2.error:
        return stage
    f0 = stage.K[0, 0]
    if not (np.all(np.isfinite(full.K)) and np.all(np.isfinite(full.D)) and 0.5 * f0 < full.K[0, 0] < 2 * f0
            and full.rms <= stage.rms * 1.001):
        return stage
    return full


def _cv_message(err: Exception) -> str:
    """The readable part of an OpenCV error (no source path, no 'in function')."""
    text = " ".join(str(err).split())
    m = re.search(r"error: \(-?\d+:[^)]*\) (.*)", text)
    msg = m.group(1) if m else text
    return re.sub(r" in function '[^']*'", "", msg).strip()[:200]


def _view_named_in(err: cv2.error, n: int) -> int | None:
    m = re.search(r"input array (\d+)", str(err))
    if m and int(m.group(1)) < n:
        return int(m.group(1))
    return None


def _fit_model(views: list[_View], size: tuple[int, int], model: str, start: _Fit | None,
               focal_guess: float | None, fresh: bool = True) -> tuple[_Fit, list[tuple[int, str]]]:
    """Fit ``model``; returns the fit and views that the solver refused (position in ``views``, reason).

    Candidates: the full model refined from the robust initial guess (when ``fresh`` or there is no
    ``start``) and from ``start`` (the previous solution, during the outlier loop); the lower RMS wins.
    """
    refused: list[tuple[int, str]] = []
    last_err: Exception | None = None
    best: _Fit | None = None
    starts: list[_Fit | None] = [start] if start is not None else []
    if fresh or start is None:
        starts.append(None)  # the robust initial guess
    while starts:
        s = starts.pop(0)
        warm = s is not None
        try:
            s = s if s is not None else _initial_guess(views, size, focal_guess)
            if model == "fisheye":
                fit = _fisheye_calibrate(views, size, s.K, s.D if warm else None)
            else:
                fit = _fit_pinhole(views, size, model, s, warm=warm)
        except cv2.error as e:
            if model == "fisheye":
                bad = _view_named_in(e, len(views))
                if bad is not None:
                    refused.append((bad, f"the fisheye solver found this view degenerate ({_cv_message(e)})"))
                    return _fit_failed_view(refused)
            last_err = e
            fit = None
        if fit is not None and math.isfinite(fit.rms):
            if best is None or fit.rms < best.rms:
                best = fit
        elif warm and None not in starts:
            starts.append(None)  # the warm start failed: start afresh
    if best is None:
        if model == "fisheye":
            refused.append(_find_refused_fisheye_view(views, size, start, last_err))
            return _fit_failed_view(refused)
        raise IntrinsicsError(f"the {model} fit failed: {_cv_message(last_err) if last_err else 'non-finite RMS'}")
    return best, refused


def _find_refused_fisheye_view(views: list[_View], size: tuple[int, int], start: _Fit | None,
                               err: Exception | None) -> tuple[int, str]:
    """The solver failed without naming a view: find the view whose pose it cannot initialise alone.

    Each view gets the solver's own pose initialisation with the intrinsics held fixed; the first view
    that fails is the culprit. Failing that, the view with the least spread of points is blamed.
    """
    w, h = size
    K = start.K if start is not None else np.array([[max(w, h) / 2, 0, (w - 1) / 2], [0, max(w, h) / 2, (h - 1) / 2],
                                                     [0, 0, 1.0]])
    D = start.D[:4] if start is not None and len(start.D) == 4 else np.zeros(4)
    F = cv2.fisheye
    fixed = (F.CALIB_USE_INTRINSIC_GUESS | F.CALIB_FIX_SKEW | F.CALIB_FIX_K1 | F.CALIB_FIX_K2 | F.CALIB_FIX_K3
             | F.CALIB_FIX_K4 | F.CALIB_FIX_PRINCIPAL_POINT | F.CALIB_FIX_FOCAL_LENGTH)
    for i, v in enumerate(views):
        try:
            F.calibrate([v.obj.reshape(-1, 1, 3)], [v.uv.reshape(-1, 1, 2)], size, K.copy(), D.copy(),
                        flags=fixed, criteria=(cv2.TERM_CRITERIA_COUNT, 1, 0))
        except cv2.error as e:
            return i, f"the fisheye solver cannot find this view's pose ({_cv_message(e)})"
    spreads = [np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] for v in views]
    why = f" ({_cv_message(err)})" if err is not None else ""
    return int(np.argmin(spreads)), ("the fisheye solver failed with this view among the others" + why
                                     + " and it has the least spread of points; dropped")


def _fit_failed_view(refused: list[tuple[int, str]]) -> tuple[_Fit, list[tuple[int, str]]]:
    return _Fit(np.eye(3), np.zeros(0), [], [], math.inf), refused


def _project(model: str, obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray,
             D: np.ndarray) -> np.ndarray:
    if model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec.reshape(3, 1), tvec.reshape(3, 1), K, D)
    else:
        uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)
    return uv.reshape(-1, 2)


def _residuals(model: str, views: list[_View], fit: _Fit) -> list[np.ndarray]:
    return [v.uv - _project(model, v.obj, r, t, fit.K, fit.D)
            for v, r, t in zip(views, fit.rvecs, fit.tvecs, strict=True)]


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else math.nan


# ------------------------------------------------------------------------------ 4. uncertainty
def parameter_std_from_jacobian(
    model: str, obj_points: Sequence[np.ndarray], img_points: Sequence[np.ndarray], K: np.ndarray, D: np.ndarray,
    rvecs: Sequence[np.ndarray], tvecs: Sequence[np.ndarray],
) -> np.ndarray:
    """Standard deviations of (fx, fy, cx, cy, *dist) from the Jacobian at the solution.

    Gauss-Newton covariance ``σ² (JᵀJ)⁻¹`` over all intrinsics and every view's pose, with
    ``σ² = Σ r² / (2N - p)``, the same estimate ``cv2.calibrateCameraExtended`` reports for pinhole
    models. The Jacobians come from ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints``
    (fisheye skew is fixed at zero, so its column is left out).

    Returns:
        (4 + n_dist,) standard deviations.
    """
    K = np.asarray(K, dtype=np.float64)
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    n_int = 4 + len(D)
    n_views = len(obj_points)
    n_pts = sum(len(o) for o in obj_points)
    J = np.zeros((2 * n_pts, n_int + 6 * n_views))
    r_all = np.zeros(2 * n_pts)
    row = 0
    for i, (obj, img, rv, tv) in enumerate(zip(obj_points, img_points, rvecs, tvecs, strict=True)):
        obj = np.asarray(obj, dtype=np.float64).reshape(-1, 1, 3)
        m = len(obj)
        rv = np.asarray(rv, dtype=np.float64).reshape(3, 1)
        tv = np.asarray(tv, dtype=np.float64).reshape(3, 1)
        if model == "fisheye":
            uv, jac = cv2.fisheye.projectPoints(obj, rv, tv, K, D)
            # columns: f (2), c (2), k (4), rvec (3), tvec (3), alpha (1)
            j_int, j_ext = jac[:, 0:8], jac[:, 8:14]
        else:
            uv, jac = cv2.projectPoints(obj, rv, tv, K, D)
            # columns: rvec (3), tvec (3), f (2), c (2), dist (n)
            j_int, j_ext = jac[:, 6:10 + len(D)], jac[:, 0:6]
        J[row:row + 2 * m, :n_int] = j_int
        J[row:row + 2 * m, n_int + 6 * i:n_int + 6 * i + 6] = j_ext
        r_all[row:row + 2 * m] = (np.asarray(img, dtype=np.float64).reshape(-1, 2) - uv.reshape(-1, 2)).reshape(-1)
        row += 2 * m
    dof = max(2 * n_pts - J.shape[1], 1)
    sigma2 = float(r_all @ r_all) / dof
    cov = np.linalg.pinv(J.T @ J) * sigma2
    return np.sqrt(np.clip(np.diag(cov)[:n_int], 0, None))


# ---------------------------------------------------------------------------------- coverage
def image_coverage(points_uv: np.ndarray | Sequence[np.ndarray], image_size: tuple[int, int],
                   grid: tuple[int, int] = (8, 6)) -> Coverage:
    """Which cells of a ``grid`` = (cols, rows) over the image hold at least one point, and the corners."""
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in points_uv]) \
        if not isinstance(points_uv, np.ndarray) else points_uv.reshape(-1, 2)
    w, h = image_size
    gc, gr = grid
    cells = np.zeros((gr, gc), dtype=bool)
    if len(pts):
        col = np.clip(np.floor((pts[:, 0] + 0.5) / w * gc).astype(int), 0, gc - 1)
        rw = np.clip(np.floor((pts[:, 1] + 0.5) / h * gr).astype(int), 0, gr - 1)
        cells[rw, col] = True
    corners = {"top-left": bool(cells[0, 0]), "top-right": bool(cells[0, -1]),
               "bottom-left": bool(cells[-1, 0]), "bottom-right": bool(cells[-1, -1])}
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    half_diag = math.hypot(w, h) / 2
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1)) / half_diag) if len(pts) else 0.0
    return Coverage((gc, gr), cells, corners, radius)


# ----------------------------------------------------------------------------- the calibration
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
        raise TooFewViewsError(_too_few_message(name, reports, len(items), min_views))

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
    finally:
        cv2.setNumThreads(n_threads)
    for v in rejected:  # how far off the rejected views are under the final model
        reports[_report_pos(reports, v.index)].rms_px = _rms_with_pose_refit(model, v, fit.K, fit.D, size)

    std_all = None
    if fit.std_intrinsics is not None:
        si = fit.std_intrinsics
        std_all = np.concatenate([si[:4], si[4:4 + len(fit.D)]])
        std_method = "cv2.calibrateCameraExtended"
        if not np.all(np.isfinite(std_all) & (std_all > 0)):
            std_all = None  # OpenCV's covariance went numerically bad (over-parameterised rational fits)
    if std_all is None:
        obj, img = _obj_img(views)
        std_all = parameter_std_from_jacobian(model, obj, img, fit.K, fit.D, fit.rvecs, fit.tvecs)
        std_method = ("Gauss-Newton covariance from the cv2.fisheye.projectPoints Jacobian (skew fixed)"
                      if model == "fisheye" else "Gauss-Newton covariance from the cv2.projectPoints Jacobian")
    std = {"fx": float(std_all[0]), "fy": float(std_all[1]), "cx": float(std_all[2]), "cy": float(std_all[3]),
           "dist_coeffs": std_all[4:].copy()}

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


def _report_pos(reports: list[ViewReport], index: int) -> int:
    for j, r in enumerate(reports):
        if r.index == index:
            return j
    raise KeyError(index)


def _calibrate_with_rejection(
    views: list[_View], reports: list[ViewReport], dropped: list[RejectedCorner], size: tuple[int, int],
    model: str, focal_guess: float | None, min_views: int, name: str, items: list[Any], opts: dict[str, float],
    reject_outliers: bool, rejected: list[_View],
) -> tuple[list[_View], _Fit, list[np.ndarray]]:
    """Fit, then alternately drop the worst outlier view or the outlier corners and refit.

    Views dropped on the way are appended to ``rejected``.
    """
    prev: _Fit | None = None
    fresh_on_these_views = False  # whether a fresh start has been tried on the current set of views
    for _ in range(4 * len(views) + 10):
        fresh_on_these_views |= prev is None
        fit, refused = _fit_model(views, size, model, prev, focal_guess, fresh=prev is None)
        if refused:
            for pos, why in sorted(refused, reverse=True):
                v = views.pop(pos)
                rejected.append(v)
                _mark(reports, v.index, "rejected", why)
            if len(views) < min_views:
                raise TooFewViewsError(_too_few_message(name, reports, len(items), min_views))
            prev = None
            continue
        prev = fit
        res = _residuals(model, views, fit)
        if not reject_outliers:
            return views, fit, res
        norms = [np.linalg.norm(r, axis=1) for r in res]
        thr_c = max(opts["corner_k"] * float(np.median(np.concatenate(norms))), opts["corner_floor_px"])
        out_frac = np.array([float(np.mean(n > thr_c)) for n in norms])
        inlier_rms = np.array([_rms(r[n <= thr_c]) if np.any(n <= thr_c) else math.inf
                               for r, n in zip(res, norms, strict=True)])
        finite = inlier_rms[np.isfinite(inlier_rms)]
        med = float(np.median(finite)) if len(finite) else 0.0
        mad = float(np.median(np.abs(finite - med))) if len(finite) else 0.0
        thr_v = max(med + opts["view_mad_k"] * _MAD_TO_SIGMA * mad, opts["view_floor_ratio"] * med,
                    med + opts["view_floor_px"])
        bad_view = (inlier_rms > thr_v) | (out_frac > opts["max_corner_outlier_fraction"])
        if np.any(bad_view) and len(views) > min_views:
            full_rms = np.array([_rms(r) for r in res])
            worst = int(np.argmax(np.where(bad_view, full_rms, -1.0)))
            v = views.pop(worst)
            rejected.append(v)
            if out_frac[worst] > opts["max_corner_outlier_fraction"]:
                why = (f"{out_frac[worst]:.0%} of its points are off by more than {thr_c:.2f} px "
                       f"(view RMS {full_rms[worst]:.2f} px; wrong tag ids or a mismatched image?)")
            else:
                why = (f"RMS {inlier_rms[worst]:.2f} px is far above the median view's {med:.2f} px "
                       f"(threshold {thr_v:.2f} px)")
            _mark(reports, v.index, "rejected", why, rms=float(full_rms[worst]))
            fresh_on_these_views = False
            continue
        bad_pts = [n > thr_c for n in norms]
        if not any(b.any() for b in bad_pts):
            if fresh_on_these_views:
                return views, fit, res
            # Settled from warm starts: make sure a fresh start on the final views does no better.
            fresh_on_these_views = True
            again, refused = _fit_model(views, size, model, fit, focal_guess, fresh=True)
            if refused or again.rms >= fit.rms * (1 - 1e-9):
                return views, fit, res
            prev = again
            continue
        keep_views = []
        for v, b, n in zip(views, bad_pts, norms, strict=True):
            for k, e in zip(v.keys[b], n[b], strict=True):
                dropped.append(RejectedCorner(v.index, v.path, int(k), float(e),
                                              f"residual {e:.2f} px > {thr_c:.2f} px "
                                              f"({opts['corner_k']:g}x the median residual, at least "
                                              f"{opts['corner_floor_px']:g} px)"))
            v.keys, v.uv, v.obj = v.keys[~b], v.uv[~b], v.obj[~b]
            rep = reports[_report_pos(reports, v.index)]
            rep.n_corners_rejected += int(b.sum())
            if len(v.keys) < opts["min_points"]:
                rejected.append(v)
                rep.status, rep.reason = "rejected", (
                    f"only {len(v.keys)} points left after dropping {int(b.sum())} outlier corners")
                continue
            keep_views.append(v)
        views[:] = keep_views
        fresh_on_these_views = False
        if len(views) < min_views:
            raise TooFewViewsError(_too_few_message(name, reports, len(items), min_views))
    raise IntrinsicsError(f"{name}: outlier rejection did not settle")  # pragma: no cover - bounded loop


def _rms_with_pose_refit(model: str, view: _View, K: np.ndarray, D: np.ndarray,
                         size: tuple[int, int]) -> float | None:
    """A view's reprojection RMS with the intrinsics fixed and its board pose fitted (None if impossible)."""
    try:
        cam = CameraModel(size, K, D, model=model)
        xy = cam.undistort_points(view.uv, to_normalized=True)
        ok, rvec, tvec = cv2.solvePnP(view.obj, xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(view.obj, xy, np.eye(3), None, rvec, tvec)
        return _rms(view.uv - _project(model, view.obj, rvec.reshape(3), tvec.reshape(3), K, D))
    except (cv2.error, CalibrationError):
        return None


def _mark(reports: list[ViewReport], index: int, status: str, reason: str, rms: float | None = None) -> None:
    r = reports[_report_pos(reports, index)]
    r.status, r.reason = status, reason
    if rms is not None:
        r.rms_px = rms


def _default_name(items: list[Any]) -> str:
    paths = [str((_error_path(d) if isinstance(d, BaseException) else getattr(d, "path", None)) or "")
             for d in items]
    paths = [p for p in paths if p]
    cams = {getattr(d, "camera", None) for d in items} - {None, "auto"}
    cam = f"{next(iter(cams))} camera" if len(cams) == 1 else "camera"
    if paths:
        try:
            folder = os.path.commonpath([str(Path(p).parent) for p in paths])
        except ValueError:
            folder = ""
        if folder:
            return f"{cam} ({folder})"
    return cam


def _too_few_message(name: str, reports: list[ViewReport], n_items: int, min_views: int) -> str:
    used = [r for r in reports if r.status == "used"]
    bad = [r for r in reports if r.status != "used"]
    msg = (f"{name}: only {len(used)} usable view{'s' if len(used) != 1 else ''} of {n_items} "
           f"(need at least {min_views})")
    if bad:
        # Group identical reasons so a folder of 200 empty images gives one readable line.
        groups: dict[str, list[str]] = {}
        for r in bad:
            key = re.sub(r"\d+(\.\d+)? px", "N px", r.reason) if r.status == "rejected" else r.reason
            key = re.sub(r"^only \d+ points", "too few points", key)
            groups.setdefault(key, []).append(r.label)
        parts = []
        for why, labels in groups.items():
            shown = ", ".join(labels[:4]) + (f" and {len(labels) - 4} more" if len(labels) > 4 else "")
            parts.append(f"{why}: {shown}")
        msg += "; not usable: " + "; ".join(parts)
    return msg


def _warnings(cov: Coverage, n_used: int, n_items: int, reports: list[ViewReport], std: dict[str, Any],
              K: np.ndarray, low_views: int, grid: tuple[int, int]) -> list[str]:
    out = []
    missing = cov.missing_corners
    if missing:
        which = "any corner" if len(missing) == 4 else "the " + ", ".join(missing) + " corner" + (
            "s" if len(missing) > 1 else "")
        out.append(f"the board never reached {which} of the frame: distortion there is a guess "
                   "(extrapolated from the covered area); add views with the board in those corners")
    if cov.fraction < 0.6:
        out.append(f"detected points touched only {cov.fraction:.0%} of a {grid[0]}x{grid[1]} grid over the "
                   "image; distortion outside the covered area is poorly known")
    if n_used < low_views:
        out.append(f"only {n_used} views were used (of {n_items}); 15-30 views at varied distances, tilts "
                   "and positions give a reliable calibration")
    rejected = [r for r in reports if r.status == "rejected"]
    if rejected and len(rejected) >= max(2, 0.25 * (len(rejected) + n_used)):
        out.append(f"{len(rejected)} views were rejected as outliers: check the board file (tag size, ids) "
                   "and the detections")
    rel = max(std["fx"] / K[0, 0], std["fy"] / K[1, 1])
    if rel > 0.005:
        out.append(f"the focal length is uncertain (±{rel:.1%}, one sigma): add views with the board tilted "
                   "by 20-45 degrees")
    return out


# ------------------------------------------------------------------------------------ reporting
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
    return "\n".join(lines)


# --------------------------------------------------------------------------------- one-camera files
def save_camera(model: CameraModel, path: str | Path) -> Path:
    """Write one camera (``CameraModel.to_dict()``, the calibration schema's camera part) as JSON, atomically."""
    return atomic_write_text(path, json.dumps(model.to_dict(), indent=2) + "\n")


def load_camera(path: str | Path, camera: str | None = None) -> CameraModel:
    """Read a one-camera JSON file (as written by ``save_camera`` / ``rgbt calibrate-camera``).

    A full calibration file (with ``rgb`` and ``thermal``) also works when ``camera`` names which one.

    Raises:
        CalibrationError: naming the file, for a missing/unreadable file, bad JSON or bad content.
    """
    p = Path(path)
    d = read_json_file(p, "camera")
    if isinstance(d, dict) and "camera_matrix" not in d and ("rgb" in d or "thermal" in d):
        if camera is None:
            raise CalibrationError(f"{p}: a rig calibration file holds several cameras; say which "
                                   "(camera='rgb' or 'thermal')")
        if camera not in d:
            raise CalibrationError(f"{p}: no {camera!r} camera in this file")
        d = d[camera]
    try:
        return CameraModel.from_dict(d, name=str(p))
    except CalibrationError:
        raise
    except (TypeError, ValueError, KeyError) as e:  # pragma: no cover - from_dict wraps these
        raise CalibrationError(f"{p}: {e}") from None
