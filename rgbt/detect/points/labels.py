"""Labels of point-target detections: which of the board's symmetric orderings to keep.

A detector's ordering is only defined up to the board's symmetries (a symmetric grid looks the same rotated
by 180°; OpenCV may even hand back a mirrored order). Among the orderings the board's symmetry allows, we
keep the one seen from the front (board-to-image map preserves handedness) and, of those, the one whose x
axis points most to the image's right and y axis most down. That rule gives the same labels in the RGB and
the thermal image of one pose (the cameras sit side by side, same roll); ``info["orientation_margin"]`` says
how clear the choice was (near 0: the board was held at ~45°/90° and the two cameras could disagree).
ChArUco needs none of this.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.board.layout import pattern_keypoint_positions
from rgbt.board.symmetry import symmetry_perms

__all__ = ["orient_labels", "pose_frame"]

def _h_jacobian(H: np.ndarray, x: float, y: float) -> np.ndarray:
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    return np.array([[H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]],
                     [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]]]) / w


def _upright_score(J: np.ndarray) -> float:
    ux = J[:, 0] / (np.linalg.norm(J[:, 0]) + 1e-12)
    uy = J[:, 1] / (np.linalg.norm(J[:, 1]) + 1e-12)
    return float(ux[0] + uy[1])


def pose_frame(board: Board, keys: np.ndarray, uv: np.ndarray) -> tuple[float, float] | None:
    """(det of the board->image Jacobian at the points' centroid, upright score) or None (degenerate)."""
    X = pattern_keypoint_positions(board, keys)[:, :2]
    if len(X) < 4:
        return None
    H, _ = cv2.findHomography(X, uv.astype(np.float64), 0)
    if H is None:
        return None
    cx, cy = X.mean(0)
    J = _h_jacobian(H, cx, cy)
    return float(np.linalg.det(J)), _upright_score(J)


def orient_labels(board: Board, keys0: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Pick, among the board's symmetric relabelings of ``keys0``, the front-facing, most upright one."""
    cands = []
    for perm in symmetry_perms(board, False):
        k = perm[keys0]
        if (k < 0).any():
            continue
        fr = pose_frame(board, k, uv)
        if fr is None or fr[0] <= 0:
            continue
        cands.append((fr[1], k))
    if not cands:
        return None, {}
    cands.sort(key=lambda t: -t[0])
    margin = cands[0][0] - cands[1][0] if len(cands) > 1 else float("inf")
    return cands[0][1], {"orientation_rule": "image-upright", "symmetric_labelings": len(cands),
                         "orientation_margin": round(margin, 3) if math.isfinite(margin) else None}
