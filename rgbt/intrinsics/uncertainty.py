"""Step 4a: uncertainty of the intrinsics (OpenCV's for pinhole; for fisheye the same Gauss-Newton estimate
from the ``cv2.fisheye.projectPoints`` Jacobian).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from rgbt.intrinsics.fit import _Fit, _obj_img
from rgbt.intrinsics.views import _View

__all__ = ["parameter_std_from_jacobian"]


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


def _fit_std(model: str, views: list[_View], fit: _Fit) -> tuple[dict[str, Any], str]:
    """One sigma per intrinsic (``fx``, ``fy``, ``cx``, ``cy`` and ``dist_coeffs``) and how it was computed.

    OpenCV's own estimate for pinhole fits where it is finite and positive, else the Jacobian's.
    """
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
    return std, std_method
