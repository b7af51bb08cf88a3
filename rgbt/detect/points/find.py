"""Point-target boards (chessboards, circle grids, ChArUco): one finder per type, and ``Detections`` out."""

from __future__ import annotations

from typing import Any

import numpy as np

from rgbt.board import PATTERN_TYPES, Board, BoardError
from rgbt.detect.points.charuco import find_charuco
from rgbt.detect.points.chessboard import find_chessboard
from rgbt.detect.points.circles import find_circles
from rgbt.detect.points.result import PatternResult
from rgbt.detect.result import Detections

__all__ = ["detect_pattern", "find_pattern"]

def find_pattern(gray: np.ndarray, board: Board, *, polarity: str = "auto", allow_partial: bool = True,
                 min_points: int = 6) -> PatternResult:
    """Plain-array detection for any point-target board (``PatternResult``)."""
    if board.type == "chessboard":
        return find_chessboard(gray, board, allow_partial=allow_partial, min_points=min_points)
    if board.type == "circles":
        return find_circles(gray, board, polarity=polarity)
    if board.type == "charuco":
        return find_charuco(gray, board, polarity=polarity)
    raise BoardError(f"{board.type!r} is not a point-target board type ({', '.join(PATTERN_TYPES)}); "
                     "AprilTag grids go through rgbt.detect.detect")


def detect_pattern(gray_u8: np.ndarray, board: Board, *, path: str | None = None, camera: str = "rgb",
                   polarity: str = "auto", allow_partial: bool = True, min_points: int = 6,
                   info: dict[str, Any] | None = None) -> Detections:
    """Detect a chessboard, circle grid or ChArUco board and return ``rgbt.detect.Detections``.

    ``ids`` are the keys (corner / circle indices), ``corners`` has shape (N, 0, 2) and ``centres``
    (N, 2) holds the points. ``reason`` says in plain words why nothing or little was found.

    Args:
        gray_u8: (H, W) uint8 image, already preprocessed (other dtypes are percentile-stretched).
        board: a ``Board`` of type chessboard, circles or charuco.
        path, camera: recorded in the result.
        polarity: for circles and ChArUco: "auto", "dark" or "bright" (see ``find_circles``).
        allow_partial: chessboards: fall back to the grid grower for partial / coded boards.
        min_points: fewest chessboard corners reported as a detection.
        info: merged into the result's ``info`` (the caller's preprocessing, scale...).

    Example:
        >>> from rgbt.board import Board
        >>> b = Board(rows=5, cols=7, type="chessboard", square_size_m=0.03)
        >>> img, _ = b.render(px_per_m=2000)
        >>> len(detect_pattern(img, b))
        35
    """
    res = find_pattern(gray_u8, board, polarity=polarity, allow_partial=allow_partial, min_points=min_points)
    merged = dict(info or {})
    merged.update(res.info)
    return Detections(res.keys, np.zeros((len(res.keys), 0, 2)), res.points, res.image_size, path=path,
                      camera=camera, reason=res.reason, info=merged)
