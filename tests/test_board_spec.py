"""The board spec: ids and 3D points, loading rgbt, Kalibr and Basalt files, errors that name file and key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rgbt.board import Board, BoardError, load_board
from rgbt.errors import RgbtError


@pytest.fixture
def board():
    return Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12,))


def test_ids_and_points(board):
    assert 12 not in board.tag_ids and len(board.tag_ids) == 34
    P = board.tag_points([0, 8])
    np.testing.assert_allclose(P[0, :, :2], [[0, 0], [0.08, 0], [0.08, 0.08], [0, 0.08], [0.04, 0.04]])
    # tag 8 = row 1, col 1
    np.testing.assert_allclose(P[1, 0, :2], [0.104, 0.104])
    keys = np.array([5 * 8 + 2, 5 * 0 + 4])
    np.testing.assert_allclose(board.keypoint_positions(keys), [P[1, 2], P[0, 4]])
    assert board.size_m == pytest.approx((0.704, 0.496))


def test_kalibr_and_basalt_files_load(tmp_path):
    k = tmp_path / "aprilgrid.yaml"
    k.write_text("target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n")
    b = load_board(k)
    assert (b.rows, b.cols, b.border_bits, b.id_order) == (6, 6, 2, "right_to_left")
    assert b.tag_spacing_m == pytest.approx(0.0264)
    # Kalibr draws tag 0 at the bottom-left with its tags rotated 180° from OpenCV's corner order:
    # with the tags upright, tag 0 is at the top-right (checked on real grids in test_realdata.py).
    assert b.tag_grid_position(0) == (0, 5) and b.tag_grid_position(35) == (5, 0)
    j = tmp_path / "aprilgrid_6x6.json"
    j.write_text(json.dumps({"tagCols": 6, "tagRows": 6, "tagSize": 0.088, "tagSpacing": 0.3}))
    assert load_board(j).tag_size_m == pytest.approx(0.088)


def test_shipped_configs_load():
    root = Path(__file__).resolve().parents[1] / "configs"
    b = load_board(root / "paper_metal_vinyl_board.yaml")
    assert b.family == "tag36h11" and 12 not in b.tag_ids
    assert load_board(root / "kalibr_aprilgrid.yaml").border_bits == 2


@pytest.mark.parametrize(
    "text, needle",
    [
        ("family: tag36h11\nrows: 5\ncols: 7\ntag_spacing_m: 0.02\n", "tag_size_m"),
        ("rows: 5\ncols: 7\ntag_size_m: 0.08\ntag_spacing_m: 0.02\nfamily: tag99h1\n", "tag99h1"),
        ("type: hexagons\nrows: 5\ncols: 7\n", "hexagons"),
        ("rows: [5\n", "not valid YAML"),
        ("target_type: 'aprilgrid'\ntagCols: 6\n", "tagRows"),
    ],
)
def test_bad_board_files_name_the_file_and_key(tmp_path, text, needle):
    p = tmp_path / "myboard.yaml"
    p.write_text(text)
    with pytest.raises(BoardError) as e:
        load_board(p)
    assert "myboard.yaml" in str(e.value) and needle in str(e.value)


def test_missing_board_file(tmp_path):
    with pytest.raises(BoardError, match="nope.yaml"):
        load_board(tmp_path / "nope.yaml")


def test_board_error_is_the_named_error():
    import rgbt.board

    assert rgbt.board.BoardError is BoardError
    assert issubclass(BoardError, RgbtError) and issubclass(BoardError, ValueError)
