"""Keypoint layouts of the point-target boards: chessboards, circle grids and ChArUco.

Keypoints (see ``Board.keypoint_positions``): one integer key per corner or circle, row-major over the
board's grid, so detections of different views and cameras meet on the same keys.

- ``chessboard``: ``rows`` x ``cols`` inner corners; key ``r * cols + c`` at ((c + 1) s, (r + 1) s)
  with s = ``square_size_m``: the board frame's origin is the outer top-left corner of the square
  grid, so ``Board.outline_m`` encloses every square. The top-left square is black.
- ``circles``: ``rows`` x ``cols`` circles; symmetric: key ``r * cols + c`` at (c d, r d); asymmetric
  (OpenCV's layout): at ((2c + r % 2) d, r d), d = ``spacing_m``.
- ``charuco``: ``rows`` x ``cols`` squares, (rows - 1) x (cols - 1) inner corners; key = OpenCV's
  ChArUco corner id, at ((c + 1) s, (r + 1) s) (OpenCV's own board frame).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from rgbt.board.base import APRILTAG_DICTIONARIES, BoardLike
from rgbt.errors import BoardError

__all__ = [
    "PATTERN_TYPES",
    "charuco_board",
    "charuco_dictionary",
    "check_pattern_board",
    "grid_xy",
    "hidden_mask",
    "pattern_grid_shape",
    "pattern_keypoint_positions",
    "pattern_valid_keys",
]

PATTERN_TYPES = ("chessboard", "circles", "charuco")


def charuco_dictionary(name: str) -> int:
    """OpenCV dictionary constant for a name: ``DICT_5X5_100``, ``5x5_100``, ``aruco_4x4_50``, ``tag36h11``."""
    raw = str(name).strip()
    if raw in APRILTAG_DICTIONARIES:
        return APRILTAG_DICTIONARIES[raw]
    key = raw.upper().replace("-", "_")
    if key.startswith("ARUCO_"):
        key = key[len("ARUCO_"):]
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    key = key.replace("APRILTAG_36H11", "APRILTAG_36h11").replace("APRILTAG_25H9", "APRILTAG_25h9")
    key = key.replace("APRILTAG_16H5", "APRILTAG_16h5").replace("APRILTAG_36H10", "APRILTAG_36h10")
    if not key or not hasattr(cv2.aruco, key):
        raise BoardError(f"unknown ArUco dictionary {name!r} (expected e.g. DICT_4X4_50, DICT_5X5_100, "
                         "DICT_6X6_250, DICT_ARUCO_ORIGINAL or an AprilTag family)")
    return int(getattr(cv2.aruco, key))


def check_pattern_board(board: BoardLike) -> None:
    """Validate a chessboard / circles / charuco board's values (called by ``Board.__post_init__``)."""
    t = board.type
    if t == "chessboard":
        if board.rows < 2 or board.cols < 2:
            raise BoardError(f"a chessboard needs at least 2 x 2 inner corners, got rows={board.rows} "
                             f"cols={board.cols}")
        if board.square_size_m <= 0:
            raise BoardError("chessboard square_size_m must be > 0")
    elif t == "circles":
        if board.rows < 2 or board.cols < 2:
            raise BoardError(f"a circle grid needs at least 2 x 2 circles, got rows={board.rows} cols={board.cols}")
        if board.spacing_m <= 0:
            raise BoardError("circles spacing_m must be > 0")
    elif t == "charuco":
        if board.rows < 2 or board.cols < 2:
            raise BoardError(f"a ChArUco board needs at least 2 x 2 squares, got rows={board.rows} cols={board.cols}")
        if board.square_size_m <= 0 or not 0 < board.marker_size_m < board.square_size_m:
            raise BoardError("charuco needs square_size_m > 0 and 0 < marker_size_m < square_size_m")
        if not board.dictionary:
            raise BoardError("charuco board needs `dictionary` (the ArUco dictionary, e.g. DICT_5X5_100)")
        d = cv2.aruco.getPredefinedDictionary(charuco_dictionary(board.dictionary))
        n_markers = (board.rows * board.cols) // 2
        if n_markers > d.bytesList.shape[0]:
            raise BoardError(f"charuco board needs {n_markers} markers, dictionary {board.dictionary} has "
                             f"{d.bytesList.shape[0]}")
    else:
        raise BoardError(f"{t!r} is not a point-target board type ({', '.join(PATTERN_TYPES)})")
    if board.hidden_squares:
        if t != "chessboard" or len(board.hidden_squares) != 4:
            raise BoardError("hidden_squares is (row, col, n_rows, n_cols) of squares, for chessboards only")
        r0, c0, nr, nc = board.hidden_squares
        if nr < 1 or nc < 1 or r0 < 0 or c0 < 0 or r0 + nr > board.rows + 1 or c0 + nc > board.cols + 1:
            raise BoardError(f"hidden_squares {list(board.hidden_squares)} do not fit the board's "
                             f"{board.rows + 1} x {board.cols + 1} squares")


