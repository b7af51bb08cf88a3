"""Circle grids, symmetric and asymmetric, dark and bright; failure reasons."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ACIRCLES, CIRCLES, label_error, pattern_homography, pattern_view, upright

from rgbt.detect.points import find_circles


@pytest.mark.parametrize("board", [CIRCLES, ACIRCLES], ids=["symmetric", "asymmetric"])
@pytest.mark.parametrize("rot,invert", [(10.0, False), (172.0, False), (-80.0, True)])
def test_circle_grids(board, rot, invert):
    ppm = 1500
    img, _ = board.render(px_per_m=ppm)
    im, keys, uv = pattern_view(board, ppm, pattern_homography(img.shape[::-1], (800, 600), rot, 0.3, 0.45),
                                size=(800, 600), blur=0.8, invert=invert)
    res = find_circles(im, board)
    assert len(res) == len(keys) and res.info["polarity"] == ("bright" if invert else "dark")
    err = label_error(board, res, keys, uv)
    assert min(err) < 0.15 and upright(board, res) > 0 or len(err) == 1 and err[0] < 0.15


def test_circles_failure_reason():
    res = find_circles(np.full((200, 300), 200, np.uint8), CIRCLES)
    assert len(res) == 0 and "no circle-like blobs" in res.reason
    img, _ = CIRCLES.render(px_per_m=1500)
    res = find_circles(img[:, : img.shape[1] // 2].copy(), CIRCLES)
    assert len(res) == 0 and "needs 54" in res.reason
