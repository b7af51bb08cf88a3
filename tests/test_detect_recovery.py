"""Recovery of missed tags: from their neighbours, a prediction a cell off, bit-verified reads."""

from __future__ import annotations

import cv2
import numpy as np
from helpers import TAG_BOARD as BOARD
from helpers import board_homography, corner_errors, render_board_image, rms_px

from rgbt.board import Board
from rgbt.detect import backends, detect, detector, recovery
from rgbt.detect.geometry import homographies_from_corners
from rgbt.detect.tags import n_cells


def test_missed_tags_are_recovered_from_their_neighbours(monkeypatch):
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=20)
    img, truth = render_board_image(BOARD, H, size, blur=0.8, noise=1.0)
    orig = detector.decode

    def forgetful(img_u8, board, backend, refine):
        raw = orig(img_u8, board, backend, refine)
        keep = ~np.isin(raw.ids, [6, 13])  # pretend the decoder could not read two tags
        return backends.Raw(raw.ids[keep], raw.corners[keep], raw.rejected, raw.size)

    monkeypatch.setattr(detector, "decode", forgetful)
    d = detect(img, BOARD, camera="rgb")
    assert sorted(d.info["recovered"]) == [6, 13] and len(d) == len(BOARD.tag_ids)
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.06
    assert len(detect(img, BOARD, camera="rgb", recover=False)) == len(BOARD.tag_ids) - 2
    # a blank patch where a tag should be is not "recovered"
    blanked = img.copy()
    q = truth[BOARD.tag_ids.tolist().index(6), :4]
    cv2.fillConvexPoly(blanked, np.round(q).astype(np.int32), 0)
    d2 = detect(blanked, BOARD, camera="rgb")
    assert 6 not in d2.ids.tolist() and 13 in d2.info["recovered"]


def test_a_prediction_a_cell_off_is_replaced_by_the_pattern_match():
    """Near a fisheye's rim a neighbours' prediction can be a cell or more off (the template fit then settles
    one cell off, where the 2-cell border still overlaps): matching the known pattern in the locally
    rectified patch puts it back."""
    kal = Board(rows=3, cols=4, tag_size_m=0.088, tag_spacing_m=0.0264, border_bits=2, id_order="right_to_left")
    size = (800, 600)
    img, truth = render_board_image(kal, board_homography(kal, size, 800, 0.8, rx=35, ry=-20), size, blur=0.9,
                                    noise=1.0)
    k = 5
    q_true = truth[k, :4]
    n = n_cells(kal)
    Hq = homographies_from_corners(q_true[None], n)[0]
    # 1.3 cells to the right, 0.8 cell down, 10% too small: in the tag's own frame
    c = np.array([[0, 0], [n, 0], [n, n], [0, n]], float) * 0.9 + [1.3 + 0.5, 0.8 + 0.5]
    off = cv2.perspectiveTransform(c[None], Hq)[0]
    assert np.abs(off - q_true).max() > 8
    al, score = recovery.align_predicted(img, off[None], kal, [int(kal.tag_ids[k])], True, 0.9)
    assert score[0] > 0.8 and np.abs(al[0] - q_true).max() < 1.0
    # the patch is the same size whatever the quad: a huge or degenerate one gets none
    patch, _ = recovery.rectified_patch(img, off, n)
    assert patch.shape == ((n + 2 * recovery.PATCH_MARGIN) * recovery.PATCH_PPC,) * 2
    assert recovery.rectified_patch(img, off * 1e6, n) is None
    assert recovery.rectified_patch(img, np.full((4, 2), np.nan), n) is None


def test_bit_verified_reads_must_stay_unambiguous():
    """Predicted tags may read up to ~15% of their bits wrong, but only while no other code (any id, any
    rotation) is as close: tag36h11's codes are >= 11 bits apart."""
    book = recovery.code_book("tag36h11")
    assert book.shape == (587, 4, 36)
    bits = book[5, 0].reshape(6, 6).copy()
    assert recovery.nearest_other_code(bits, "tag36h11", 5) >= 11
    flipped = bits.copy().reshape(-1)
    flipped[[0, 7, 20, 33]] ^= True  # four wrong bits: still far nearer tag 5 than anything else
    assert 2 * 4 < recovery.nearest_other_code(flipped.reshape(6, 6), "tag36h11", 5)
    other = book[9, 0].reshape(6, 6)  # another tag where tag 5 should be
    assert recovery.nearest_other_code(other, "tag36h11", 5) == 0
    rotated = np.rot90(bits, 1)  # tag 5 turned by 90 degrees is not tag 5 upright
    assert recovery.nearest_other_code(rotated, "tag36h11", 5) == 0
