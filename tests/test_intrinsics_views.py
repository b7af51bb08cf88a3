"""Gathering views (rgbt.intrinsics.views): keys of any board, skipped views and why, inputs of every kind."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import board_poses, focal_errors

from rgbt.board import Board
from rgbt.detect import Detections
from rgbt.intrinsics import IntrinsicsError, TooFewViewsError, calibrate_camera
from rgbt.io import ImageReadError


def test_chessboard_keys_work_too(rig):
    """The solver only sees keys: a chessboard (key = corner index) calibrates like a tag board."""
    board = Board(rows=7, cols=10, type="chessboard", square_size_m=0.06)
    n = 70
    cam = rig.thermal
    rng = np.random.default_rng(12)
    views = []
    for R, t in board_poses(cam, board, 24, rng):
        keys = np.arange(n)
        X = board.keypoint_positions(keys) @ R.T + t
        uv = cam.project(X)
        back = cam.undistort_points(uv, to_normalized=True)
        inside = ((uv >= 4).all(axis=1) & (uv[:, 0] <= cam.width - 5) & (uv[:, 1] <= cam.height - 5)
                  & (np.linalg.norm(back - X[:, :2] / X[:, 2:3], axis=1) < 1e-6))
        if inside.sum() >= 8:
            views.append((keys[inside], uv[inside] + rng.normal(0, 0.2, (int(inside.sum()), 2))))
    keys, uv = views[0]
    first_row = keys < 10
    views.append((np.r_[keys[first_row], 999], np.r_[uv[first_row], [[10.0, 10.0]]], "row.png"))
    res = calibrate_camera(views, board, image_size=cam.image_size)
    # A small board: the focal length is known less well, but within its own error bars.
    assert abs(res.camera.K[0, 0] - cam.K[0, 0]) < 3 * res.std["fx"]
    assert res.std["fx"] < 0.005 * cam.K[0, 0]
    assert np.all(focal_errors(res, cam) < 0.006)
    assert res.rms_px < 0.35
    assert "all points lie on one line" in res.views[-1].reason  # key 999 (not on the board) was ignored


def test_skipped_views_give_reasons(rig, views_by_camera):
    views = list(views_by_camera["thermal"][:8])
    keys, uv = views[0]
    row_tags = [int(i) for i in rig.board.tag_ids[: rig.board.cols]]  # the top row: one line of tags
    sel = np.isin(keys // 5, row_tags)
    views += [(keys[:5], uv[:5], "five.png"), (keys[sel], uv[sel], "row.png"),
              (np.zeros(0, int), np.zeros((0, 2)), "empty.png"), ImageReadError("broken.png: cannot decode image")]
    assert sel.sum() >= 8
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    reasons = {r.label: r.reason for r in res.rejected_views}
    assert "only 5 points" in reasons["five.png"]
    assert "on one line" in reasons["row.png"]
    assert "no tags" in reasons["empty.png"]
    assert "unreadable" in reasons["broken.png"]
    assert res.camera.views_used == 8
    assert all(r.status == "skipped" for r in res.rejected_views)


def test_too_few_views_error_says_why(rig, views_by_camera):
    good = list(views_by_camera["thermal"][:3])
    keys, uv = good[0]
    views = good + [(keys[:6], uv[:6], "a/few.png"), (np.zeros(0, int), np.zeros((0, 2)), "a/blank.png"),
                    ImageReadError("a/bad.png: cannot decode image")]
    with pytest.raises(TooFewViewsError) as e:
        calibrate_camera(views, rig.board, image_size=rig.thermal.image_size, name="thermal camera (a)")
    msg = str(e.value)
    assert msg.startswith("thermal camera (a): only 3 usable views of 6 (need at least 4)")
    assert "few.png" in msg and "too few points" in msg
    assert "blank.png" in msg and "no tags" in msg
    assert "unreadable: cannot decode image: bad.png" in msg and msg.count("bad.png") == 1  # the file named once
    assert isinstance(e.value, ValueError)


def test_plain_inputs_need_an_image_size(rig, views_by_camera):
    with pytest.raises(IntrinsicsError, match="image_size"):
        calibrate_camera(views_by_camera["thermal"], rig.board)
    with pytest.raises(IntrinsicsError, match="unknown camera model"):
        calibrate_camera(views_by_camera["thermal"], rig.board, model="pinhole", image_size=(640, 512))


def _detections(keys, uv, path, image_size):
    """A real ``rgbt.detect.Detections`` holding the view's whole tags (key = 5 id + k, corners k = 0..3; the
    centre, which calibrate_camera leaves out by default, as the corners' mean)."""
    at = {int(k): p for k, p in zip(keys, uv, strict=True)}
    full = [i for i in np.unique(keys // 5) if all(5 * i + k in at for k in range(4))]
    corners = np.array([[at[5 * i + k] for k in range(4)] for i in full])
    return Detections(np.array(full), corners, corners.mean(axis=1), image_size, path=path, camera="thermal")


def test_detection_objects_and_size_mismatch(rig, views_by_camera):
    dets = [_detections(k, uv, f"/data/th/v{i:02d}.png", (640, 512)) for i, (k, uv) in
            enumerate(views_by_camera["thermal"][:10])]
    assert sum(len(d) for d in dets) == 316  # whole tags in these views (4 to 48 per view)
    res = calibrate_camera(dets, rig.board)
    # The same calibration as from the plain (keys, px) of those tags.
    plain = calibrate_camera([d.keypoints(include_centres=False) for d in dets], rig.board, image_size=(640, 512))
    np.testing.assert_allclose(res.camera.K, plain.camera.K, rtol=1e-9)
    assert res.camera.image_size == (640, 512)
    assert res.name == "thermal camera (/data/th)"
    assert res.view_paths[0] == "/data/th/v00.png"
    dets[4] = _detections(*views_by_camera["thermal"][4], "/data/th/odd.png", (320, 256))
    with pytest.raises(IntrinsicsError, match=r"different sizes.*640x512: v00.png.*320x256: odd.png"):
        calibrate_camera(dets, rig.board)

