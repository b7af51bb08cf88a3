"""Compatibility shim: point-target boards now live in ``rgbt.board`` (layouts, symmetries, rendering) and
``rgbt.detect.points`` (detection). Every name ``rgbt.patterns`` exported is re-exported from there."""

from rgbt.board.layout import (
    PATTERN_TYPES,
    charuco_dictionary,
    check_pattern_board,
    pattern_grid_shape,
    pattern_keypoint_positions,
    pattern_valid_keys,
)
from rgbt.board.render import pattern_svg, render_pattern
from rgbt.board.symmetry import pattern_symmetries
from rgbt.detect.points import (
    PatternResult,
    detect_pattern,
    find_charuco,
    find_chessboard,
    find_circles,
    find_pattern,
)

__all__ = [
    "PatternResult",
    "detect_pattern",
    "find_chessboard",
    "find_circles",
    "find_charuco",
    "find_pattern",
    "pattern_grid_shape",
    "pattern_keypoint_positions",
    "pattern_valid_keys",
    "pattern_symmetries",
    "check_pattern_board",
    "charuco_dictionary",
    "render_pattern",
    "pattern_svg",
    "PATTERN_TYPES",
]
