"""Board poses: one view's board→camera pose, the rig-pose hypotheses of a pair, and the robust
Levenberg–Marquardt that refines them (plain or Huber-weighted least squares)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.rig.correspondences import PairPoints
from rgbt.utils.residuals import rms

__all__ = ["board_pose"]


def _rodrigues(r: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0]


def _rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].reshape(3)


def _reproject(camera: CameraModel, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    return camera.project(X @ R.T + t)


def board_pose(camera: CameraModel, keys: np.ndarray, px: np.ndarray, board: Board
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Board→camera pose ``(R, t, rms_px)`` from one view's keypoints, intrinsics fixed.

    Planar PnP (IPPE) on points undistorted to normalized coordinates (works for every lens model),
    then Levenberg–Marquardt on the distorted pixel residuals through ``camera.project``.

    Raises:
        ValueError: fewer than 4 points.
    """
    keys = np.asarray(keys, dtype=np.int64).reshape(-1)
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    if len(keys) < 4:
        raise ValueError(f"a board pose needs 4 or more points, got {len(keys)}")
    X = board.keypoint_positions(keys)
    xn = camera.undistort_points(px, to_normalized=True)
    ok, r0, t0 = cv2.solvePnP(X, xn.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, r0, t0 = cv2.solvePnP(X, xn.reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("PnP failed")

    def res(p: np.ndarray) -> np.ndarray:
        return (_reproject(camera, _rodrigues(p[:3]), p[3:], X) - px).ravel()

    def jac(p: np.ndarray) -> np.ndarray:
        f0 = res(p)
        J = np.empty((len(f0), 6))
        for k in range(6):
            h = 1e-7 * max(1.0, abs(p[k]))
            q = p.copy()
            q[k] += h
            J[:, k] = (res(q) - f0) / h
        return J

    x, r, _ = _huber_lm(res, jac, np.concatenate([r0.ravel(), t0.ravel()]), None)
    return _rodrigues(x[:3]), x[3:].copy(), rms(r)



@dataclass
class _PairPose:
    name: str
    X_rgb: np.ndarray  # board points seen in RGB (K1, 3)
    px_rgb: np.ndarray
    X_th: np.ndarray
    px_th: np.ndarray
    X_common: np.ndarray  # common points (M, 3), for stereoCalibrate
    common_rgb: np.ndarray
    common_th: np.ndarray
    R_rgb: np.ndarray
    t_rgb: np.ndarray
    R_th: np.ndarray
    t_th: np.ndarray
    rms_rgb: float
    rms_th: float


def _pair_pose(p: PairPoints, rgb: CameraModel, thermal: CameraModel, board: Board) -> _PairPose:
    kr, ur = p.rgb_all if p.rgb_all is not None else (p.keys, p.rgb_px)
    kt, ut = p.thermal_all if p.thermal_all is not None else (p.keys, p.thermal_px)
    R_r, t_r, e_r = board_pose(rgb, kr, ur, board)
    R_t, t_t, e_t = board_pose(thermal, kt, ut, board)
    return _PairPose(p.name, board.keypoint_positions(kr), np.asarray(ur, float), board.keypoint_positions(kt),
                     np.asarray(ut, float), board.keypoint_positions(p.keys), p.rgb_px, p.thermal_px,
                     R_r, t_r, R_t, t_t, e_r, e_t)


def _predict_rms(pp: _PairPose, thermal: CameraModel, R: np.ndarray, t: np.ndarray) -> float:
    """Thermal RMS (px) of this pair's thermal points predicted from its RGB-only board pose and (R, t)."""
    return rms(_reproject(thermal, R @ pp.R_rgb, R @ pp.t_rgb + t, pp.X_th) - pp.px_th)



def _huber_lm(res: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
              scale: float | None, max_iter: int = 50, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray, int]:
    """Levenberg–Marquardt on iteratively reweighted (Huber, per 2D point) normal equations.

    ``scale``: Huber threshold in residual units (pixels); ``None`` = plain least squares.

    The problems here are small in parameters (6 + 6 per pair) and tall in residuals, so the normal
    equations (JᵀWJ, a few hundred square) are far cheaper than factorizing the tall Jacobian itself.
    """

    def weights(r: np.ndarray) -> np.ndarray:
        if scale is None:
            return np.ones(len(r))
        e = np.sqrt(np.sum(r.reshape(-1, 2) ** 2, axis=1))
        w = np.where(e <= scale, 1.0, scale / np.maximum(e, 1e-300))
        return np.repeat(w, 2)

    def cost(r: np.ndarray) -> float:
        e2 = np.sum(r.reshape(-1, 2) ** 2, axis=1)
        if scale is None:
            return float(0.5 * np.sum(e2))
        e = np.sqrt(e2)
        return float(np.sum(np.where(e <= scale, 0.5 * e2, scale * (e - 0.5 * scale))))

    x = np.asarray(x0, dtype=np.float64).copy()
    r = res(x)
    c = cost(r)
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is reported
        J = jac(x)
        w = weights(r)
        A = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        improved = False
        for _ in range(12):
            step = np.linalg.solve(A + lam * np.diag(np.maximum(np.diag(A), 1e-12)), -g)
            r_new = res(x + step)
            c_new = cost(r_new)
            if c_new < c:
                improved = True
                break
            lam *= 10
        if not improved:
            break
        x = x + step
        done = (c - c_new) <= tol * max(c, 1e-300) or np.linalg.norm(step) <= tol * (np.linalg.norm(x) + tol)
        r, c = r_new, c_new
        lam = max(lam / 10, 1e-12)
        if done:
            break
    return x, r, it

