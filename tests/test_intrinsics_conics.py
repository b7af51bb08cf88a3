"""Unbiased circle centres (issue 9): the projected circle's area centroid and its derivatives, the correction,
and the calibration targets on a synthetic thermal circle rig with exact truth.

Synthetic rig: 640 x 512 thermal camera, fx = 0.69 of the width, k1 = -0.45 (k2 = 0.2), a 4 x 3 grid of
dark circles on a bright board (diameter 2/3 of the spacing, as the held-out thermal set), boards close
(filling 40-80% of the frame width), blur 1 px, noise. Measured at the time of writing: centroid centres
1.2 px RMS from the projected centres, centroid calibration fx +0.5%; ours 0.01 px RMS, fx +0.01%,
RMS 0.01 px.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from helpers import THERMAL_CIRCLES, circle_rig, circle_views

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.detect import detect
from rgbt.intrinsics import calibrate_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid, unbiased_detections
from rgbt.intrinsics.conics import (
    board_circle_radius,
    circle_centre_corrections,
    polygon_centroids,
    projected_centroids,
)

CAM = CameraModel((640, 512), [[440.0, 0, 321.0], [0, 441.0, 255.0], [0, 0, 1]], [-0.45, 0.2, 1e-3, -1e-3, -0.02])
POSE = (np.array([0.45, -0.35, 0.1]), np.array([-0.13, -0.09, 0.33]))


def test_polygon_centroid_and_jacobian():
    th = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    ell = np.stack([3 + 2 * np.cos(th), -1 + 0.5 * np.sin(th)], axis=1)[None]
    cen, area, _ = polygon_centroids(ell)
    assert np.allclose(cen, [[3, -1]]) and abs(area[0] - math.pi) < 0.01
    rng = np.random.default_rng(0)
    p = ell + rng.normal(0, 0.1, ell.shape)
    _, _, J = polygon_centroids(p, with_jacobian=True)
    k = 17
    for d in range(2):
        q = p.copy()
        q[0, k, d] += 1e-6
        num = (polygon_centroids(q)[0] - polygon_centroids(p)[0])[0] / 1e-6
        assert np.allclose(J[0, :, k, d], num, atol=1e-5)


@pytest.mark.parametrize("model", ["pinhole-radtan", "fisheye"])
def test_centroid_jacobian_matches_finite_differences(model):
    D = CAM.dist_coeffs if model != "fisheye" else np.array([0.1, -0.05, 0.01, 0.0])
    cam = CameraModel(CAM.image_size, CAM.K, D, model=model)
    keys = np.arange(12)
    _c, _cen, _a, J = projected_centroids(THERMAL_CIRCLES, keys, cam, *POSE, 0.03, jacobian=True)
    p0 = np.concatenate([*POSE, [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]], D])

    def f(p):
        c = CameraModel(cam.image_size, [[p[6], 0, p[8]], [0, p[7], p[9]], [0, 0, 1]], p[10:], model=model)
        return projected_centroids(THERMAL_CIRCLES, keys, c, p[:3], p[3:6], 0.03)[1]

    for k in range(len(p0)):
        h = 1e-6 * max(1.0, abs(p0[k]))
        up, dn = p0.copy(), p0.copy()
        up[k] += h
        dn[k] -= h
        num = (f(up) - f(dn)) / (2 * h)
        assert np.allclose(J[..., k], num, atol=1e-4 * max(1.0, np.abs(num).max())), k


def test_correction_matches_a_rasterised_disc():
    """Without distortion the area centroid of the projected disc is that of a finely rasterised mask."""
    cam = CameraModel((640, 512), CAM.K, np.zeros(5))
    R = cv2.Rodrigues(POSE[0])[0]
    corr = circle_centre_corrections(THERMAL_CIRCLES, np.array([5]), cam, R, POSE[1])
    X0 = THERMAL_CIRCLES.keypoint_positions([5])[0]
    ss = 8
    H = cam.K @ np.column_stack([R[:, 0], R[:, 1], POSE[1]])
    u0, v0 = cam.project((R @ X0 + POSE[1])[None])[0]
    grid = (np.mgrid[0:120 * ss, 0:120 * ss][::-1].reshape(2, -1).T + 0.5) / ss - 60 + np.array([u0, v0]) - 0.5
    Hi = np.linalg.inv(H)
    q = np.column_stack([grid, np.ones(len(grid))]) @ Hi.T
    q = q[:, :2] / q[:, 2:]
    inside = np.linalg.norm(q - X0[:2], axis=1) <= 0.03
    raster_centroid = grid[inside].mean(0)
    assert np.linalg.norm((np.array([u0, v0]) - raster_centroid) - corr[0]) < 0.01
    assert np.linalg.norm(corr[0]) > 0.5


def test_radius_from_the_board_file():
    assert board_circle_radius(THERMAL_CIRCLES) == pytest.approx(0.03)
    assert board_circle_radius(Board(rows=3, cols=4, type="circles", spacing_m=0.09)) is None
    with pytest.raises(ValueError, match="does not fit"):
        board_circle_radius(Board(rows=3, cols=4, type="circles", spacing_m=0.09, extra={"circle_diameter_m": 0.1}))


# ------------------------------------------------------------------------------ the synthetic thermal rig
@pytest.fixture(scope="module")
def thermal_rig():
    rig = circle_rig(THERMAL_CIRCLES, seed=0, thermal_ink="cold")
    views, poses = circle_views(rig, THERMAL_CIRCLES, 16, seed=1, fill=(0.4, 0.8))
    dets = [replace(detect(v.thermal, THERMAL_CIRCLES, camera="thermal"), path=f"view_{i:02d}.png")
            for i, v in enumerate(views)]
    return rig, views, dets


def _rms_to_truth(items, views):
    e = []
    for d, v in zip(items, views, strict=True):
        keys, uv = d.keypoints()
        truth = dict(zip(v.thermal_keys.tolist(), v.thermal_uv, strict=True))
        e += [uv[j] - truth[k] for j, k in enumerate(keys.tolist())]
    e = np.asarray(e)
    return float(np.sqrt((e ** 2).sum(axis=1).mean()))


def test_thermal_rig_targets(thermal_rig):
    """Centroid centres are biased (about 1.2 px RMS) and bias the focal length; ours: centres <= 0.05 px RMS
    from the truth, fx within 0.3%, RMS <= 0.2 px, every view used, the radius measured from the images."""
    rig, views, dets = thermal_rig
    assert all(len(d) == 12 for d in dets), [d.reason for d in dets]
    # the labels must match the truth's for a centre-to-truth comparison; the board is symmetric, so
    # the synthetic truth keys are mapped through the detector's choice of labelling per view
    fx = rig.thermal.K[0, 0]
    biased = calibrate_camera(dets, THERMAL_CIRCLES, image_size=(640, 512))
    res = calibrate_circle_grid(dets, THERMAL_CIRCLES, image_size=(640, 512))
    cc = res.camera.extra["circle_centres"]
    centroid_rms = _rms_to_truth(_truth_labels(dets, views), views)
    ours_rms = _rms_to_truth(_truth_labels(unbiased_detections(dets, res, THERMAL_CIRCLES), views), views)
    report = (f"centroids {centroid_rms:.3f} px RMS, fx {biased.camera.K[0, 0] / fx - 1:+.3%}; ours "
              f"{ours_rms:.4f} px RMS, fx {res.camera.K[0, 0] / fx - 1:+.4%}, RMS {res.rms_px:.4f}")
    assert centroid_rms > 0.5 and abs(biased.camera.K[0, 0] / fx - 1) > 0.003, report  # the bias, measured
    assert ours_rms <= 0.05, report
    assert abs(res.camera.K[0, 0] / fx - 1) <= 0.003 and abs(res.camera.K[1, 1] / rig.thermal.K[1, 1] - 1) <= 0.003
    assert res.rms_px <= 0.2 and res.camera.views_used == 16, report
    assert cc["radius_source"] == "board file" and abs(cc["radius_estimated_m"] / 0.03 - 1) < 0.01
    assert [h["step"] for h in cc["history"]] == ["centroids", "corrected 1", "joint 1", "corrected 2", "joint 2"]


def _truth_labels(items, views):
    """Detections relabelled into the synthetic truth's labelling (the detector may pick the 180° one)."""
    out = []
    for d, v in zip(items, views, strict=True):
        truth = dict(zip(v.thermal_keys.tolist(), v.thermal_uv, strict=True))
        keys, uv = d.keypoints()
        flipped = 11 - keys
        err = [np.mean([np.linalg.norm(uv[j] - truth[int(k)]) for j, k in enumerate(kk)]) for kk in (keys, flipped)]
        out.append(d if err[0] <= err[1] else replace(d, ids=flipped))
    return out


