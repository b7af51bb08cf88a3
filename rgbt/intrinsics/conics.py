"""Projected circles: where a board circle's *area centroid* lands in the image, and how far that is from the
image of its centre.

A circle grid detector measures each circle's area centroid (``rgbt.detect.points.circles``). Under
perspective the centroid of a projected circle is not the projection of its centre, and lens distortion
makes the difference larger (Song et al., CVPR 2024, "Unbiased Estimator for Distorted Conics in Camera
Calibration"). Here the board's true circle boundary (points on the 3-D circle of radius r around each
centre) is projected through a lens model and board pose; the area centroid of that closed curve (a
polygon of many points, shoelace formulas) is what the detector should have measured, and

    correction = projection of the centre - area centroid of the projected boundary

turns a measured centroid into the image of the centre. :func:`projected_centroids` also gives the
centroids' derivatives with respect to the pose and the lens parameters (OpenCV's projection Jacobians
chained through the polygon centroid), which the joint fit (``rgbt.intrinsics.conic_fit``) needs.

The circle radius comes from the board file (``circle_diameter_m``, the key ``rgbt.board`` renders with).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.errors import IntrinsicsError

__all__ = ["board_circle_radius", "circle_centre_corrections", "polygon_centroids", "projected_centroids"]

N_BOUNDARY = 128  # points on each circle's boundary: the polygon's centroid is exact to ~1e-4 of the bias


def board_circle_radius(board: Board) -> float | None:
    """The circles' radius (metres) from the board file (``circle_diameter_m``), or None where it has none.

    Raises:
        IntrinsicsError: the value is not a number or the circles would overlap.
    """
    d = board.extra.get("circle_diameter_m") if board.extra else None
    if d is None:
        return None
    try:
        r = float(d) / 2
    except (TypeError, ValueError):
        raise IntrinsicsError(f"circle_diameter_m must be a number, got {d!r}") from None
    nn = board.spacing_m if board.symmetric else board.spacing_m * math.sqrt(2)
    if not 0 < 2 * r < nn:
        raise IntrinsicsError(f"circle_diameter_m {2 * r:g} does not fit circles {nn:g} m apart")
    return r


def polygon_centroids(p: np.ndarray, with_jacobian: bool = False
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Area centroids (M, 2), areas (M,) and optionally d centroid / d vertex (M, 2, K, 2) of closed
    polygons (M, K, 2) (shoelace formulas; either orientation)."""
    x, y = p[..., 0], p[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    xp, yp = np.roll(x, 1, axis=1), np.roll(y, 1, axis=1)
    cross = x * yn - xn * y
    a2 = cross.sum(axis=1)  # twice the signed area
    sx = ((x + xn) * cross).sum(axis=1)
    sy = ((y + yn) * cross).sum(axis=1)
    cen = np.stack([sx / (3 * a2), sy / (3 * a2)], axis=1)
    if not with_jacobian:
        return cen, np.abs(a2) / 2, None
    crossp = np.roll(cross, 1, axis=1)  # c_{k-1}
    da_dx, da_dy = yn - yp, xp - xn
    dsx_dx = cross + (x + xn) * yn + crossp - (xp + x) * yp
    dsx_dy = -(x + xn) * xn + (xp + x) * xp
    dsy_dx = (y + yn) * yn - (yp + y) * yp
    dsy_dy = cross - (y + yn) * xn + crossp + (yp + y) * xp
    a2c = a2[:, None]
    jac = np.empty(p.shape[:2] + (2, 2))  # (M, K, centroid xy, vertex xy)
    jac[:, :, 0, 0] = (dsx_dx * a2c - sx[:, None] * da_dx) / (3 * a2c ** 2)
    jac[:, :, 0, 1] = (dsx_dy * a2c - sx[:, None] * da_dy) / (3 * a2c ** 2)
    jac[:, :, 1, 0] = (dsy_dx * a2c - sy[:, None] * da_dx) / (3 * a2c ** 2)
    jac[:, :, 1, 1] = (dsy_dy * a2c - sy[:, None] * da_dy) / (3 * a2c ** 2)
    return cen, np.abs(a2) / 2, jac.transpose(0, 2, 1, 3)


def _boundary(board: Board, keys: np.ndarray, radius_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Circle centres (M, 3) and boundary points (M * n, 3) in the board frame."""
    X0 = board.keypoint_positions(keys)
    th = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1) * radius_m
    return X0, (X0[:, None, :] + ring[None]).reshape(-1, 3)


def _project(model: str, X: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray, D: np.ndarray,
             jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Pixels (N, 2) and, with ``jacobian``, d pixel / d (rvec, tvec, fx, fy, cx, cy, dist) (N, 2, 10 + nd)."""
    Xr = X.reshape(-1, 1, 3)
    rv, tv = np.asarray(rvec, np.float64).reshape(3, 1), np.asarray(tvec, np.float64).reshape(3, 1)
    if model == "fisheye":
        uv, J = cv2.fisheye.projectPoints(Xr, rv, tv, K, D)
        if J is None or not jacobian:
            return uv.reshape(-1, 2), None
        # OpenCV's fisheye order: f (2), c (2), k (4), om (3), T (3), alpha: reorder to rvec, tvec, f, c, k
        J = np.asarray(J).reshape(-1, 2, 15)
        return uv.reshape(-1, 2), np.concatenate([J[..., 8:11], J[..., 11:14], J[..., 0:2], J[..., 2:4],
                                                  J[..., 4:8]], axis=2)
    uv, J = cv2.projectPoints(Xr, rv, tv, K, D)
    if not jacobian:
        return uv.reshape(-1, 2), None
    nd = len(np.asarray(D).reshape(-1))
    return uv.reshape(-1, 2), np.asarray(J).reshape(-1, 2, J.shape[1])[..., : 10 + nd]


def projected_centroids(board: Board, keys: np.ndarray, camera: CameraModel, rvec: np.ndarray, tvec: np.ndarray,
                        radius_m: float, jacobian: bool = False, n: int = N_BOUNDARY
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Projected centres (M, 2), area centroids (M, 2) and areas (M,) px² of the board's circles ``keys`` seen
    from pose ``rvec``, ``tvec`` (board -> camera), and optionally the centroids' Jacobian (M, 2, 10 + nd)
    with respect to (rvec, tvec, fx, fy, cx, cy, distortion)."""
    keys = np.asarray(keys, np.int64).reshape(-1)
    X0, pts = _boundary(board, keys, radius_m, n)
    model, K, D = camera.model, camera.K, camera.dist_coeffs
    centre, _ = _project(model, X0, rvec, tvec, K, D, False)
    uv, J = _project(model, pts, rvec, tvec, K, D, jacobian)
    cen, area, G = polygon_centroids(uv.reshape(len(keys), n, 2), with_jacobian=jacobian)
    if not jacobian or J is None or G is None:
        return centre, cen, area, None
    Jc = np.einsum("mcnd,mndp->mcp", G, J.reshape(len(keys), n, 2, -1))
    return centre, cen, area, Jc


def circle_centre_corrections(board: Board, keys: np.ndarray, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                              radius_m: float | None = None) -> np.ndarray:
    """Per-circle correction (M, 2) px: projected centre minus area centroid of the projected circle.

    Args:
        board: a circles board; keys (M,) its circle keys.
        camera: the lens model; ``R`` (3, 3), ``t`` (3,): board -> camera pose (metres).
        radius_m: the circles' radius (default: the board file's ``circle_diameter_m`` / 2).

    Add it to a measured area centroid to get the image of the circle's centre.

    Raises:
        IntrinsicsError: the radius is neither given nor in the board file.
    """
    r = radius_m if radius_m is not None else board_circle_radius(board)
    if r is None:
        raise IntrinsicsError("the circles' radius is unknown: give circle_diameter_m in the board file or radius_m")
    rvec = cv2.Rodrigues(np.asarray(R, np.float64))[0]
    centre, cen, _area, _ = projected_centroids(board, keys, camera, rvec, np.asarray(t, np.float64), float(r))
    return centre - cen
