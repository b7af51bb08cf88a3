"""Corner refinement against exact truth: every method, refine_corners on its own, degenerate quads."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import DEGENERATE_QUADS, board_homography, corner_errors, render_board_image, rms_px
from helpers import TAG_BOARD as BOARD

from rgbt.detect import detect, refine_corners
from rgbt.detect.geometry import MAX_BLUR_PX


def test_refinement_methods_against_truth():
    """The decoder's own corners are biased ~0.5 px toward the tag centre; every refinement fixes most of it."""
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=-25, ry=30, rz=-12)
    img, truth = render_board_image(BOARD, H, size, blur=1.0, noise=1.5)
    res = {m: rms_px(corner_errors(detect(img, BOARD, camera="rgb", refine=m), BOARD, truth))
           for m in ("none", "subpix", "edges", "template", "auto", "apriltag")}
    assert res["none"] > 0.3
    assert res["edges"] < 0.06 and res["template"] < 0.06 and res["auto"] < 0.06
    assert res["subpix"] < res["none"] and res["apriltag"] < res["none"]
    # refine_corners on its own, from the decoder's corners
    d = detect(img, BOARD, camera="rgb", refine="none")
    c, ctr, info = refine_corners(img, d.corners, d.ids, BOARD, method="edges")
    assert info["methods"] == {"edges": len(d)} and 0.3 < info["blur_px"] < 2.0
    k = np.searchsorted(BOARD.tag_ids, d.ids)
    assert rms_px((c - truth[k, :4]).reshape(-1, 2)) < 0.06
    with pytest.raises(ValueError, match="unknown corner refinement"):
        detect(img, BOARD, refine="magic")


def test_refine_corners_leaves_degenerate_quads_unrefined():
    size = (800, 600)
    img, truth = render_board_image(BOARD, board_homography(BOARD, size, 900, 1.0, rx=20), size, blur=0.8, noise=1.0)
    q = np.concatenate([truth[:2, :4], np.stack(list(DEGENERATE_QUADS.values()))])
    ids = np.concatenate([BOARD.tag_ids[:2], np.full(len(DEGENERATE_QUADS), BOARD.tag_ids[2])])
    for method in ("auto", "edges", "template", "subpix"):
        c, ctr, info = refine_corners(img, q + 0.7, ids, BOARD, method=method)
        assert rms_px((c[:2] - truth[:2, :4]).reshape(-1, 2)) < (0.5 if method == "subpix" else 0.1), method
        np.testing.assert_array_equal(c[2:], q[2:] + 0.7)
        assert len(info["degenerate"]) == len(DEGENERATE_QUADS) and np.isfinite(ctr[:2]).all()
        # an absurd blur guess is clipped (profiles and model grids keep their bounded size)
        c, _, info = refine_corners(img, q + 0.7, ids, BOARD, method=method, sigma_px=1e9)
        assert np.isfinite(c[:2]).all() and info.get("blur_px", 0.0) <= MAX_BLUR_PX
