"""Rig extrinsics (``rgbt.rig.extrinsics``) on exact projections: both solvers, outlier pairs, mixed lens models."""

from __future__ import annotations

import cv2
import numpy as np
from helpers import board_pairs, project_view, rotation_angle_deg

from rgbt.calibration import CameraModel
from rgbt.rig.extrinsics import solve_extrinsics
from rgbt.synthetic import SyntheticRig, make_rig


def test_extrinsics_exact_projections(rig, exact0):
    pairs, _ = exact0
    res = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    # Bounds at ~1.5x the values measured on these fixed seeds (a planted 0.015 deg or 0.8 mm bias fails).
    assert rotation_angle_deg(res.R, rig.R) < 0.0007  # measured 0.00045 deg
    assert np.linalg.norm(res.t - rig.t) < 0.010e-3  # measured 0.0069 mm
    assert not res.rejected and res.method in ("stereo", "joint")
    # measured: stereo 0.00041 deg / 0.0092 mm, joint 0.00045 deg / 0.0069 mm
    for m, rot, t_mm in (("stereo", 0.0006, 0.014), ("joint", 0.0007, 0.010)):
        c = res.candidates[m]
        assert c["available"] and c["check_rms_px"] < 0.21  # measured 0.1405 (0.1 px thermal noise)
        assert rotation_angle_deg(c["R"], rig.R) < rot and np.linalg.norm(c["t_m"] - rig.t) < t_mm * 1e-3


def test_extrinsics_rejects_outlier_pairs(rig):
    pairs = board_pairs(rig, 14, seed=5)
    rng = np.random.default_rng(6)
    # Two pairs whose thermal frame was taken after the rig (or board) moved: 3 cm and 1 degree off.
    R_bad = cv2.Rodrigues(np.array([0.0, 0.0175, 0.0]))[0] @ rig.R
    for j, (Rb, tb) in zip((2, 9), rig.board_poses(14, seed=5)[2:10:7], strict=True):
        pairs[j] = project_view(rig, rig.board, Rb, tb, rng, name=pairs[j].name, thermal_R=R_bad,
                                thermal_t=rig.t + [0.03, 0.0, 0.0])
    res = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert sorted(res.rejected) == ["view_002", "view_009"]
    assert all(v > 5 for v in res.rejected.values())  # measured 22.8 and 23.2 px
    assert rotation_angle_deg(res.R, rig.R) < 0.0015  # measured 0.0010 deg
    assert np.linalg.norm(res.t - rig.t) < 0.028e-3  # measured 0.018 mm


def test_extrinsics_mixed_lens_models():
    """A fisheye thermal lens beside a pinhole RGB: stereoCalibrate cannot mix them, the joint solver can."""
    base = make_rig(seed=2)
    f = base.thermal.K[0, 0]
    th = CameraModel(base.thermal.image_size, base.thermal.K, [-0.05, 0.01, 0.0, 0.0], model="fisheye")
    rig = SyntheticRig(base.rgb, th, base.R, base.t, board=base.board)
    assert f > 0
    pairs = board_pairs(rig, 12, seed=7)
    res = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert res.method == "joint" and not res.candidates["stereo"]["available"]
    assert rotation_angle_deg(res.R, rig.R) < 0.0016  # measured 0.00104 deg
    assert np.linalg.norm(res.t - rig.t) < 0.05e-3  # measured 0.033 mm
