"""Evidence for the quality verdict of one camera: cross-validation over views, the spread of board poses,
residuals against the distance from the image centre, and views that fit only after relabelling by one of
the board's symmetries. Each function measures; ``verdict`` judges.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import CameraModel
from rgbt.errors import IntrinsicsError
from rgbt.intrinsics.fit import _Fit, _fit_model
from rgbt.intrinsics.rejection import _pose_refit, _pose_refit_residuals
from rgbt.intrinsics.views import _View
from rgbt.patterns import pattern_symmetries
from rgbt.utils.residuals import rms as _rms

__all__: list[str] = []


def cross_validate(model: str, views: list[_View], fit: _Fit, size: tuple[int, int],
                   folds: int = 5) -> dict[str, Any]:
    """k-fold cross-validation over views (mrcal's question: how well does the model predict views it did
    not see?). View ``i`` is held out in fold ``i mod k``; each fold refits ``model`` on the other views
    (warm-started from ``fit``, through the same fit functions) and solves each held-out view's board pose
    alone (PnP with the fold's intrinsics), so only the intrinsics are tested.

    Returns:
        ``{"folds", "heldout_rms_px", "per_view_rms_px" (in view order, None where no pose was found),
        "worst_view", "worst_view_rms_px"}``; ``{"folds": 0, "reason": ...}`` when there are too few views.
    """
    n = len(views)
    k = min(folds, n)
    if n < 4:
        return {"folds": 0, "reason": f"only {n} views: too few to hold some out"}
    per_view: list[float | None] = [None] * n
    pooled: list[np.ndarray] = []
    done = 0
    for f in range(k):
        held = [i for i in range(n) if i % k == f]
        train = [views[i] for i in range(n) if i % k != f]
        try:
            fold_fit, refused = _fit_model(train, size, model, fit, None, fresh=False)
        except (IntrinsicsError, cv2.error):
            continue
        if refused or not math.isfinite(fold_fit.rms):
            continue
        done += 1
        for i in held:
            res = _pose_refit_residuals(model, views[i], fold_fit.K, fold_fit.D, size)
            if res is not None and np.all(np.isfinite(res)):
                per_view[i] = _rms(res)
                pooled.append(res)
    if not pooled:
        return {"folds": done, "reason": "no fold could be refitted and predicted"}
    worst = int(np.nanargmax([np.nan if v is None else v for v in per_view]))
    return {"folds": done, "heldout_rms_px": _rms(np.concatenate(pooled)),
            "per_view_rms_px": [None if v is None else round(v, 4) for v in per_view],
            "worst_view": views[worst].path or f"view {views[worst].index}", "worst_view_rms_px": per_view[worst]}


def pose_spread(views: list[_View], poses: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """How different the board poses are: the largest angle between two board normals (the spread; all
    normals within a few degrees = parallel boards, Zhang's degenerate case: the focal length is then barely
    observable), each board's tilt against the optical axis, and its distance from the camera."""
    normals = np.array([R[:, 2] for R, _ in poses])
    cosines = np.clip(normals @ normals.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cosines.min()))) if len(normals) > 1 else 0.0
    tilt = np.degrees(np.arccos(np.clip(np.abs(normals[:, 2]), 0.0, 1.0)))
    dist = np.array([np.linalg.norm(R @ v.obj.mean(axis=0) + t) for v, (R, t) in zip(views, poses, strict=True)])
    return {"normal_spread_deg": spread, "tilt_deg": [float(tilt.min()), float(np.median(tilt)), float(tilt.max())],
            "distance_m": [float(dist.min()), float(np.median(dist)), float(dist.max())]}


def radial_trend(views: list[_View], residuals: list[np.ndarray], size: tuple[int, int]) -> dict[str, Any]:
    """Residual RMS of the points near the image centre (within half of the half-diagonal) and of those
    farther out, and the rank correlation of residual length with the distance from the centre."""
    w, h = size
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    uv = np.concatenate([v.uv for v in views])
    res = np.concatenate(residuals)
    rho = np.linalg.norm(uv - centre, axis=1) / (math.hypot(w, h) / 2)
    inner, outer = rho < 0.5, rho >= 0.5
    out: dict[str, Any] = {"inner_points": int(inner.sum()), "outer_points": int(outer.sum())}
    if inner.sum() < 20 or outer.sum() < 20:
        return out
    e = np.linalg.norm(res, axis=1)
    ra, rb = np.argsort(np.argsort(rho)), np.argsort(np.argsort(e))
    corr = float(np.corrcoef(ra, rb)[0, 1]) if np.ptp(ra) and np.ptp(rb) else 0.0
    out.update(inner_rms_px=_rms(res[inner]), outer_rms_px=_rms(res[outer]), rank_correlation=corr)
    return out


