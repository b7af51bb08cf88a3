"""Rig extrinsics (rgbt.rig.extrinsics) on 8 noisy exact-projection pairs, tolerances at about 1.5x the values
measured on these seeds: the targeted subset scripts/mutation_check.py runs for that module (fast: one solve
per method, shared by the module's tests)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import board_pairs, rot_err_deg

from rgbt.errors import RigError
from rgbt.rig.correspondences import PairPoints
from rgbt.rig.extrinsics import solve_extrinsics
from rgbt.synthetic import make_rig


@pytest.fixture(scope="module")
def solved():
    rig = make_rig(seed=0)
    pairs = board_pairs(rig, 8, seed=3)  # 0.25 px RGB / thermal noise
    out = {m: solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method=m) for m in ("joint", "stereo")}
    out["check"] = solve_extrinsics(pairs[:6], rig.rgb, rig.thermal, rig.board, check=pairs[6:])
    return rig, pairs, out


def test_joint_and_stereo_recover_the_rig(solved):
    rig, pairs, out = solved
    j, s = out["joint"], out["stereo"]
    # measured: rotation 0.00064 / 0.00067 deg, translation 0.029 / 0.025 mm, joint 3 iterations
    assert rot_err_deg(j.R, rig.R) < 0.001 and np.linalg.norm(j.t - rig.t) < 0.045e-3
    assert rot_err_deg(s.R, rig.R) < 0.001 and np.linalg.norm(s.t - rig.t) < 0.04e-3
    assert j.method == "joint" and s.method == "stereo" and set(j.candidates) == {"joint"}
    c = j.candidates["joint"]
    # measured: fit RMS 0.213 px (RGB) and 0.141 px (thermal): about the 0.25 px noise of each camera
    # (each camera's own residuals: a wrong split between the RGB and thermal parts moves these)
    assert c["fit_rms_rgb_px"] == pytest.approx(0.2127, rel=0.02) and c["fit_rms_thermal_px"] == pytest.approx(
        0.1415, rel=0.02)
    assert 1 <= c["iterations"] <= 4  # measured 3 (a wrong Jacobian takes more, or stops early)
    assert c["check_on"] == "fitted pairs" and 0.1 < c["check_rms_px"] < 0.2  # measured 0.1416
    assert not j.rejected and j.inliers == [p.name for p in pairs] and not j.skipped
    # every pair's prediction error and its distance to the board centre (by hand from the true pose)
    assert set(j.pair_rms_px) == {p.name for p in pairs} and max(j.pair_rms_px.values()) < 0.25
    centre = np.array([*np.asarray(rig.board.size_m) / 2, 0.0])
    for (R, t), p in zip(rig.board_poses(8, seed=3), pairs, strict=True):
        assert j.board_distance_m[p.name] == pytest.approx(np.linalg.norm(R @ centre + t), abs=2e-3)
    e = j.extrinsics()
    np.testing.assert_array_equal(e.R, j.R)
    assert e.extra == {"method": "joint", "pairs_used": 8, "pairs_rejected": []}


def test_auto_with_check_pairs_picks_the_better_predictor(solved):
    rig, pairs, out = solved
    r = out["check"]
    assert set(r.candidates) == {"stereo", "joint"}
    cands = r.candidates
    assert all(c["available"] and c["check_on"] == "check pairs" for c in cands.values())
    best = min(cands, key=lambda m: cands[m]["check_rms_px"])
    assert r.method == best and r.R is cands[best]["R"]
    assert all(c["check_rms_px"] < 0.2 for c in cands.values())  # measured ~0.14
    assert rot_err_deg(r.R, rig.R) < 0.002 and r.inliers == [p.name for p in pairs[:6]]
    assert set(r.pair_rms_px) == {p.name for p in pairs[:6]}


def test_bad_inputs(solved):
    rig, pairs, _ = solved
    with pytest.raises(ValueError, match="unknown extrinsics method"):
        solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method="best")
    p = pairs[0]
    few = PairPoints("few", p.keys[:3], p.rgb_px[:3], p.thermal_px[:3], p.rgb_und[:3], p.thermal_und[:3])
    with pytest.raises(RigError, match=r"4 or more keypoints.*\(skipped: few\)"):
        solve_extrinsics([few], rig.rgb, rig.thermal, rig.board)
    r = solve_extrinsics([few, *pairs[:3]], rig.rgb, rig.thermal, rig.board, method="joint")
    assert list(r.skipped) == ["few"] and r.inliers == [q.name for q in pairs[:3]]


def test_mixed_and_rational_lens_models():
    # a fisheye thermal lens beside a pinhole RGB: stereoCalibrate cannot mix them (the candidate says so), the
    # joint solver can; a rational thermal model goes through stereoCalibrate with CALIB_RATIONAL_MODEL.
    # (two fisheye cameras: test_two_fisheye_cameras)
    from rgbt.calibration import CameraModel
    from rgbt.synthetic import SyntheticRig

    base = make_rig(seed=2)
    th = CameraModel(base.thermal.image_size, base.thermal.K, [-0.05, 0.01, 0.0, 0.0], model="fisheye")
    rig = SyntheticRig(base.rgb, th, base.R, base.t, board=base.board)
    pairs = board_pairs(rig, 4, seed=7)
    with pytest.raises(RigError, match="no extrinsics solver could run"):
        solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method="stereo")
    r = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert r.method == "joint" and r.candidates["stereo"] == {
        "available": False, "why": "cv2.stereoCalibrate cannot mix pinhole-radtan and fisheye models"}
    assert r.candidates["joint"]["check_on"] == "fitted pairs"  # 4 pairs: too few for cross-validation folds
    assert rot_err_deg(r.R, rig.R) < 0.0016 and np.linalg.norm(r.t - rig.t) < 0.08e-3  # measured 0.0011 deg, 0.054 mm
    d = np.r_[base.thermal.dist_coeffs[:5], 0.01, 0.0, 0.0]
    rat = CameraModel(base.thermal.image_size, base.thermal.K, d, model="pinhole-rational")
    rig2 = SyntheticRig(base.rgb, rat, base.R, base.t, board=base.board)
    s = solve_extrinsics(board_pairs(rig2, 4, seed=7), rig2.rgb, rig2.thermal, rig2.board, method="stereo")
    assert rot_err_deg(s.R, rig2.R) < 0.0012 and np.linalg.norm(s.t - rig2.t) < 0.09e-3  # measured 0.0008, 0.060 mm


def test_stereo_takes_views_of_exactly_four_points(solved):
    # views with 4 common points (the least a pose needs) still go into stereoCalibrate
    rig, pairs, _ = solved
    four = [PairPoints(p.name, p.keys[:4], p.rgb_px[:4], p.thermal_px[:4], p.rgb_und[:4], p.thermal_und[:4],
                       rgb_all=p.rgb_all, thermal_all=p.thermal_all) for p in pairs[:4]]
    r = solve_extrinsics(four, rig.rgb, rig.thermal, rig.board, method="stereo")
    assert r.method == "stereo" and r.candidates["stereo"]["available"]
    assert rot_err_deg(r.R, rig.R) < 0.03 and np.linalg.norm(r.t - rig.t) < 1.2e-3  # measured 0.020 deg, 0.78 mm


@pytest.fixture(scope="module")
def fisheye_rig():
    from rgbt.calibration import CameraModel
    from rgbt.synthetic import SyntheticRig

    base = make_rig(seed=0)
    rgb = CameraModel(base.rgb.image_size, base.rgb.K, [-0.03, 0.005, 0.0, 0.0], model="fisheye")
    th = CameraModel(base.thermal.image_size, base.thermal.K, [-0.05, 0.01, 0.0, 0.0], model="fisheye")
    rig = SyntheticRig(rgb, th, base.R, base.t, board=base.board)
    return rig, board_pairs(rig, 8, seed=3)


def test_two_fisheye_cameras(fisheye_rig):
    # cv2.fisheye.stereoCalibrate of OpenCV 5.1 needs the same number of points in every view (opencv#21748):
    # the views (130..240 common points) go in as interleaved equal-size parts. It used to raise cv2.error.
    rig, pairs = fisheye_rig
    s = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method="stereo")
    assert s.method == "stereo" and s.candidates["stereo"]["available"]
    assert rot_err_deg(s.R, rig.R) < 0.0023 and np.linalg.norm(s.t - rig.t) < 0.051e-3  # measured 0.0015 deg, 0.034 mm
    r = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert set(r.candidates) == {"stereo", "joint"} and all(c["available"] for c in r.candidates.values())
    assert all(c["check_on"] == "4-fold cross-validation" and c["check_rms_px"] < 0.21  # measured 0.143 both
               for c in r.candidates.values())
    assert rot_err_deg(r.R, rig.R) < 0.0027 and np.linalg.norm(r.t - rig.t) < 0.051e-3  # measured <= 0.0018, 0.034 mm


def test_two_fisheye_cameras_fall_back_to_joint(fisheye_rig):
    # 4-point views: OpenCV's fisheye stereo fails on them (an assertion in its pose start); the candidate says
    # why and "auto" keeps the joint solver instead of crashing; "stereo" alone is a RigError naming the failure
    rig, pairs = fisheye_rig
    four = [PairPoints(p.name, p.keys[:4], p.rgb_px[:4], p.thermal_px[:4], p.rgb_und[:4], p.thermal_und[:4],
                       rgb_all=p.rgb_all, thermal_all=p.thermal_all) for p in pairs[:4]]
    r = solve_extrinsics(four, rig.rgb, rig.thermal, rig.board)
    st = r.candidates["stereo"]
    assert r.method == "joint" and not st["available"] and st["why"].startswith("cv2.fisheye.stereoCalibrate failed:")
    assert rot_err_deg(r.R, rig.R) < 0.0056 and np.linalg.norm(r.t - rig.t) < 0.135e-3  # measured 0.0037 deg, 0.090 mm
    with pytest.raises(RigError, match="no extrinsics solver could run.*fisheye.stereoCalibrate failed"):
        solve_extrinsics(four, rig.rgb, rig.thermal, rig.board, method="stereo")


def test_equal_size_views_are_interleaved_parts():
    from rgbt.rig.extrinsics import _equal_size_views

    def view(n, base):
        X = np.arange(base, base + n, dtype=float)[:, None] * np.ones(3)
        return X, X[:, :2] + 0.5, X[:, :2] - 0.5

    # smallest view 45: parts of 45 keep 45 + 90 + 90 = 225 of 235 points (22 would keep 220, 20 keep 220)
    parts = _equal_size_views([view(45, 0), view(100, 1000), view(90, 2000)])
    assert [len(p[0]) for p in parts] == [45] * 5
    assert np.array_equal(parts[1][0][:3, 0], [1000, 1002, 1004]) and np.array_equal(parts[2][0][:3, 0], [1001, 1003,
                                                                                                           1005])
    for X, a, b in parts:  # the three arrays stay aligned
        np.testing.assert_array_equal(a, X[:, :2] + 0.5)
        np.testing.assert_array_equal(b, X[:, :2] - 0.5)
    # a smallest view of 60 beside 90-point views: parts of 30 (or 20) keep 60 + 3 * 90 = 330 points, of 60 only 240
    parts = _equal_size_views([view(60, 0), *(view(90, 1000 * k) for k in (1, 2, 3))])
    assert {len(p[0]) for p in parts} == {30} and len(parts) == 2 + 3 * 3
    assert len(_equal_size_views([view(10, 0), view(39, 100)])) == 1 + 3  # below 20 points: never split further
    # parts of exactly 20 (the least) keep all 160 points of 40 + 60 + 60; parts of 40 only 120
    parts = _equal_size_views([view(40, 0), view(60, 1000), view(60, 2000)])
    assert {len(p[0]) for p in parts} == {20} and len(parts) == 2 + 3 + 3
    # never larger than the smallest view (every view keeps a part), though parts of 21 would keep more points here
    parts = _equal_size_views([view(20, 0), *(view(21, 100 * k) for k in range(1, 22))])
    assert {len(p[0]) for p in parts} == {20} and len(parts) == 22
