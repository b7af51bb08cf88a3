import json
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from rgbt.board import Board, BoardError, load_board
from rgbt.cli import main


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


def test_render_places_tags_where_points_say(board):
    """Rendered tags are detected at the documented pixel positions (OpenCV pixel centres)."""
    ppm = 2000.0
    img, margin = board.render(ppm)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    params = det.getDetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det.setDetectorParameters(params)
    corners, ids, _ = det.detectMarkers(img)
    assert sorted(ids.ravel().tolist()) == board.tag_ids.tolist()
    i = ids.ravel().tolist().index(8)
    expected = (board.tag_points([8])[0, :4, :2] + margin) * ppm - 0.5
    np.testing.assert_allclose(corners[i][0], expected, atol=0.6)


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
    from pathlib import Path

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


def test_board_command_writes_true_scale_svg_and_png(tmp_path, capsys):
    from PIL import Image

    cfg = tmp_path / "b.yaml"
    cfg.write_text("rows: 2\ncols: 3\ntag_size_m: 0.1\ntag_spacing_m: 0.02\n")
    assert main(["board", "--board", str(cfg), "--out", str(tmp_path / "print"), "--dpi", "100"]) == 0
    svg = ET.parse(tmp_path / "print.svg").getroot()
    # pattern 3*100 + 2*20 = 340 mm wide plus a 25 mm margin on each side
    assert svg.attrib["width"] == "390.000mm"
    assert len([e for e in svg.iter() if e.tag.endswith("path")]) == 6
    png = Image.open(tmp_path / "print.png")
    assert png.size[0] == pytest.approx(0.390 / 0.0254 * 100, abs=1)
    assert png.info["dpi"][0] == pytest.approx(100, abs=0.01)
    assert "print.svg" in capsys.readouterr().out


def test_board_command_bad_file_exit_code(tmp_path, capsys):
    assert main(["board", "--board", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
