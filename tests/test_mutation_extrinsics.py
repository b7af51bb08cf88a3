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
    # (Two fisheye cameras are not tested: cv2.fisheye.stereoCalibrate raises in OpenCV 5.1, see the report.)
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