def pattern_grid_shape(board: BoardLike) -> tuple[int, int]:
    """(rows, cols) of the board's keypoint grid: inner corners, circles or ChArUco corners."""
    if board.type == "charuco":
        return board.rows - 1, board.cols - 1
    if board.type in ("chessboard", "circles"):
        return board.rows, board.cols
    raise BoardError(f"{board.type!r} is not a point-target board type")


def grid_xy(board: BoardLike) -> np.ndarray:
    """Board-frame (x, y) metres of every key of the grid, (rows * cols, 2) (hidden ones included)."""
    n_r, n_c = pattern_grid_shape(board)
    r, c = np.divmod(np.arange(n_r * n_c), n_c)
    if board.type == "circles":
        d = board.spacing_m
        x = c * d if board.symmetric else (2 * c + r % 2) * d
        return np.stack([x, r * d], axis=1).astype(np.float64)
    s = board.square_size_m
    return np.stack([(c + 1) * s, (r + 1) * s], axis=1).astype(np.float64)


def hidden_mask(board: BoardLike) -> np.ndarray:
    """(rows * cols,) bool: True for the keys of corners touching ``hidden_squares`` (never detected)."""
    n_r, n_c = pattern_grid_shape(board)
    mask = np.zeros((n_r, n_c), bool)
    if board.type == "chessboard" and board.hidden_squares:
        r0, c0, nr, nc = board.hidden_squares
        # inner corner (r, c) touches squares r, r + 1 (rows) and c, c + 1 (cols)
        rr = np.arange(n_r)
        cc = np.arange(n_c)
        mr = (rr + 1 >= r0) & (rr <= r0 + nr - 1)
        mc = (cc + 1 >= c0) & (cc <= c0 + nc - 1)
        mask = mr[:, None] & mc[None, :]
    return mask.reshape(-1)


def pattern_valid_keys(board: BoardLike) -> np.ndarray:
    """Keys of every detectable point (all of the grid but corners touching ``hidden_squares``)."""
    return np.flatnonzero(~hidden_mask(board))


def pattern_keypoint_positions(board: BoardLike, keys: np.ndarray | list[int]) -> np.ndarray:
    """3D board points (M, 3) (z = 0) for point-target keys (M,); see the module docstring for the layout.

    Raises:
        BoardError: a key is not a point of this board.
    """
    keys = np.asarray(keys, dtype=np.int64).reshape(-1)
    xy = grid_xy(board)
    if len(keys) and (keys.min() < 0 or keys.max() >= len(xy)):
        bad = keys[(keys < 0) | (keys >= len(xy))][0]
        n_r, n_c = pattern_grid_shape(board)
        raise BoardError(f"key {int(bad)} is not a point of this {board.type} board ({n_r} x {n_c} = {len(xy)} points)")
    out = np.zeros((len(keys), 3))
    out[:, :2] = xy[keys]
    return out


def charuco_board(board: BoardLike) -> cv2.aruco.CharucoBoard:
    """OpenCV's ``CharucoBoard`` of a charuco board (cached: one per geometry)."""
    return _charuco_board_cached(board.cols, board.rows, board.square_size_m, board.marker_size_m,
                                 board.dictionary, bool(board.extra.get("legacy_pattern")))


@functools.lru_cache(maxsize=16)
def _charuco_board_cached(cols: int, rows: int, square: float, marker: float, dictionary: str,
                          legacy: bool) -> cv2.aruco.CharucoBoard:
    d = cv2.aruco.getPredefinedDictionary(charuco_dictionary(dictionary))
    cb = cv2.aruco.CharucoBoard((cols, rows), square, marker, d)
    if legacy:
        cb.setLegacyPattern(True)
    return cb
