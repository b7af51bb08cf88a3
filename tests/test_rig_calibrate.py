"""``rgbt.rig.calibrate_rig`` on exact projections: held-out split, every homography's error, the file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import board_pairs, facade_pairs, rotation_angle_deg

from rgbt.calibration import load_calibration, save_calibration
from rgbt.intrinsics import calibrate_camera
from rgbt.rig import match_keypoints
from rgbt.rig.calibrate import calibrate_rig
from rgbt.rig.summary import format_summary
from rgbt.synthetic import make_rig

# Bounds at ~1.5x the values measured on each rig's fixed seeds (measured: rotation deg, translation mm, far
# check scenes RMS px, held-out boards through their own plane RMS px). The noise is 0.15 px RGB, 0.1 px thermal.
BOUNDS = {
    "rig0": {"rot_deg": 0.0013, "t_mm": 0.031, "far_px": 0.255, "board_plane_px": 0.24},  # 0.00084 0.0206 0.170 0.160
    "rig7": {"rot_deg": 0.0031, "t_mm": 0.12, "far_px": 0.20, "board_plane_px": 0.22},  # 0.00203 0.0816 0.134 0.149
}


def _check_rig_result(rig, pairs, facades, bounds):
    res = calibrate_rig(pairs, rig.rgb, rig.thermal, rig.board, distance_m=30.0, holdout=0.25, checks=facades)
    cal = res.calibration
    assert set(res.fit_pairs).isdisjoint(res.heldout_pairs) and len(res.heldout_pairs) == round(0.25 * len(pairs))
    assert rotation_angle_deg(cal.extrinsics.R, rig.R) < bounds["rot_deg"]
    assert np.linalg.norm(cal.extrinsics.t_m - rig.t) < bounds["t_mm"] * 1e-3
    far = cal.errors["checks"]["homography"]["overall"]
    paper_far = cal.errors["checks"]["homography_paper"]["overall"]
    assert far["rms"] < bounds["far_px"]
    assert paper_far["rms"] > 3.0  # the paper's H_G has no translation of its own: several px off (14.9, 6.3)
    reg = cal.errors["registration"]
    assert reg["board_plane"]["overall"]["rms"] < bounds["board_plane_px"]  # held-out boards, R, t, own plane
    # At 30 m the near boards are off by their parallax, f * |t| (1/d_board - 1/30) ~ several px (8.5, 7.0).
    assert reg["homography"]["overall"]["rms"] > 2.0
    return res


def test_calibrate_rig_exact_projections(rig, exact0, tmp_path):
    pairs, facades = exact0
    res = _check_rig_result(rig, pairs, facades, BOUNDS["rig0"])
    cal = res.calibration
    e = cal.errors
    assert e["evaluated_on"] == "held-out pairs"
    assert {p["pair"] for p in e["registration"]["homography"]["per_pair"]} == set(res.heldout_pairs)
    assert len(e["registration"]["homography_paper"]["dx"]) == e["registration"]["homography_paper"][
        "overall"]["n_points"]
    assert e["board_distance_m"]["min"] > 1.0 and e["board_distance_m"]["max"] < 3.0
    assert cal.homography.distance_m == 30.0 and cal.homography_paper is not None
    # The file round-trips and keeps what the report needs.
    path = save_calibration(cal, tmp_path / "calibration.json")
    back = load_calibration(path)
    np.testing.assert_allclose(back.homography.H, cal.homography.H)
    np.testing.assert_allclose(back.homography_paper.H, cal.homography_paper.H)
    # H(20 m) of the file, derived here by hand: K_t (R + t nᵀ / d) K_rgb⁻¹ for the fronto-parallel plane z = d.
    R, t = back.extrinsics.R, back.extrinsics.t_m
    by_hand = back.thermal.K @ (R + np.outer(t, [0.0, 0.0, 1.0]) / 20.0) @ np.linalg.inv(back.rgb.K)
    H20 = back.homography_for(20.0)
    np.testing.assert_allclose(H20 / H20[2, 2], by_hand / by_hand[2, 2], rtol=1e-9, atol=1e-12)
    assert back.errors["checks"]["homography"]["overall"]["rms"] == pytest.approx(
        e["checks"]["homography"]["overall"]["rms"])
    raw = json.loads(path.read_text())
    np.testing.assert_allclose(raw["extrinsics"]["R"], cal.extrinsics.R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.ravel(raw["extrinsics"]["t_m"]), cal.extrinsics.t_m, rtol=0, atol=1e-12)
    assert raw["homography"]["distance_m"] == 30.0
    table = format_summary(back)
    assert "homography (extrinsics, d = 30 m)" in table and "homography_paper (paper eq. 18)" in table
    assert "check scene" in table


def test_calibrate_rig_second_rig():
    rig = make_rig(seed=7, baseline_m=0.03, rgb_size=(2000, 1500), thermal_size=(384, 288))
    _check_rig_result(rig, board_pairs(rig, 16, seed=8), facade_pairs(rig, 4, seed=9), BOUNDS["rig7"])


def test_calibrate_rig_on_estimated_intrinsics(rig, exact0, views_by_camera, thermal_radtan):
    """The rig on each camera's *own calibration* (24 views, 0.25 px noise), not on the true cameras: the pose
    absorbs some intrinsics error, and registration stays close to what the true cameras give (0.170 / 0.160)."""
    rgb = calibrate_camera(views_by_camera["rgb"], rig.board, image_size=rig.rgb.image_size, name="rgb").camera
    thermal = thermal_radtan.camera
    assert abs(rgb.K[0, 0] - rig.rgb.K[0, 0]) > 0.1 and abs(thermal.K[0, 0] - rig.thermal.K[0, 0]) > 0.1  # 0.63, 0.70

    def again(ps):  # the same detections, undistorted with the estimated lenses
        return [match_keypoints(*p.rgb_all, *p.thermal_all, rgb, thermal, name=p.name) for p in ps]

    pairs, facades = exact0
    cal = calibrate_rig(again(pairs), rgb, thermal, rig.board, distance_m=30.0, checks=again(facades)).calibration
    # ~1.5x the measured values
    assert rotation_angle_deg(cal.extrinsics.R, rig.R) < 0.17  # measured 0.113 deg
    assert np.linalg.norm(cal.extrinsics.t_m - rig.t) < 2.7e-3  # measured 1.78 mm
    assert cal.errors["checks"]["homography"]["overall"]["rms"] < 0.325  # measured 0.217 px
    assert cal.errors["registration"]["board_plane"]["overall"]["rms"] < 0.28  # measured 0.184 px
