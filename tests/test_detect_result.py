"""Detections: keypoints, selection, JSON round trip, point-target layout."""

from __future__ import annotations

import json

import numpy as np

from rgbt.detect import Detections


def test_detections_keypoints_json_roundtrip():
    corners = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2)
    d = Detections(np.array([3, 1]), corners, np.array([[1.0, 2.0], [3.0, 4.0]]), (640, 512), path="a.png",
                   camera="thermal", reason="", info={"scale": np.float64(1.0), "ids": np.array([1, 2])})
    assert len(d) == 2 and not d.is_points
    keys, uv = d.keypoints()
    assert keys.tolist() == [15, 16, 17, 18, 19, 5, 6, 7, 8, 9]
    np.testing.assert_array_equal(uv[:4], corners[0])
    np.testing.assert_array_equal(uv[4], [1.0, 2.0])
    keys4, uv4 = d.keypoints(include_centres=False)
    assert keys4.tolist() == [15, 16, 17, 18, 5, 6, 7, 8] and uv4.shape == (8, 2)
    j = json.loads(json.dumps(d.to_json()))
    assert j["ids"] == [3, 1] and np.asarray(j["corners"]).shape == (2, 4, 2) and j["info"]["ids"] == [1, 2]
    back = Detections.from_json(j)
    np.testing.assert_allclose(back.corners, d.corners)
    assert back.path == "a.png" and back.camera == "thermal" and back.image_size == (640, 512)
    # point targets: corners (N, 0, 2); keys are the ids, JSON carries each point as its "corners"
    p = Detections(np.array([0, 4]), np.zeros((2, 0, 2)), np.array([[5.0, 6.0], [7.0, 8.0]]), (10, 10))
    assert p.is_points and p.keypoints()[0].tolist() == [0, 4]
    assert p.to_json()["corners"] == [[[5.0, 6.0]], [[7.0, 8.0]]]
    assert Detections.from_json(p.to_json()).is_points
    e = Detections.empty((100, 50), path="x.png", reason="nothing")
    assert len(e) == 0 and e.corners.shape == (0, 4, 2) and "nothing" in e.summary()
