"""Chessboards: exact corners, upright labels in both cameras, partial and coded boards, failure reasons.

Boards are rendered with ``Board.render`` and warped with known homographies, so the true pixel of every
keypoint is known. Labels are checked against the truth up to the board's own symmetries, and the symmetry
the detector picks must be the upright one (the same in both cameras of a rig).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import CHESS, CODED, label_error, pattern_homography, pattern_view, upright

from rgbt.board import Board, pattern_keypoint_positions
from rgbt.detect.points import find_chessboard


def test_rendered_chessboard_corners_are_exact():
    img, margin = CHESS.render(px_per_m=3000)
    res = find_chessboard(img, CHESS)
    assert res.info["method"] == "sb" and len(res) == 54 and not res.reason
    truth = (CHESS.keypoint_positions(res.keys)[:, :2] + margin) * 3000 - 0.5
    assert np.abs(res.points - truth).max() < 0.06


@pytest.mark.parametrize("rot", [12.0, 168.0, -95.0])
def test_warped_chessboard_accuracy_and_upright_labels(rot):
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    H = pattern_homography(img.shape[::-1], (640, 480), rot, 0.35, 1.3)
    im, keys, uv = pattern_view(CHESS, ppm, H)
    res = find_chessboard(im, CHESS)
    assert len(res) == 54
    err = label_error(CHESS, res, keys, uv)
    assert min(err) < 0.1
    # the labels chosen are those whose x axis points to the image's right
    assert upright(CHESS, res) > 0
    # and they are the truth whenever the board itself was not turned past 90 degrees
    assert (err[0] < 0.1) == (abs(rot) < 90)


def test_180_degree_turn_gives_the_same_labels_in_two_cameras():
    """A rig sees one pose in both cameras: with the board upside down, both relabel it the same way."""
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    rgb, keys, uv_rgb = pattern_view(CHESS, ppm, pattern_homography(img.shape[::-1], (640, 480), 178, 0.2, 1.5))
    th, _, uv_th = pattern_view(CHESS, ppm, pattern_homography(img.shape[::-1], (320, 256), 176, 0.25, 0.7, (5, -3)),
                                size=(320, 256), blur=1.5, noise=3, invert=True, contrast=0.4)
    a, b = find_chessboard(rgb, CHESS), find_chessboard(th, CHESS)
    assert len(a) == 54 and len(b) == 54
    # the true correspondence: truth index -> detected label, must agree between the cameras
    ia = np.argmin(np.linalg.norm(a.points[:, None] - uv_rgb[None], axis=2), axis=1)
    ib = np.argmin(np.linalg.norm(b.points[:, None] - uv_th[None], axis=2), axis=1)
    assert np.array_equal(keys[ia], keys[ib])


def test_mirrored_image_still_gets_front_facing_labels():
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    im, _, _ = pattern_view(CHESS, ppm, pattern_homography(img.shape[::-1], (640, 480), 10, 0.2, 1.5))
    res = find_chessboard(np.ascontiguousarray(im[:, ::-1]), CHESS)
    X = pattern_keypoint_positions(CHESS, res.keys)[:, :2]
    H, _ = cv2.findHomography(X, res.points, 0)
    J = H[:2, :2] - np.outer(cv2.perspectiveTransform(X.mean(0)[None, None], H)[0, 0], H[2, :2])
    assert np.linalg.det(J) > 0


@pytest.mark.parametrize("shift", [(260.0, 0.0), (0.0, 210.0), (-250.0, -60.0)])
def test_partial_chessboard_gets_true_labels(shift):
    """The board runs off the image: the grid grower finds the visible part, and the board edge in
    sight fixes which part it is."""
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    im, keys, uv = pattern_view(CHESS, ppm, pattern_homography(img.shape[::-1], (640, 480), 8, 0.2, 2.1, shift))
    res = find_chessboard(im, CHESS)
    inside = ((uv > 3) & (uv < np.array([636, 476]))).all(axis=1)
    assert res.info["method"] == "grid" and res.info["partial"] and not res.info["offset_ambiguous"]
    assert len(res) >= inside.sum() - 2 and len(res) < 54
    assert label_error(CHESS, res, keys, uv)[0] < 0.1


@pytest.mark.parametrize("rot", [15.0, 165.0])
def test_coded_board_low_resolution_thermal(rot):
    """A checkerboard with a covered block (MRT-style coded target) in a noisy 382x288 frame,
    low contrast, squares ~12 px: the covered block fixes where the lattice sits."""
    ppm = 400
    img, _ = CODED.render(px_per_m=ppm)
    H = pattern_homography(img.shape[::-1], (382, 288), rot, 0.5, 0.6)
    im, keys, uv = pattern_view(CODED, ppm, H, size=(382, 288), blur=1.2, noise=4, contrast=0.25, invert=True)
    res = find_chessboard(im, CODED)
    assert len(res) >= 0.9 * len(keys)
    err = label_error(CODED, res, keys, uv)
    assert min(err) < 0.35 and upright(CODED, res) > 0


def test_chessboard_failure_reasons():
    blank = np.full((240, 320), 128, np.uint8)
    res = find_chessboard(blank, CHESS)
    assert len(res) == 0 and "no checkerboard corners" in res.reason and "contrast" in res.reason
    big = Board(rows=3, cols=4, type="chessboard", square_size_m=0.03)
    img, _ = CHESS.render(px_per_m=1000)
    res = find_chessboard(img, big)
    assert len(res) == 0 and "does not fit" in res.reason and "inner corners" in res.reason
