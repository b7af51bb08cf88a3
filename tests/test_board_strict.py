"""Strict board files: every key's type checked with the file and the key named, unknown keys refused."""

from __future__ import annotations

import pytest

from rgbt.board import Board, BoardError, load_board

GOOD = """type: apriltag_grid
family: tag36h11
rows: 5
cols: 7
tag_size_m: 0.08
tag_spacing_m: 0.024
excluded_ids: [12, 22]
"""


def _write(tmp_path, text: str):
    p = tmp_path / "board.yaml"
    p.write_text(text)
    return p


def test_good_file_loads_with_its_values(tmp_path):
    b = load_board(_write(tmp_path, GOOD))
    assert (b.rows, b.cols, b.tag_size_m, b.tag_spacing_m, b.excluded_ids) == (5, 7, 0.08, 0.024, (12, 22))


@pytest.mark.parametrize(("line", "new", "message"), [
    ("rows: 5", "rows: six", r"rows must be an integer, got 'six'"),
    ("rows: 5", "rows: 6.5", r"rows must be an integer, got 6.5"),
    ("rows: 5", "rows: true", r"rows must be an integer, got True"),
    ("tag_size_m: 0.08", "tag_size_m: .nan", r"tag_size_m must be a finite number, got nan"),
    ("tag_size_m: 0.08", "tag_size_m: .inf", r"tag_size_m must be a finite number, got inf"),
    ("tag_size_m: 0.08", "tag_size_m: big", r"tag_size_m must be a number, got 'big'"),
    ("excluded_ids: [12, 22]", "excluded_ids: 12", r"excluded_ids must be a list of integers, got 12"),
    ("excluded_ids: [12, 22]", "excluded_ids: [12, x]", r"excluded_ids entry must be an integer, got 'x'"),
    ("family: tag36h11", "family: 36", r"family must be a string, got 36"),
])
def test_bad_values_name_the_file_and_the_key(tmp_path, line, new, message):
    p = _write(tmp_path, GOOD.replace(line, new))
    with pytest.raises(BoardError, match=message) as e:
        load_board(p)
    assert str(p) in str(e.value)


def test_misspelt_key_is_refused_with_a_suggestion(tmp_path):
    p = _write(tmp_path, GOOD.replace("excluded_ids:", "excluded_id:"))
    with pytest.raises(BoardError, match=r"unknown key 'excluded_id'; did you mean 'excluded_ids'\?") as e:
        load_board(p)
    assert str(p) in str(e.value)


def test_unrelated_unknown_key_lists_the_known_ones(tmp_path):
    with pytest.raises(BoardError, match=r"unknown key 'wavelength_band'; known keys: rows, cols"):
        load_board(_write(tmp_path, GOOD + "wavelength_band: lwir\n"))


def test_documented_extra_keys_are_kept(tmp_path):
    text = "type: charuco\nrows: 5\ncols: 7\nsquare_size_m: 0.04\nmarker_size_m: 0.03\ndictionary: DICT_5X5_100\n"
    b = load_board(_write(tmp_path, text + "legacy_pattern: true\n"))
    assert b.extra == {"legacy_pattern": True}
    with pytest.raises(BoardError, match="legacy_pattern must be true or false, got 'yes please'"):
        load_board(_write(tmp_path, text + "legacy_pattern: yes please\n"))


def test_kalibr_numbers_are_checked(tmp_path):
    p = tmp_path / "aprilgrid.yaml"
    p.write_text("target_type: 'aprilgrid'\ntagCols: 6\ntagRows: six\ntagSize: 0.088\ntagSpacing: 0.3\n")
    with pytest.raises(BoardError, match=r"aprilgrid.yaml: tagRows must be an integer, got 'six'"):
        load_board(p)


def test_round_trip_of_every_board_type_stays_loadable():
    for b in (Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(3,)),
              Board(type="chessboard", rows=6, cols=9, square_size_m=0.03, hidden_squares=(1, 1, 2, 2)),
              Board(type="circles", rows=4, cols=11, spacing_m=0.02, symmetric=False)):
        assert Board.from_dict(b.to_dict()) == b
