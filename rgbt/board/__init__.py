"""Calibration boards: the spec and its loading, keypoint layouts of every type, symmetries, print files.

Board code never imports detection (``rgbt.detect``): detection reads boards, not the other way round.
"""

from rgbt.board.base import APRILTAG_DICTIONARIES, BOARD_TYPES
from rgbt.board.layout import (
    PATTERN_TYPES,
    charuco_dictionary,
    check_pattern_board,
    pattern_grid_shape,
    pattern_keypoint_positions,
    pattern_valid_keys,
)
from rgbt.board.render import pattern_svg, render_pattern
from rgbt.board.spec import Board, BoardError, load_board
from rgbt.board.symmetry import pattern_symmetries

__all__ = [
    "APRILTAG_DICTIONARIES",
    "BOARD_TYPES",
    "PATTERN_TYPES",
    "Board",
    "BoardError",
    "charuco_dictionary",
    "check_pattern_board",
    "load_board",
    "pattern_grid_shape",
    "pattern_keypoint_positions",
    "pattern_svg",
    "pattern_symmetries",
    "pattern_valid_keys",
    "render_pattern",
]
