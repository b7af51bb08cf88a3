"""Step 3: outliers. The worst view far above the median (median + k·MAD, with a floor) is dropped, then
single corners with large residuals, refitting after each step.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import CalibrationError, CameraModel
from rgbt.errors import IntrinsicsError, TooFewViewsError
from rgbt.intrinsics.fit import _Fit, _fit_model, _project, _residuals
from rgbt.intrinsics.report import _too_few_message
from rgbt.intrinsics.result import RejectedCorner, ViewReport
from rgbt.intrinsics.views import _View
from rgbt.utils.residuals import rms as _rms

__all__: list[str] = []

_MAD_TO_SIGMA = 1.4826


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
    res = _pose_refit_residuals(model, view, K, D, size)
    return None if res is None else _rms(res)


def _pose_refit(model: str, view: _View, K: np.ndarray, D: np.ndarray,
                size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
    """A view's board pose ``(rvec (3, 1), tvec (3, 1))`` with the intrinsics fixed: planar PnP on undistorted
    points, then Levenberg-Marquardt; None if no pose can be found."""
    try:
        cam = CameraModel(size, K, D, model=model)
        xy = cam.undistort_points(view.uv, to_normalized=True)
        ok, rvec, tvec = cv2.solvePnP(view.obj, xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return None
        return cv2.solvePnPRefineLM(view.obj, xy, np.eye(3), None, rvec, tvec)
    except (cv2.error, CalibrationError):
        return None


def _pose_refit_residuals(model: str, view: _View, K: np.ndarray, D: np.ndarray,
                          size: tuple[int, int]) -> np.ndarray | None:
    """A view's residuals (M, 2), observed - projected, with the intrinsics fixed and its board pose fitted
    (:func:`_pose_refit`); None if no pose can be found."""
    pose = _pose_refit(model, view, K, D, size)
    if pose is None:
        return None
    try:
        return view.uv - _project(model, view.obj, pose[0].reshape(3), pose[1].reshape(3), K, D)
    except cv2.error:
        return None


def _mark(reports: list[ViewReport], index: int, status: str, reason: str, rms: float | None = None) -> None:
    r = reports[_report_pos(reports, index)]
    r.status, r.reason = status, reason
    if rms is not None:
        r.rms_px = rms

