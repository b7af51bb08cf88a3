"""``rgbt.rig.calibrate_rig`` on exact projections: held-out split, every homography's error, the file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import board_pairs, facade_pairs, rot_err_deg

from rgbt.calibration import homography_from_extrinsics, load_calibration, save_calibration
from rgbt.rig.calibrate import calibrate_rig
from rgbt.rig.summary import format_summary
from rgbt.synthetic import make_rig


def _check_rig_result(rig, pairs, facades, max_paper_far=None):
    res = calibrate_rig(pairs, rig.rgb, rig.thermal, rig.board, distance_m=30.0, holdout=0.25, checks=facades)
    cal = res.calibration
    assert set(res.fit_pairs).isdisjoint(res.heldout_pairs) and len(res.heldout_pairs) == round(0.25 * len(pairs))
    assert rot_err_deg(cal.extrinsics.R, rig.R) < 0.03
    assert np.linalg.norm(cal.extrinsics.t_m - rig.t) < 1e-3
    far = cal.errors["checks"]["homography"]["overall"]
    paper_far = cal.errors["checks"]["homography_paper"]["overall"]
    assert far["rms"] < 0.5
    assert paper_far["rms"] > 3.0  # the paper's H_G has no translation of its own: several px off
    reg = cal.errors["registration"]
    assert reg["board_plane"]["overall"]["rms"] < 0.5  # held-out boards through R, t and their own plane
    # At 30 m the near boards are off by their parallax, f * |t| (1/d_board - 1/30) ~ several px.
    assert reg["homography"]["overall"]["rms"] > 2.0
    return res


def test_calibrate_rig_exact_projections(rig, exact0, tmp_path):
    pairs, facades = exact0
    res = _check_rig_result(rig, pairs, facades)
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
    np.testing.assert_allclose(back.homography_for(20.0), homography_from_extrinsics(
        cal.rgb.K, cal.thermal.K, cal.extrinsics.R, cal.extrinsics.t_m, 20.0))
    assert back.errors["checks"]["homography"]["overall"]["rms"] == pytest.approx(
        e["checks"]["homography"]["overall"]["rms"])
    json.loads(path.read_text())
    table = format_summary(back)
    assert "homography (extrinsics, d = 30 m)" in table and "homography_paper (paper eq. 18)" in table
    assert "check scene" in table


def test_calibrate_rig_second_rig():
    rig = make_rig(seed=7, baseline_m=0.03, rgb_size=(2000, 1500), thermal_size=(384, 288))
    _check_rig_result(rig, board_pairs(rig, 16, seed=8), facade_pairs(rig, 4, seed=9))
