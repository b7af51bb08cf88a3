"""Rig extrinsics (rgbt.rig.extrinsics) on 8 noisy exact-projection pairs, tolerances at about 1.5x the values
measured on these seeds: the targeted subset scripts/mutation_check.py runs for that module (fast: one solve
per method, shared by the module's tests)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import board_pairs, rot_err_deg, rotation_angle_deg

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


# --- session 4: the survivors of the mutation check (issue 13) ------------------------------------------------
def _subset(p, n):
    """Pair ``p`` with only its first ``n`` common keypoints (each camera keeps every point it saw)."""
    return PairPoints(p.name, p.keys[:n], p.rgb_px[:n], p.thermal_px[:n], p.rgb_und[:n], p.thermal_und[:n],
                      rgb_all=p.rgb_all, thermal_all=p.thermal_all)


@pytest.mark.parametrize("extra", [[0.004, -0.002, 0.003, 0.001], [0.004, -0.002, 0.003, 0.001, 0.01, -0.02]],
                         ids=["thin-prism-12", "tilted-14"])
def test_stereo_keeps_thin_prism_and_tilt_terms(extra):
    # a 12- or 14-coefficient lens (OpenCV's thin-prism s1..s4 and tilt taux, tauy) goes into stereoCalibrate whole;
    # it used to be cut to 8 coefficients, which biased the stereo pose to 0.036 deg / 1.13 mm (12) and 0.128 deg /
    # 8.6 mm (14) while the joint solver, through the full model, stayed at 0.002 deg / 0.065 mm
    from rgbt.calibration import CameraModel
    from rgbt.synthetic import SyntheticRig

    base = make_rig(seed=2)
    d = np.r_[base.thermal.dist_coeffs[:5], 0.0, 0.0, 0.0, extra]
    th = CameraModel(base.thermal.image_size, base.thermal.K, d, model="pinhole-rational")
    rig = SyntheticRig(base.rgb, th, base.R, base.t, board=base.board)
    s = solve_extrinsics(board_pairs(rig, 6, seed=7), rig.rgb, rig.thermal, rig.board, method="stereo")
    # measured 0.0019 deg, 0.060 mm (both)
    assert rotation_angle_deg(s.R, rig.R) < 0.0028 and np.linalg.norm(s.t - rig.t) < 0.09e-3


def test_stereo_takes_views_of_an_odd_number_of_points(solved, fisheye_rig):
    # OpenCV reads (N, 1, 3) / (1, N, 3) point arrays; views of 45 common points (an odd count) in both branches
    rig, pairs, _ = solved
    s = solve_extrinsics([_subset(p, 45) for p in pairs[:4]], rig.rgb, rig.thermal, rig.board, method="stereo")
    # measured 0.0061 deg, 0.237 mm (the first 45 points: 9 tags in one corner of the board)
    assert rotation_angle_deg(s.R, rig.R) < 0.0093 and np.linalg.norm(s.t - rig.t) < 0.36e-3
    frig, fpairs = fisheye_rig
    f = solve_extrinsics([_subset(p, 45) for p in fpairs[:4]], frig.rgb, frig.thermal, frig.board, method="stereo")
    assert rotation_angle_deg(f.R, frig.R) < 0.0116 and np.linalg.norm(f.t - frig.t) < 0.39e-3  # 0.0077 deg, 0.259 mm


def test_stereo_needs_a_view_with_four_common_points(solved):
    # every camera saw the whole board (the poses exist) but the pairs share 3 points: stereoCalibrate cannot run
    rig, pairs, _ = solved
    three = [_subset(p, 3) for p in pairs[:6]]
    with pytest.raises(RigError, match=r"no extrinsics solver could run.*no pair has 4 or more common points"):
        solve_extrinsics(three, rig.rgb, rig.thermal, rig.board, method="stereo")
    # one pair with all its common points: stereo fits on all six, but the cross-validation fold that holds that
    # pair out has none left, so the candidate is unavailable (and says why) and auto keeps the joint solver;
    # 6 pairs make 3 folds (min(4, 6 // 2))
    r = solve_extrinsics([pairs[0], *three[1:]], rig.rgb, rig.thermal, rig.board)
    assert r.candidates["stereo"] == {"available": False,
                                      "why": "no pair has 4 or more common points (on a cross-validation fold)"}
    assert r.method == "joint" and r.candidates["joint"]["check_on"] == "3-fold cross-validation"
    assert rotation_angle_deg(r.R, rig.R) < 0.00077 and np.linalg.norm(r.t - rig.t) < 0.06e-3  # 0.00051 deg, 0.040 mm


def test_cross_validation_folds_hold_each_pair_out_once(solved, monkeypatch):
    # 10 inlier pairs: 4 folds (min(4, 10 // 2)) of a fixed shuffle (numpy default_rng(0)); every fold's fit sees
    # exactly the other pairs, so no pair scores a fit it took part in. The solvers are replaced by the true pose
    # (this test is about which pairs each fit gets, not about the solvers).
    import rgbt.rig.extrinsics as ext

    rig, _, _ = solved
    pairs = board_pairs(rig, 10, seed=11)
    calls = []

    def fit(m, subset, *args):
        calls.append((m, [pp.name for pp in subset]))
        return rig.R, rig.t, {}

    monkeypatch.setattr(ext, "_fit", fit)
    r = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    names = [p.name for p in pairs]
    held = np.array_split(np.random.default_rng(0).permutation(10), 4)
    folds = [[n for i, n in enumerate(names) if i not in set(h)] for h in held]
    assert calls == [("stereo", names), *(("stereo", f) for f in folds), *(("joint", f) for f in folds)]
    assert all(c["check_on"] == "4-fold cross-validation" for c in r.candidates.values())


def test_the_robust_stage_fit_is_the_joint_candidate(solved, monkeypatch):
    # on clean pairs the robust stage refines once on every pair and the joint candidate is that fit (not refitted)
    import rgbt.rig.extrinsics as ext

    rig, pairs, _ = solved
    real, calls = ext._joint_refine, []

    def counted(subset, *args, **kw):
        calls.append(len(subset))
        return real(subset, *args, **kw)

    monkeypatch.setattr(ext, "_joint_refine", counted)
    r = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method="joint")
    assert calls == [8] and r.method == "joint"

    # when the robust stage's last fit was on another set than the final inliers, the joint candidate is refitted
    # on the inliers (here: that fit is replaced by a pose 0.05 deg off, which the refit must not keep)
    real_robust = ext._robust_rig_pose
    bad = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(0.05)]))[0] @ rig.R

    def robust(*args):
        R, t, info, inl, e, refined_on = real_robust(*args)
        refined_on = refined_on.copy()
        refined_on[0] = not refined_on[0]
        return bad, t, info, inl, e, refined_on

    monkeypatch.setattr(ext, "_robust_rig_pose", robust)
    calls.clear()
    r = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board, method="joint")
    assert calls == [8, 8] and rotation_angle_deg(r.R, rig.R) < 0.001  # measured 0.00064 deg (as without the swap)


def test_progress_bars_only_when_asked(solved, capsys):
    rig, pairs, _ = solved
    solve_extrinsics(pairs[:3], rig.rgb, rig.thermal, rig.board, method="joint")
    assert capsys.readouterr().err == ""
    solve_extrinsics(pairs[:3], rig.rgb, rig.thermal, rig.board, method="joint", progress=True)
    err = capsys.readouterr().err
    assert "board poses" in err and "rig pose" in err


def test_joint_refine_moves_the_board_poses_and_the_rig(solved):
    # noise-free pairs, every board pose 0.3 deg / 5 mm and the rig 0.2 deg / 2 mm off: the joint solver must
    # move all of them back to the truth (a wrong Jacobian column for the board poses leaves them where they were)
    from rgbt.rig.extrinsics import _joint_refine
    from rgbt.rig.poses import _pair_pose

    rig, _, _ = solved
    pairs = board_pairs(rig, 4, seed=3, noise_rgb=0.0, noise_thermal=0.0)
    truth = rig.board_poses(4, seed=3)
    poses = []
    for k, p in enumerate(pairs):
        pp = _pair_pose(p, rig.rgb, rig.thermal, rig.board)
        pp.R_rgb = cv2.Rodrigues(np.array([np.radians(0.3), 0.0, 0.0]) * (1, -1, 1, -1)[k])[0] @ truth[k][0]
        pp.t_rgb = truth[k][1] + [0.005, -0.003, 0.004]
        poses.append(pp)
    R0 = cv2.Rodrigues(np.array([0.0, np.radians(0.2), 0.0]))[0] @ rig.R
    R, t, info = _joint_refine(poses, rig.rgb, rig.thermal, R0, rig.t + [0.002, 0.0, 0.0])
    # measured |R - R_true| 1e-16, |t - t_true| 2e-16 m, fit RMS 1.2e-13 / 8e-14 px: the exact minimum (no noise)
    assert np.abs(R - rig.R).max() < 1e-9 and np.linalg.norm(t - rig.t) < 1e-9
    assert info["fit_rms_rgb_px"] < 1e-9 and info["fit_rms_thermal_px"] < 1e-9


# _robust_rig_pose's inlier rule on exact numbers: the pairs' prediction errors come from tables instead of the
# solver, so each threshold is met at its documented value. Hypothesis i is the rig pose (I, (i, 0, 0)); a fit on
# a set of pairs returns (I, (1000 + bitmask, 0, 0)), whose errors are ``after[bitmask]``.
class _Pose:
    def __init__(self, i):
        self.i, self.R_rgb, self.t_rgb, self.R_th, self.t_th = i, np.eye(3), np.zeros(3), np.eye(3), np.r_[i, 0., 0.]


def _robust(monkeypatch, hyp_rows, after, outlier_px):
    import rgbt.rig.extrinsics as ext

    calls = []

    def predict(pp, thermal, R, t):
        k = int(round(t[0]))
        return hyp_rows[k][pp.i] if k < 1000 else after[k - 1000][pp.i]

    def refine(subset, rgb, thermal, R, t):
        calls.append(([pp.i for pp in subset], int(round(t[0]))))
        return np.eye(3), np.r_[1000 + sum(1 << pp.i for pp in subset), 0.0, 0.0], {"n": len(subset)}

    monkeypatch.setattr(ext, "_predict_rms", predict)
    monkeypatch.setattr(ext, "_joint_refine", refine)
    out = ext._robust_rig_pose([_Pose(i) for i in range(len(hyp_rows))], None, None, outlier_px)
    return calls, out


def test_robust_stage_thresholds(monkeypatch):
    # hypothesis 2 has the least median error (0.3; every other row 5, while every column's median is 5, so the
    # columns' medians would pick hypothesis 0); its inliers: error <= max(2 * 0.5, 3 * 0.3) = 1.0, pair 3 exactly
    # on it. After the fit on pairs 0-3: error <= max(0.5, 3 * median(0.1, 0.1, 0.2, 0.5) = 0.45), pair 3 exactly at
    # 0.5, pair 4 (2.0) out: the same set, so one refinement
    rows = [[5.0] * 5 for _ in range(5)]
    rows[2] = [0.1, 0.2, 0.3, 1.0, 1.2]
    calls, (R, t, info, inl, e, refined_on) = _robust(monkeypatch, rows, {0b01111: [0.1, 0.1, 0.2, 0.5, 2.0]}, 0.5)
    assert calls == [([0, 1, 2, 3], 2)]
    assert inl.tolist() == [True] * 4 + [False] and refined_on.tolist() == inl.tolist()
    assert e.tolist() == [0.1, 0.1, 0.2, 0.5, 2.0] and t[0] == 1000 + 0b01111 and info == {"n": 4}


def test_robust_stage_median_rule(monkeypatch):
    # outlier_px 0.01: the median term decides. All inliers at first; after the fit on all, median 0.2: pair 4 at
    # 0.7 > 3 * 0.2 is dropped (it would stay under 4 * 0.2); after the fit on pairs 0-3 nothing changes
    rows = [[0.1] * 5 for _ in range(5)]
    after = {0b11111: [0.1, 0.1, 0.2, 0.35, 0.7], 0b01111: [0.1, 0.1, 0.1, 0.1, 0.7]}
    calls, (_, _, _, inl, e, _) = _robust(monkeypatch, rows, after, 0.01)
    assert calls == [([0, 1, 2, 3, 4], 0), ([0, 1, 2, 3], 1000 + 0b11111)]
    assert inl.tolist() == [True] * 4 + [False] and e.tolist() == after[0b01111]


def test_robust_stage_stops_after_four_refinements(monkeypatch):
    # a set that never settles (pair 4 is out after the fit on all, back in after the fit without it): four
    # refinements, then the last fit's pose with the inliers it selected (so refined_on differs from them)
    rows = [[0.1] * 5 for _ in range(5)]
    after = {0b11111: [0.1, 0.1, 0.1, 0.1, 0.6], 0b01111: [0.1, 0.1, 0.1, 0.1, 0.4]}
    calls, (_, t, _, inl, e, refined_on) = _robust(monkeypatch, rows, after, 0.5)
    assert [c[0] for c in calls] == [[0, 1, 2, 3, 4], [0, 1, 2, 3]] * 2
    assert t[0] == 1000 + 0b01111 and inl.all() and refined_on.tolist() == [True] * 4 + [False]
    assert e.tolist() == after[0b01111]
