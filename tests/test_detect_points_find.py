"""detect_pattern: point-target Detections (corners (N, 0, 2), the points as centres)."""

from __future__ import annotations

import numpy as np
from helpers import CHESS

from rgbt.detect.points import detect_pattern


def test_detect_pattern_returns_point_detections():
    img, margin = CHESS.render(px_per_m=2000)
    det = detect_pattern(img, CHESS, path="x.png", camera="thermal", info={"flatten": True})
    assert det.corners.shape == (54, 0, 2) and det.centres.shape == (54, 2) and det.is_points
    keys, uv = det.keypoints()
    assert np.array_equal(keys, np.arange(54)) and np.array_equal(uv, det.centres)
    assert det.camera == "thermal" and det.info["flatten"] is True and det.info["method"] == "sb"
    assert det.to_json()["ids"] == list(range(54))
    none = detect_pattern(np.full((100, 100), 90, np.uint8), CHESS)
    assert len(none) == 0 and none.reason
