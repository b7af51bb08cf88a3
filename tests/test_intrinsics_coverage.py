"""Coverage of the frame (rgbt.intrinsics.coverage) and the warnings it gives (rgbt.intrinsics.report)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import board_poses, observe

from rgbt.intrinsics import calibrate_camera, image_coverage


def test_coverage_grid_and_corners():
    cov = image_coverage(np.array([[0.0, 0.0], [639.0, 511.0], [320.0, 256.0]]), (640, 512), grid=(8, 6))
    assert cov.cells.shape == (6, 8) and cov.cells.sum() == 3
    assert cov.corners_reached == {"top-left": True, "top-right": False, "bottom-left": False, "bottom-right": True}
    assert cov.fraction == pytest.approx(3 / 48)
    assert cov.max_radius_fraction == pytest.approx(1.0, abs=0.01)


def test_board_kept_in_the_centre_warns_about_corners(rig):
    cam = rig.thermal
    rng = np.random.default_rng(11)
    aims = [(rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)) for _ in range(12)]
    views = []
    for p in board_poses(cam, rig.board, 12, rng, distance=(2.2, 2.6), max_tilt_deg=30, aims=aims):
        views.append(observe(cam, rig.board, p, rng, 0.25))
    res = calibrate_camera(views, rig.board, image_size=cam.image_size)
    assert set(res.coverage.missing_corners) == {"top-left", "top-right", "bottom-left", "bottom-right"}
    text = " ".join(res.warnings)
    assert "never reached any corner of the frame" in text and "distortion there is a guess" in text
    assert "% of a 8x6 grid" in text
    assert res.camera.extra["coverage"]["corners_reached"]["top-left"] is False


def test_few_views_warn(rig, views_by_camera):
    res = calibrate_camera(views_by_camera["thermal"][:6], rig.board, image_size=rig.thermal.image_size)
    assert any("only 6 views were used" in w for w in res.warnings)
    assert "warning: only 6 views" in res.summary()

