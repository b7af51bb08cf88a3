"""Plain-words reasons when nothing or little is found."""

from __future__ import annotations

import cv2
import numpy as np
from helpers import TAG_BOARD as BOARD
from helpers import board_homography, render_board_image

from rgbt.board import Board
from rgbt.detect import detect


def test_no_tags_gives_a_reason():
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur(rng.normal(128, 40, (480, 640)), (0, 0), 2).clip(0, 255).astype(np.uint8)
    d = detect(noise, BOARD)
    assert len(d) == 0 and d.reason.startswith("no board found") and "polarity" in d.reason
    flat = detect(np.full((480, 640), 77, np.uint8), BOARD)
    assert len(flat) == 0 and "contrast" in flat.reason
    assert "0 tags: no board found" in flat.summary()


def test_tags_too_small_or_blurred_or_of_another_board():
    size = (640, 480)
    H = board_homography(BOARD, size, 700, 1.2)
    img, _ = render_board_image(BOARD, H, size, blur=0.8)
    tiny = cv2.resize(img, (64, 48), interpolation=cv2.INTER_AREA)  # about 0.6 px per tag cell
    d = detect(tiny, BOARD)
    assert len(d) == 0 and "too small" in d.reason
    blurred = detect(cv2.GaussianBlur(img, (0, 0), 4.0), BOARD)
    assert len(blurred) == 0 and "blurred" in blurred.reason
    other = Board(rows=4, cols=5, tag_size_m=0.08, tag_spacing_m=0.024, first_id=100)
    wrong = detect(img, other)
    assert len(wrong) == 0 and "not on this board" in wrong.reason and "100–119" in wrong.reason


def test_partly_visible_board_says_how_many_are_missing():
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0)
    img, truth = render_board_image(BOARD, H, size, blur=0.8)
    hidden = img.copy()
    for tid in (12, 13, 17, 18):  # occlude four of the 19 tags
        q = truth[BOARD.tag_ids.tolist().index(tid), :4]
        cv2.fillConvexPoly(hidden, np.round(q).astype(np.int32), 255)
    d = detect(hidden, BOARD, camera="rgb", recover=False)
    assert len(d) == len(BOARD.tag_ids) - 4
    assert d.reason.startswith("found 15 of the about 19 tags")
