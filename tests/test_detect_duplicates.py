"""Tag ids seen more than once: the main board is kept."""

from __future__ import annotations

import numpy as np
from helpers import TAG_BOARD as BOARD
from helpers import board_homography, corner_errors, render_board_image, rms_px

from rgbt.detect import detect


def test_duplicate_ids_keep_the_main_board():
    size = (1200, 600)
    left = board_homography(BOARD, size, 900, 1.6, shift=(-300, 0))
    right = board_homography(BOARD, size, 900, 2.2, shift=(300, 40))
    a, ta = render_board_image(BOARD, left, size, blur=0.7)
    b, _ = render_board_image(BOARD, right, size, blur=0.7)
    img = np.minimum(a, b)  # two identical boards in one photo
    d = detect(img, BOARD, camera="rgb")
    n = len(BOARD.tag_ids)
    assert len(d) == n and len(np.unique(d.ids)) == n
    assert d.info["duplicates_dropped"] == n and "more than once" in d.reason
    assert rms_px(corner_errors(d, BOARD, ta)) < 0.1  # the larger (nearer) board wins
    both = detect(img, BOARD, camera="rgb", keep_duplicates=True)
    assert len(both) == 2 * n
