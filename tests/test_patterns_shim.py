"""``rgbt.patterns`` is a compatibility shim: every name it exported still imports, from its new home."""

from __future__ import annotations

import rgbt.board
import rgbt.detect.points
import rgbt.patterns

OLD_ALL = ["PatternResult", "detect_pattern", "find_chessboard", "find_circles", "find_charuco",
           "pattern_grid_shape", "pattern_keypoint_positions", "pattern_valid_keys", "pattern_symmetries",
           "check_pattern_board", "charuco_dictionary", "render_pattern", "pattern_svg", "PATTERN_TYPES"]


def test_every_old_name_is_re_exported_from_its_new_home():
    assert set(OLD_ALL) <= set(rgbt.patterns.__all__)
    for name in OLD_ALL:
        home = rgbt.detect.points if hasattr(rgbt.detect.points, name) else rgbt.board
        assert getattr(rgbt.patterns, name) is getattr(home, name), name
    from rgbt.patterns import detect_pattern  # noqa: F401  (the old import keeps working)
