"""Correspondences (``rgbt.rig.correspondences``): keypoints intersected by key, each side undistorted."""

from __future__ import annotations

import numpy as np

from rgbt.rig.correspondences import match_keypoints


def test_match_keypoints_intersects_and_undistorts(rig):
    kr = np.array([7, 3, 5, 9])
    ur = np.array([[100.0, 200], [300, 400], [500, 600], [700, 800]])
    kt = np.array([5, 3, 11])
    ut = np.array([[50.0, 60], [70, 80], [90, 100]])
    p = match_keypoints(kr, ur, kt, ut, rig.rgb, rig.thermal, name="p")
    assert p.keys.tolist() == [3, 5]
    np.testing.assert_allclose(p.rgb_px, [[300, 400], [500, 600]])
    np.testing.assert_allclose(p.thermal_px, [[70, 80], [50, 60]])
    np.testing.assert_allclose(p.rgb_und, rig.rgb.undistort_points(p.rgb_px))
    np.testing.assert_allclose(rig.thermal.distort_points(p.thermal_und), p.thermal_px, atol=1e-6)
    assert len(p.rgb_all[0]) == 4 and len(p.thermal_all[0]) == 3
