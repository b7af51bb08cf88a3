"""Labels of point-target detections: which of the board's symmetric orderings to keep.

A detector's ordering is only defined up to the board's symmetries (a symmetric grid looks the same rotated
by 180°; OpenCV may even hand back a mirrored order). Among the orderings the board's symmetry allows, we
keep the one seen from the front (board-to-image map preserves handedness) and, of those, the one whose x
axis points most to the image's right and y axis most down. That rule gives the same labels in the RGB and
the thermal image of one pose (the cameras sit side by side, same roll); ``info["orientation_margin"]`` says
how clear the choice was (near 0: the board was held at ~45°/90° and the two cameras could disagree).
ChArUco needs none of this.

Across a set of views, :func:`consistent_labels` picks one labelling per view so that the board's +x axis
points the same way in every image (a set held near 90° roll would otherwise flip between views).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.board.layout import pattern_keypoint_positions
from rgbt.board.symmetry import symmetry_perms
from rgbt.detect.result import Detections

__all__ = ["consistent_labels", "orient_labels", "pose_frame"]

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


# --------------------------------------------------------------------------- one labelling for a whole set
_PER_POINT_INFO = ("circle_area_px", "ellipse_axes_px")  # info lists in key order, relabelled with the keys


def _board_x_angle(board: Board, keys: np.ndarray, uv: np.ndarray) -> float | None:
    """Image angle (radians) of the board's +x axis at the points' centroid, for this labelling."""
    X = pattern_keypoint_positions(board, keys)[:, :2]
    H, _ = cv2.findHomography(X, uv.astype(np.float64), 0)
    if H is None:
        return None
    cx, cy = X.mean(0)
    J = _h_jacobian(H, cx, cy)
    if np.linalg.det(J) <= 0:
        return None
    return math.atan2(J[1, 0], J[0, 0])


def _relabel(det: Detections, perm: np.ndarray, note: str) -> Detections:
    keys = perm[det.ids]
    order = np.argsort(keys, kind="stable")
    info = dict(det.info)
    for k in _PER_POINT_INFO:
        v = info.get(k)
        if isinstance(v, list) and len(v) == len(keys):
            info[k] = [v[i] for i in order]
    info["labels"] = note
    return replace(det, ids=keys[order], corners=det.corners[order], centres=det.centres[order], info=info)


def consistent_labels(detections: Sequence[Any], board: Board) -> list[Any]:
    """One labelling for every view of a set of point-target detections of a symmetric board.

    A symmetric grid's labels are fixed per image up to the board's rotations (180° for a rectangular grid,
    90° steps for a square one). Per image, the detector keeps the most upright labelling; a set whose board
    was held near 90° roll can flip between views. Here every view's labelling is chosen so that the
    board's +x axis points the same way in all images: the reference direction is the one that the views'
    candidate directions agree on best (least squared angle; of equally good ones, the one that keeps the
    most detector labellings), and each view takes its candidate nearest to it. Items that are not point
    detections, or have fewer than 4 points, pass unchanged; so does a board with no rotational symmetry.
    Give it both cameras' detections together to keep the RGB and thermal labels of one pose alike.

    Returns:
        the items in order; relabelled ones are new ``Detections`` with ``info["labels"]`` saying so.
    """
    perms = symmetry_perms(board, True)
    items = list(detections)
    if len(perms) < 2:
        return items
    cands: dict[int, list[tuple[float, int]]] = {}
    for i, d in enumerate(items):
        if not isinstance(d, Detections) or not d.is_points or len(d) < 4:
            continue
        opts = []
        for j, perm in enumerate(perms):
            k = perm[d.ids]
            if (k < 0).any():
                continue
            a = _board_x_angle(board, k, d.centres)
            if a is not None:
                opts.append((a, j))
        if opts:
            cands[i] = opts
    if len(cands) < 2:
        return items
    angles = [a for opts in cands.values() for a, _ in opts]

    def spread(ref: float) -> tuple[float, int]:
        """Squared angles to ``ref`` (rounded: ties are common) and, to break ties, the relabellings needed."""
        picks = [min(opts, key=lambda t: abs(_wrap(t[0] - ref))) for opts in cands.values()]
        return round(sum(_wrap(a - ref) ** 2 for a, _ in picks), 9), sum(j != 0 for _, j in picks)

    ref = min(angles, key=spread)
    for i, opts in cands.items():
        _a, j = min(opts, key=lambda t: abs(_wrap(t[0] - ref)))
        if j != 0:
            items[i] = _relabel(items[i], perms[j], f"relabelled by a board rotation to match the set's "
                                                    f"orientation (board +x at {math.degrees(ref):.0f}° in the image)")
    return items


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
