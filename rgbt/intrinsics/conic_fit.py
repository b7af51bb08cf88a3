"""The joint fit on circle centroids: lens model and board poses such that every projected circle's area
centroid meets the measured one (the estimator of Song et al., CVPR 2024, with the projected boundary as
the circle's image).

Correcting centroids with a model and then calibrating on the corrected points (``rgbt.intrinsics.
circle_grid``'s first rounds) ignores how the correction itself depends on the model: a distortion term
that the circle *centres* leave free (k3 beyond the outermost centres) still moves the centroids of the
outer circles, whose boundaries reach further out. This fit includes that dependence: its residuals are
measured centroid minus predicted centroid, with the exact derivatives of the predicted centroid
(``rgbt.intrinsics.conics.projected_centroids``), by Levenberg-Marquardt over (fx, fy, cx, cy,
distortion) and six pose parameters per view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.intrinsics.conics import projected_centroids

__all__ = ["ConicFit", "ConicView", "fit_conic_calibration"]


@dataclass
class ConicView:
    """One view for the joint fit: circle ``keys`` (M,), measured area centroids ``uv`` (M, 2), initial pose."""

    keys: np.ndarray
    uv: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray


@dataclass
class ConicFit:
    """What the joint fit found: the camera, the poses (rvec, tvec per view), residuals (M, 2) per view
    (measured - predicted centroid), the RMS, one-sigma values of the intrinsics, iterations."""

    camera: CameraModel
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    residuals: list[np.ndarray]
    rms_px: float
    std: dict[str, object]
    iterations: int


def _camera(template: CameraModel, q: np.ndarray) -> CameraModel:
    K = np.array([[q[0], 0.0, q[2]], [0.0, q[1], q[3]], [0.0, 0.0, 1.0]])
    return CameraModel(template.image_size, K, q[4:].copy(), model=template.model)


def _evaluate(board: Board, views: Sequence[ConicView], cam: CameraModel, poses: np.ndarray, radius_m: float,
              jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Stacked residuals (2 * sum M,) and, with ``jacobian``, d predicted / d params (2 * sum M, P)."""
    n_int = 4 + len(cam.dist_coeffs)
    res, rows = [], []
    n_params = n_int + 6 * len(views)
    for v, view in enumerate(views):
        _c, cen, _a, Jc = projected_centroids(board, view.keys, cam, poses[v, :3], poses[v, 3:], radius_m, jacobian)
        res.append((view.uv - cen).reshape(-1))
        if jacobian and Jc is not None:
            block = np.zeros((2 * len(view.keys), n_params))
            Jf = Jc.reshape(-1, Jc.shape[2])
            block[:, :n_int] = Jf[:, 6:6 + n_int]
            block[:, n_int + 6 * v:n_int + 6 * v + 6] = Jf[:, :6]
            rows.append(block)
    r = np.concatenate(res)
    return r, (np.vstack(rows) if jacobian else None)


def fit_conic_calibration(board: Board, views: Sequence[ConicView], camera: CameraModel, radius_m: float,
                          max_iterations: int = 40) -> ConicFit:
    """Levenberg-Marquardt over intrinsics (fx, fy, cx, cy, distortion; no skew) and every view's pose.

    Args:
        board: the circles board; views: measured area centroids and initial poses.
        camera: the initial camera (model, image size, K, distortion).
        radius_m: the circles' radius.
    """
    q = np.concatenate([[camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]], camera.dist_coeffs])
    n_int = len(q)
    poses = np.array([np.concatenate([np.asarray(v.rvec).reshape(3), np.asarray(v.tvec).reshape(3)]) for v in views])
    cam = _camera(camera, q)
    r, J = _evaluate(board, views, cam, poses, radius_m, True)
    cost = float(r @ r)
    lam = 1e-3
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        assert J is not None
        A = J.T @ J
        g = J.T @ r
        d = np.diag(A).copy()
        d[d <= 0] = 1.0
        improved = False
        for _ in range(10):
            try:
                step = np.linalg.solve(A + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            q_new = q + step[:n_int]
            p_new = poses + step[n_int:].reshape(-1, 6)
            try:
                cam_new = _camera(camera, q_new)
                r_new, _ = _evaluate(board, views, cam_new, p_new, radius_m, False)
            except (ValueError, ZeroDivisionError):
                lam *= 10
                continue
            c_new = float(r_new @ r_new)
            if math.isfinite(c_new) and c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-300)
                q, poses, cost, cam = q_new, p_new, c_new, cam_new
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 4
        if not improved:
            break
        r, J = _evaluate(board, views, cam, poses, radius_m, True)
        if rel < 1e-10:
            break
    return _finish(board, views, cam, poses, radius_m, r, J, n_int, iterations)


def _finish(board: Board, views: Sequence[ConicView], cam: CameraModel, poses: np.ndarray, radius_m: float,
            r: np.ndarray, J: np.ndarray | None, n_int: int, iterations: int) -> ConicFit:
    """Residuals per view, RMS and one-sigma intrinsics (sigma² (JᵀJ)⁻¹, sigma² from the residuals)."""
    sizes = [len(v.keys) for v in views]
    splits = np.cumsum([2 * s for s in sizes])[:-1]
    residuals = [x.reshape(-1, 2) for x in np.split(r, splits)]
    n_obs = len(r)
    rms = float(math.sqrt(float(r @ r) / max(1, n_obs // 2)))
    std: dict[str, object] = {"fx": math.nan, "fy": math.nan, "cx": math.nan, "cy": math.nan,
                              "dist_coeffs": np.full(n_int - 4, math.nan)}
    if J is not None and n_obs > J.shape[1]:
        s2 = float(r @ r) / (n_obs - J.shape[1])
        try:
            cov = np.linalg.inv(J.T @ J) * s2
            sd = np.sqrt(np.maximum(np.diag(cov)[:n_int], 0.0))
            std = {"fx": float(sd[0]), "fy": float(sd[1]), "cx": float(sd[2]), "cy": float(sd[3]),
                   "dist_coeffs": sd[4:].copy()}
        except np.linalg.LinAlgError:
            pass
    return ConicFit(cam, [p[:3].copy() for p in poses], [p[3:].copy() for p in poses], residuals, rms, std,
                    iterations)
