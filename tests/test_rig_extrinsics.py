"""Rig extrinsics (``rgbt.rig.extrinsics``) on exact projections: both solvers, outlier pairs, mixed lens models."""

from __future__ import annotations

import cv2
import numpy as np
from helpers import board_pairs, project_view, rot_err_deg

from rgbt.calibration import CameraModel
from rgbt.rig.extrinsics import solve_extrinsics
from rgbt.synthetic import SyntheticRig, make_rig


def test_extrinsics_exact_projections(rig, exact0):
    pairs, _ = exact0
    res = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert rot_err_deg(res.R, rig.R) < 0.02
    assert np.linalg.norm(res.t - rig.t) < 0.5e-3
    assert not res.rejected and res.method in ("stereo", "joint")
    for m in ("stereo", "joint"):
        c = res.candidates[m]
        assert c["available"] and c["check_rms_px"] < 0.3
        assert rot_err_deg(c["R"], rig.R) < 0.02 and np.linalg.norm(c["t_m"] - rig.t) < 0.5e-3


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
    assert all(v > 5 for v in res.rejected.values())
    assert rot_err_deg(res.R, rig.R) < 0.03 and np.linalg.norm(res.t - rig.t) < 1e-3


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
    assert rot_err_deg(res.R, rig.R) < 0.03 and np.linalg.norm(res.t - rig.t) < 1e-3