def _polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """Centroid of the region a closed polygon (..., N, 2) encloses (the centroid a blob detector measures)."""
    x, y = poly[..., 0], poly[..., 1]
    x1, y1 = np.roll(x, -1, axis=-1), np.roll(y, -1, axis=-1)
    cr = x * y1 - x1 * y
    area = cr.sum(axis=-1) / 2
    return np.stack([((x + x1) * cr).sum(axis=-1), ((y + y1) * cr).sum(axis=-1)], axis=-1) / (6 * area[..., None])


def circle_centre_bias(board: Any, model: str, views: list[_View], poses: list[tuple[np.ndarray, np.ndarray]],
                       K: np.ndarray, D: np.ndarray, size: tuple[int, int]) -> dict[str, Any] | None:
    """How far the centroid of each projected circle lies from the projection of its centre under the fitted
    lens model and poses (the bias of centroid-based circle centres; Song et al., CVPR 2024). The circles'
    diameter is the board's ``extra["circle_diameter_m"]`` (default half the nearest-neighbour spacing, as
    the board renderer draws them). None for boards other than circle grids."""
    if getattr(board, "type", "") != "circles" or not views:
        return None
    xy = board.keypoint_positions(np.arange(board.rows * board.cols))[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    nn = float(np.min(d[d > 0])) if len(xy) > 1 else board.spacing_m
    radius = float((board.extra or {}).get("circle_diameter_m", 0.5 * nn)) / 2
    cam = CameraModel(size, K, D, model=model)
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = radius * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)  # (64, 3)
    bias = []
    for v, (R, t) in zip(views, poses, strict=True):
        rim = (v.obj[:, None, :] + ring[None]) @ R.T + t  # (M, 64, 3) in the camera frame
        cen = cam.project(v.obj @ R.T + t)
        bias.append(_polygon_centroid(cam.project(rim.reshape(-1, 3)).reshape(len(v.obj), -1, 2)) - cen)
    b = np.linalg.norm(np.concatenate(bias), axis=1)
    return {"circle_diameter_m": 2 * radius, "bias_rms_px": float(np.sqrt(np.mean(b ** 2))),
            "bias_max_px": float(b.max())}


def _symmetry_name(i: int, n: int) -> str:
    return "a 180° turn" if n == 2 else f"a {90 * i}° turn"


def seen_from_behind(views: list[_View], poses: list[tuple[np.ndarray, np.ndarray]]) -> list[str]:
    """Views whose fitted pose shows the board's back: a mirrored labelling (a printed board is only seen
    from the front; the board frame's z axis points into the board, away from the camera)."""
    out = []
    for v, (R, t) in zip(views, poses, strict=True):
        centre = R @ v.obj.mean(axis=0) + t
        if float(R[:, 2] @ centre) < 0:
            out.append(v.path or f"view {v.index}")
    return out


def relabelled_pairs(pairs: list[Any], board: Any, rgb: Any, thermal: Any, R: np.ndarray, t: np.ndarray,
                     good_px: float) -> list[dict[str, Any]]:
    """Image pairs whose thermal view the rig pose predicts badly as labelled but well (RMS at most
    ``good_px`` and under a quarter of its own) once the thermal keys are relabelled by one of the board's
    symmetries (``rgbt.patterns.pattern_symmetries``): the two cameras labelled the board turned against each
    other. ``pairs``: objects with ``name``, ``rgb_all`` and ``thermal_all`` ((keys, px) each)."""
    if getattr(board, "type", "apriltag_grid") not in ("chessboard", "circles"):
        return []
    perms = pattern_symmetries(board)
    out = []
    for p in pairs:
        if p.rgb_all is None or p.thermal_all is None or len(p.rgb_all[0]) < 4 or len(p.thermal_all[0]) < 4:
            continue
        kr, ur = (np.asarray(a) for a in p.rgb_all)
        kt, ut = (np.asarray(a) for a in p.thermal_all)
        pose = _pose_refit(rgb.model, _View(0, None, kr, ur, board.keypoint_positions(kr)), rgb.K, rgb.dist_coeffs,
                           rgb.image_size)
        if pose is None:
            continue
        R_t = R @ cv2.Rodrigues(pose[0])[0]  # board -> thermal through the rig pose
        t_t = R @ pose[1].reshape(3) + t
        own = _rms(ut - thermal.project(board.keypoint_positions(kt) @ R_t.T + t_t))
        best: tuple[float, int] | None = None
        for i, perm in enumerate(perms[1:], start=1):
            keys = perm[kt]
            if np.all(keys >= 0):
                e = _rms(ut - thermal.project(board.keypoint_positions(keys) @ R_t.T + t_t))
                if best is None or e < best[0]:
                    best = (e, i)
        if best is not None and best[0] <= good_px and best[0] < 0.25 * own:
            out.append({"pair": p.name, "rms_px": round(own, 3), "relabelled_rms_px": round(best[0], 3),
                        "symmetry": _symmetry_name(best[1], len(perms))})
    return out