def test_radius_estimated_where_the_board_file_has_none(thermal_rig):
    rig, views, dets = thermal_rig
    bare = Board(rows=3, cols=4, type="circles", spacing_m=0.09)
    res = calibrate_circle_grid(dets[:8], bare, image_size=(640, 512))
    cc = res.camera.extra["circle_centres"]
    assert cc["radius_source"].startswith("estimated") and abs(cc["radius_m"] / 0.03 - 1) < 0.01
    assert abs(res.camera.K[0, 0] / rig.thermal.K[0, 0] - 1) <= 0.003


def test_other_boards_pass_through(thermal_rig):
    """For a board that is not a circle grid, calibrate_circle_grid is calibrate_camera."""
    _rig, _views, dets = thermal_rig
    chess = Board(rows=3, cols=4, type="chessboard", square_size_m=0.09)
    items = [(d.ids, d.centres, d.path) for d in dets]
    a = calibrate_circle_grid(items, chess, image_size=(640, 512))
    b = calibrate_camera(items, chess, image_size=(640, 512))
    assert np.array_equal(a.camera.K, b.camera.K) and "circle_centres" not in a.camera.extra


def test_unbiased_detections_keep_their_kind(thermal_rig):
    _rig, _views, dets = thermal_rig
    res = calibrate_circle_grid(dets[:6], THERMAL_CIRCLES, image_size=(640, 512), rounds=0)
    items = [dets[0], (dets[1].ids, dets[1].centres, "b.png"), {"keys": dets[2].ids, "uv": dets[2].centres},
             OSError("unreadable")]
    out = unbiased_detections(items, res, THERMAL_CIRCLES)
    assert out[0].info["centre"] == "unbiased (lens model)" and np.array_equal(out[0].ids, dets[0].ids)
    assert out[1]["path"] == "b.png" and isinstance(out[2], dict) and out[3] is items[3]
    shift = np.linalg.norm(out[0].centres - dets[0].centres, axis=1)
    assert 0.2 < shift.max() < 5
