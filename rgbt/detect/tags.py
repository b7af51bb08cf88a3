"""The board's tag codes as detection reads them: the OpenCV dictionary, cells across a tag, cell patterns."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from rgbt.board import APRILTAG_DICTIONARIES, Board
from rgbt.board.render import tag_cells as _board_tag_cells

__all__ = ["MIN_PX_PER_CELL", "aruco_dictionary", "n_cells", "tag_cells"]

# Below this many pixels per tag cell the decoders rarely read a code.
MIN_PX_PER_CELL = 2.0


def aruco_dictionary(family: str) -> cv2.aruco.Dictionary:
    """OpenCV's dictionary of an AprilTag family (``tag36h11``, ...)."""
    return cv2.aruco.getPredefinedDictionary(APRILTAG_DICTIONARIES[family])


def n_cells(board: Board) -> int:
    """Cells across a tag including its black border (8 for tag36h11 with a 1-cell border)."""
    return int(aruco_dictionary(board.family).markerSize + 2 * board.border_bits)


@functools.lru_cache(maxsize=4096)
def tag_cells(family: str, border_bits: int, tag_id: int) -> np.ndarray:
    """A tag's cell pattern (n, n) bool, True = black (cached: do not modify the array)."""
    return _board_tag_cells(family, border_bits, tag_id)
