"""Circle grids as they are photographed (issue 9): big circles, near boards, strong barrel distortion, both
polarities, symmetric and asymmetric grids, clipped boards refused, one labelling for a whole set.

Truth: the synthetic rig's exact poses; a detector measures each circle's *area centroid*, whose exact value
is the centroid of the projected circle boundary (``rgbt.intrinsics.conics``), so the measured points are
held to that, and the centroid bias (centroid - projected centre) is shown to be large.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from helpers import ASYM_CIRCLES, BIG_CIRCLES, THERMAL_CIRCLES, circle_rig, circle_views, true_centroids

from rgbt.board import pattern_symmetries
from rgbt.detect.points import find_circles
from rgbt.detect.points.ellipses import find_ellipses, size_limits
from rgbt.detect.points.labels import consistent_labels
from rgbt.detect.points.lattice import board_lattice, match_board
from rgbt.detect.result import Detections
from rgbt.synthetic import make_rig, rotation_matrix


def _errors(board, res, truth_keys, truth_uv):
    """(errors (M,) px under the best proper symmetry of the board, index of that symmetry)."""
    best = None
    keys, pts = (res.keys, res.points) if hasattr(res, "points") else res.keypoints()
    for j, perm in enumerate(pattern_symmetries(board)):
        inv = np.full(len(perm), -1)
        inv[perm[truth_keys]] = truth_keys
        k = inv[keys]
        if (k < 0).any():
            continue
        e = np.linalg.norm(pts - truth_uv[np.searchsorted(truth_keys, k)], axis=1)
        if best is None or e.max() < best[0].max():
            best = (e, j)
    assert best is not None
    return best


@pytest.fixture(scope="module", params=["hot", "cold"])
def thermal_set(request):
    rig = circle_rig(BIG_CIRCLES, seed=3, thermal_ink=request.param)
    views, poses = circle_views(rig, BIG_CIRCLES, 4, seed=2, fill=(0.45, 0.85))
    return request.param, rig, views, poses


def test_big_circles_near_strong_distortion_both_polarities(thermal_set):
    """Diameter 0.78 of the spacing, k1 = -0.45, the board filling up to 85% of the frame: every grid found
    in the right polarity, every area centroid within 0.06 px of its exact value, while the centroids sit
    up to pixels away from the projected centres (the bias the calibration must remove)."""
    ink, rig, views, poses = thermal_set
    bias = []
    for v, pose in zip(views, poses, strict=True):
        res = find_circles(v.thermal, BIG_CIRCLES)
        assert len(res) == 12, res.reason
        assert res.info["polarity"] == ("bright" if ink == "hot" else "dark")
        assert res.info["centre"] == "area centroid" and res.info["method"] == "ellipse lattice"
        cen = true_centroids(rig, BIG_CIRCLES, "thermal", pose, v.thermal_keys)
        err, _ = _errors(BIG_CIRCLES, res, v.thermal_keys, cen)
        assert err.max() < 0.06, err.round(3)
        bias.append(np.linalg.norm(cen - v.thermal_uv, axis=1))
    assert np.concatenate(bias).max() > 1.0  # measured: about 2 px for the nearest circles


def test_rgb_big_circles_blurred():
    """An RGB camera with barrel distortion and a blurred lens sees the big-circle board close up."""
    rig = make_rig(5, rgb_size=(800, 600), rgb_focal=(0.7, 0.7), rgb_dist=(-0.3, 0.1), board=BIG_CIRCLES,
                   blur_px={"rgb": 1.5})
    rig.supersample["thermal"] = 1  # the thermal image is not looked at here
    views, poses = circle_views(rig, BIG_CIRCLES, 3, seed=4, camera="rgb")
    for v, pose in zip(views, poses, strict=True):
        res = find_circles(v.rgb, BIG_CIRCLES)
        assert len(res) == 12 and res.info["polarity"] == "dark", res.reason
        err, _ = _errors(BIG_CIRCLES, res, v.rgb_keys, true_centroids(rig, BIG_CIRCLES, "rgb", pose, v.rgb_keys))
        assert err.max() < 0.06, err.round(3)


def test_asymmetric_grid_near_and_distorted():
    rig = circle_rig(ASYM_CIRCLES, seed=1)
    views, poses = circle_views(rig, ASYM_CIRCLES, 3, seed=5, fill=(0.35, 0.6))
    assert len(pattern_symmetries(ASYM_CIRCLES)) == 1  # one labelling only
    for v, pose in zip(views, poses, strict=True):
        res = find_circles(v.thermal, ASYM_CIRCLES)
        assert len(res) == 21, res.reason
        err, j = _errors(ASYM_CIRCLES, res, v.thermal_keys,
                         true_centroids(rig, ASYM_CIRCLES, "thermal", pose, v.thermal_keys))
        assert j == 0 and err.max() < 0.06, err.round(3)


def test_partly_clipped_board_refused_with_the_reason():
    rig = circle_rig(THERMAL_CIRCLES, seed=2)
    (R, t), = rig.filling_poses(1, seed=7, fill=(0.6, 0.6), board=THERMAL_CIRCLES, max_tilt_deg=10)
    shifted = (R, t + np.array([0.25, 0.0, 0.0]))  # a column of circles out of the frame, one cut by its edge
    v = rig.render_board_view(shifted, 0, board=THERMAL_CIRCLES)
    assert 0 < len(v.thermal_keys) < 12
    res = find_circles(v.thermal, THERMAL_CIRCLES)
    assert len(res) == 0 and "partly outside the image" in res.reason and "needs 12" in res.reason, res.reason


def test_wrong_board_size_named():
    rig = circle_rig(THERMAL_CIRCLES, seed=2)
    (v,), _ = circle_views(rig, THERMAL_CIRCLES, 1, seed=8, fill=(0.5, 0.6))
    for rows, cols, words in ((3, 3, "but the board file says 3 x 3 = 9"), (3, 5, "of the 5 x 3 grid found")):
        wrong = THERMAL_CIRCLES.__class__(rows=rows, cols=cols, type="circles", spacing_m=0.09)
        res = find_circles(v.thermal, wrong)
        assert len(res) == 0 and words in res.reason, res.reason


def test_blob_size_limits_come_from_the_image():
    lo, hi = size_limits((1080, 1440), 12)
    # a 4 x 3 board filling the frame: spacing ~300 px, circles 0.78 of it: ~43000 px² (OpenCV's default
    # blob maxArea is 5000)
    assert lo <= 10 and hi > math.pi / 4 * (0.78 * 1440 / 4.8) ** 2 * 2


# ---------------------------------------------------------------------------------------------- labels
def _rolled(pose, board, deg):
    """The pose with the board turned by ``deg`` about its own normal (its centre kept)."""
    R, t = pose
    c = np.array([*np.asarray(board.size_m) / 2, 0.0])
    Rn = R @ rotation_matrix(0, 0, math.radians(deg))
    return Rn, t + R @ c - Rn @ c


def test_one_labelling_for_a_set_held_near_90_degrees():
    """Held portrait (roll about 90° ± 25°), the per-image upright rule flips a 4 x 3 grid's labels between
    views; consistent_labels gives every view the same labelling (the same board rotation relative to the
    truth)."""
    board = THERMAL_CIRCLES
    rig = circle_rig(board, seed=4, k1=-0.3, k2=0.1)
    base = rig.filling_poses(6, seed=9, fill=(0.35, 0.45), board=board, roll_deg=0, max_tilt_deg=20)
    dets, truth = [], []
    for i, (pose, roll) in enumerate(zip(base, (65, 80, 88, 95, 105, 115), strict=True)):
        v = rig.render_board_view(_rolled(pose, board, roll), i, board=board)
        res = find_circles(v.thermal, board)
        assert len(res) == 12, (roll, res.reason)
        dets.append(Detections(res.keys, np.zeros((12, 0, 2)), res.points, res.image_size, info=res.info))
        truth.append(v)

    def labellings(ds):
        return [_errors(board, d, v.thermal_keys, v.thermal_uv)[1] for d, v in zip(ds, truth, strict=True)]

    assert len(set(labellings(dets))) == 2  # the upright rule flips near 90°
    fixed = consistent_labels(dets, board)
    assert len(set(labellings(fixed))) == 1
    assert any("relabelled" in d.info.get("labels", "") for d in fixed)
    for d in fixed:  # per-point info follows the keys
        assert len(d.info["circle_area_px"]) == len(d)


# --------------------------------------------------------------------------------------------- lattice
def test_asymmetric_layout_is_a_square_lattice_in_its_neighbour_basis():
    L = board_lattice(ASYM_CIRCLES)
    d = np.abs(L[:, None] - L[None]).sum(axis=2)
    np.fill_diagonal(d, 99)
    assert d.min() == 1 and len(np.unique(L, axis=0)) == len(L)


@pytest.mark.parametrize("board", [BIG_CIRCLES, ASYM_CIRCLES], ids=["symmetric", "asymmetric"])
def test_sheared_lattice_placed_on_the_board(board):
    """A lattice grown in a sheared, rotated, shifted basis still lands on the board's keys (up to a symmetry)."""
    L = board_lattice(board)
    M = np.array([[1, 1], [-1, 0]])  # unimodular: shear + rotation
    grown = {tuple(int(x) for x in p): k for k, p in enumerate(L @ M.T + [5, -3])}
    m = match_board(board, grown)
    assert m.keys is not None
    perms = pattern_symmetries(board, proper_only=False)
    assert any(np.array_equal(p[m.idx], m.keys) for p in perms)
    grown.pop(next(iter(grown)))
    assert match_board(board, grown).keys is None


def test_ellipse_candidates_reject_rings_of_the_other_polarity():
    """Bright discs on a dark plate: the dark pass sees only rings around them, never a circle."""
    img = np.full((200, 300), 40, np.uint8)
    for x in (60, 150, 240):
        cv2.circle(img, (x, 100), 30, 220, -1)
    assert len(find_ellipses(img, True, 3)) == 0 and len(find_ellipses(img, False, 3)) == 3
