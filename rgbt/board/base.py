"""What every board module shares: the AprilTag families, the board types, and the fields a board has.

Layout, symmetry and rendering read a board through :class:`BoardLike` (the fields and methods of
``rgbt.board.Board``), so they need not import the ``Board`` class whose methods call them.
"""

from __future__ import annotations

from typing import Any, Protocol

import cv2
import numpy as np

__all__ = ["APRILTAG_DICTIONARIES", "BOARD_TYPES", "BoardLike"]

APRILTAG_DICTIONARIES = {
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
}

BOARD_TYPES = ("apriltag_grid", "chessboard", "circles", "charuco")


class BoardLike(Protocol):
    """The board's fields as layout and rendering read them (``rgbt.board.Board`` has them all)."""

    rows: int
    cols: int
    type: str
    family: str
    border_bits: int
    tag_size_m: float
    tag_spacing_m: float
    square_size_m: float
    marker_size_m: float
    spacing_m: float
    symmetric: bool
    dictionary: str
    hidden_squares: tuple[int, ...]
    extra: dict[str, Any]

    @property
    def pitch_m(self) -> float: ...

    @property
    def size_m(self) -> tuple[float, float]: ...

    @property
    def tag_ids(self) -> np.ndarray: ...

    def tag_grid_position(self, tag_id: int) -> tuple[int, int]: ...
