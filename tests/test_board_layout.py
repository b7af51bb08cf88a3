"""Keypoint layouts of chessboards, circle grids and ChArUco; board YAML of those types."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import ACIRCLES, CHARUCO, CHESS, CODED

from rgbt.board import Board, BoardError, load_board, pattern_grid_shape, pattern_keypoint_positions, pattern_valid_keys


def test_layouts_and_keys():
    assert pattern_grid_shape(CHESS) == (6, 9) and pattern_grid_shape(CHARUCO) == (5, 7)
    p = pattern_keypoint_positions(CHESS, [0, 1, 9])
    np.testing.assert_allclose(p, [[0.03, 0.03, 0], [0.06, 0.03, 0], [0.03, 0.06, 0]])
    assert np.allclose(CHESS.keypoint_positions([53]), [[0.27, 0.18, 0]])
    np.testing.assert_allclose(pattern_keypoint_positions(ACIRCLES, [0, 1, 4, 5])[:, :2],
                               [[0, 0], [0.04, 0], [0.02, 0.02], [0.06, 0.02]])
    # charuco keys are OpenCV's corner ids, in OpenCV's board frame
    cb = cv2.aruco.CharucoBoard((8, 6), 0.03, 0.022, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    np.testing.assert_allclose(pattern_keypoint_positions(CHARUCO, np.arange(35)), cb.getChessboardCorners(),
                               atol=1e-7)
    with pytest.raises(BoardError, match="key 54"):
        pattern_keypoint_positions(CHESS, [54])
    # corners touching the covered block of a coded board are not detectable
    assert len(pattern_valid_keys(CODED)) == 99 - 25
    assert CHESS.size_m == pytest.approx((0.30, 0.21)) and ACIRCLES.size_m == pytest.approx((0.14, 0.20))


def test_board_yaml_types(tmp_path):
    (tmp_path / "c.yaml").write_text("type: chessboard\nrows: 9\ncols: 11\nsquare_size_m: 0.0505\n"
                                     "hidden_squares: [3, 4, 4, 4]\n")
    b = load_board(tmp_path / "c.yaml")
    assert b.hidden_squares == (3, 4, 4, 4) and b.name == "c"
    (tmp_path / "a.yaml").write_text("type: circles\nrows: 11\ncols: 4\nspacing_m: 0.02\nsymmetric: false\n")
    assert load_board(tmp_path / "a.yaml").symmetric is False
    (tmp_path / "x.yaml").write_text("type: charuco\nrows: 5\ncols: 7\nsquare_size_m: 0.04\nmarker_size_m: 0.03\n"
                                     "dictionary: 5x5_100\n")
    assert load_board(tmp_path / "x.yaml").dictionary == "5x5_100"
    (tmp_path / "bad.yaml").write_text("type: charuco\nrows: 5\ncols: 7\nsquare_size_m: 0.04\nmarker_size_m: 0.03\n")
    with pytest.raises(BoardError, match="dictionary"):
        load_board(tmp_path / "bad.yaml")
    (tmp_path / "bad2.yaml").write_text("type: chessboard\nrows: 5\ncols: 7\nsquare_size_m: 0.04\n"
                                        "hidden_squares: [5, 6, 4, 4]\n")
    with pytest.raises(BoardError, match="hidden_squares"):
        load_board(tmp_path / "bad2.yaml")
    with pytest.raises(BoardError, match="marker_size_m"):
        Board(rows=5, cols=7, type="charuco", square_size_m=0.04, marker_size_m=0.05, dictionary="DICT_4X4_50")
