"""Evaluation (``rgbt.rig.evaluation``): registration residuals through H(d), the held-out split, error stats."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import facade_pairs

from rgbt.calibration import homography_from_extrinsics
from rgbt.rig.evaluation import error_stats, holdout_split, registration_errors


def test_homography_for_distance_registers_facades_exactly(rig):
    fac = facade_pairs(rig, 3, seed=9, noise_rgb=0.0)
    for p, d in zip(fac, np.linspace(20, 40, 3), strict=True):
        H = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, float(d))
        e = registration_errors(H, rig.rgb, rig.thermal, p.rgb_px, p.thermal_px)
        assert np.abs(e).max() < 1e-5
        # At infinity the error is the parallax f * t_xy / d (t_z/d changes the scale a little too).
        e_inf = registration_errors(homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, None),
                                    rig.rgb, rig.thermal, p.rgb_px, p.thermal_px)
        expected = rig.thermal.K[0, 0] * np.linalg.norm(rig.t[:2]) / d
        assert np.median(np.linalg.norm(e_inf, axis=1)) == pytest.approx(expected, rel=0.15)


def test_holdout_split():
    names = [f"p{i}" for i in range(20)]
    fit, held = holdout_split(names, 0.25, seed=1)
    assert len(held) == 5 and len(fit) == 15 and not set(fit) & set(held)
    assert holdout_split(names, 0.25, seed=1) == (fit, held)
    assert holdout_split(names, 0.0) == (list(range(20)), [])
    assert holdout_split(names[:3], 0.5) == ([0, 1, 2], [])  # keeps 3 pairs for the fit
    with pytest.raises(ValueError, match="holdout"):
        holdout_split(names, 1.0)


def test_error_stats():
    d = np.array([[3.0, 0.0], [0.0, 4.0], [-3.0, 0.0], [0.0, -4.0]])
    s = error_stats(d)
    assert s["rms_x"] == pytest.approx(math.sqrt(4.5)) and s["rms_y"] == pytest.approx(math.sqrt(8))
    assert s["rms"] == pytest.approx(math.sqrt(12.5)) and s["max"] == 4 and s["mean_x"] == 0
    assert error_stats(np.zeros((0, 2))) == {"n_points": 0}
