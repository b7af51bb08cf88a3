"""Rendering and print files: tags where the points say, every board type's image and SVG."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import CHARUCO, CHESS, CIRCLES, CODED

from rgbt.board import Board


@pytest.fixture
def board():
    return Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12,))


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
    found = dict(zip(ids.ravel().tolist(), corners, strict=True))
    err = np.stack([found[int(k)][0] - ((board.tag_points([int(k)])[0, :4, :2] + margin) * ppm - 0.5)
                    for k in board.tag_ids])
    # Every corner within 0.09 px (measured 0.058: cornerSubPix on the 4x-supersampled edges) and no offset of
    # the whole board (measured 1.5e-6 px): a +0.5 px pixel-convention error fails both.
    assert np.abs(err).max() < 0.09
    assert np.abs(err.reshape(-1, 2).mean(axis=0)).max() < 0.01


@pytest.mark.parametrize("board", [CHESS, CODED, CIRCLES, CHARUCO], ids=lambda b: b.type)
def test_render_and_print_files(tmp_path, board):
    img, margin = board.render(px_per_m=2000)
    w, h = board.size_m
    assert img.dtype == np.uint8 and img.shape[1] == int(np.ceil((w + 2 * margin) * 2000))
    svg, png = board.write_print_files(tmp_path / "b", dpi=100)
    text = svg.read_text()
    assert text.startswith("<?xml") and ("<path" in text or "<circle" in text)
    assert png.stat().st_size > 0
