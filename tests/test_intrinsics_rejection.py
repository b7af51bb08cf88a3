"""Outlier views and corners (rgbt.intrinsics.rejection): dropped with their reasons, the fit recovers."""

from __future__ import annotations

import numpy as np
from helpers import FOCAL_TOL, focal_errors

from rgbt.intrinsics import calibrate_camera


def test_corrupted_view_is_rejected(rig, views_by_camera):
    truth = rig.thermal
    views = list(views_by_camera["thermal"])
    rng = np.random.default_rng(7)
    keys, uv = views[5]
    # Swap which tag is which (a mis-decoded board) in one view.
    tags = np.unique(keys // 5)
    perm = dict(zip(tags, rng.permutation(tags), strict=True))
    bad_keys = np.array([perm[k // 5] * 5 + k % 5 for k in keys])
    views.insert(3, (bad_keys, uv, "corrupted.png"))
    res = calibrate_camera(views, rig.board, image_size=truth.image_size)
    rejected = res.rejected_views
    assert [r.path for r in rejected] == ["corrupted.png"]
    assert rejected[0].status == "rejected" and rejected[0].index == 3
    assert rejected[0].rms_px > 5.0  # under the final model, pose refitted
    assert "off by more than" in rejected[0].reason or "far above the median" in rejected[0].reason
    assert res.camera.views_used == len(views) - 1
    assert np.all(focal_errors(res, truth) < FOCAL_TOL["thermal"])
    assert "corrupted.png" in res.summary()
    assert res.camera.extra["rejected_views"][0]["path"] == "corrupted.png"


def test_noisy_view_is_rejected_by_its_rms(rig, views_by_camera):
    views = list(views_by_camera["thermal"])
    rng = np.random.default_rng(8)
    keys, uv = views[2]
    views[2] = (keys, uv + rng.normal(0, 1.5, uv.shape), "blurred.png")
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["blurred.png"]
    assert 1.5 < res.rejected_views[0].rms_px < 2.6  # ~1.5 * sqrt(2) under the final model
    assert res.rms_px < 0.4


def test_single_bad_corners_are_rejected(rig, views_by_camera):
    views = [(k, uv.copy()) for k, uv in views_by_camera["thermal"]]
    planted = {}
    for vi, (dx, dy) in zip((0, 4, 9), ((6.0, 0.0), (0.0, -5.0), (4.0, 4.0)), strict=True):
        keys, uv = views[vi]
        uv[3] += (dx, dy)
        planted[vi] = int(keys[3])
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    assert not res.rejected_views
    found = {(c.view_index, c.key) for c in res.rejected_corners}
    assert set(planted.items()) <= found
    assert len(found) <= len(planted) + 2  # a few genuine tails at most
    assert all(c.residual_px > 2.0 for c in res.rejected_corners if (c.view_index, c.key) in planted.items())
    for vi in planted:
        assert res.views[vi].n_corners_rejected >= 1
    assert res.rms_px < 0.4
    res_keep = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size, reject_outliers=False)
    assert res_keep.rms_px > res.rms_px + 0.03

