"""ChArUco: the markers fix the labels, in both polarities."""

from __future__ import annotations

import pytest
from helpers import CHARUCO, label_error, pattern_homography, pattern_view

from rgbt.detect.points import find_charuco


@pytest.mark.parametrize("rot,invert", [(0.0, False), (170.0, False), (-60.0, True)])
def test_charuco(rot, invert):
    ppm = 1500
    img, _ = CHARUCO.render(px_per_m=ppm)
    im, keys, uv = pattern_view(CHARUCO, ppm, pattern_homography(img.shape[::-1], (800, 600), rot, 0.3, 0.45),
                                size=(800, 600), blur=0.8, invert=invert)
    res = find_charuco(im, CHARUCO)
    assert len(res) >= 30
    # the markers fix the labels: no symmetry is needed, even upside down
    assert label_error(CHARUCO, res, keys, uv)[0] < 0.3
