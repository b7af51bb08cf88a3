"""rgbt.score: the registration score drops for a wrong plane or a shift, and the residual shift is found."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import geometry_rig

from rgbt.calibration import Homography, RigCalibration
from rgbt.planes import Plane
from rgbt.score import registration_score
from rgbt.synthetic_ground import ground_scene
from rgbt.warp import RGBTWarp


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread (as a DataLoader worker; and kind to the shared test machine)."""


@pytest.fixture(scope="module")
def setup():
    rig = geometry_rig(rgb_size=(800, 600), thermal_size=(320, 256))
    scene = ground_scene(rig, 9.0, -45.0, 2.0, 30.0, seed=5)
    cal = rig.calibration(30.0)
    plane = Plane(tuple(scene.planes[0].normal), scene.planes[0].distance_m)
    rgb = torch.from_numpy(scene.rgb).permute(2, 0, 1)[None].float() / 255
    th = torch.from_numpy(scene.thermal)[None, None].float() / 255
    return cal, plane, rgb, th


def _shifted_warp(cal, warp, plane, dx, dy):
    """A warp whose RGB output is moved by (dx, dy) output pixels: H' = T(dx, dy) H(n, d)."""
    T = np.array([[1.0, 0, dx], [0, 1.0, dy], [0, 0, 1.0]])
    H = T @ warp.homography_for_plane(plane)
    return RGBTWarp(RigCalibration(rgb=cal.rgb, thermal=cal.thermal, homography=Homography(H, plane.distance_m)))


def test_right_plane_scores_high_wrong_distance_and_shift_score_lower(setup):
    cal, plane, rgb, th = setup
    warp = RGBTWarp(cal, distance_m=30.0)
    img, valid = warp(rgb, th, return_valid=True, plane=plane)
    good = registration_score(img[0], valid[0])
    assert good.score > 0.8 and max(abs(v) for v in good.shift_px) < 0.2
    wrong, v2 = warp(rgb, th, return_valid=True, plane=Plane(plane.normal, plane.distance_m * 0.4))
    assert registration_score(wrong[0], v2[0]).score < good.score - 0.1
    img3, v3 = _shifted_warp(cal, warp, plane, 2.0, 0.0)(rgb, th, return_valid=True)
    shifted = registration_score(img3[0], v3[0])
    assert shifted.score < good.score - 0.1
    assert shifted.best_score > shifted.score


@pytest.mark.parametrize("dx,dy", [(2.0, 0.0), (0.0, -2.0), (1.4, 0.7), (-0.6, 2.3)])
def test_the_residual_shift_is_found_within_a_third_of_a_pixel(setup, dx, dy):
    cal, plane, rgb, th = setup
    warp = RGBTWarp(cal, distance_m=30.0)
    img, valid = _shifted_warp(cal, warp, plane, dx, dy)(rgb, th, return_valid=True)
    r = registration_score(img[0], valid[0])
    assert math.hypot(r.shift_px[0] - dx, r.shift_px[1] - dy) <= 0.3, r
    assert r.to_meta()["shift_px"] == list(r.shift_px)


def test_polarity_and_edge_cases():
    rng = np.random.default_rng(0)
    base = torch.from_numpy(np.kron(rng.uniform(0, 1, (16, 20)), np.ones((8, 8)))).float()
    img = torch.stack([base, base, base, 1 - base])  # thermal inverted: the edges still line up
    r = registration_score(img)
    assert r.score > 0.95 and r.shift_px == pytest.approx((0.0, 0.0), abs=0.05)
    flat = torch.zeros(4, 64, 64)
    assert math.isnan(registration_score(flat).score)
    none_valid = registration_score(img, torch.zeros(1, 128, 160, dtype=torch.bool))
    assert math.isnan(none_valid.score) and none_valid.pixels == 0
    quick = registration_score(img, search=False)
    assert quick.shift_px == (0.0, 0.0) and quick.best_score == quick.score
    with pytest.raises(ValueError):
        registration_score(torch.zeros(1, 8, 8))
