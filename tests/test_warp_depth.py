"""RGBTWarp with per-pixel depth (rgbt.depth): two-plane scenes of rgbt.synthetic_ground, exact truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from helpers import geometry_rig, rms_of, truth_errors

from rgbt.errors import GeometryError
from rgbt.planes import Plane
from rgbt.synthetic_ground import covisible, two_plane_scene
from rgbt.warp import RGBTWarp


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread (as a DataLoader worker; and kind to the shared test machine)."""


@pytest.fixture(scope="module")
def rig():
    # an RGB-D camera 5 cm beside a thermal core; small images keep the test quick
    return geometry_rig(seed=1, rgb_size=(640, 480), thermal_size=(320, 256), baseline_m=0.05)


@pytest.fixture(scope="module")
def scene(rig):
    return two_plane_scene(rig, near_m=2.5, far_m=15.0, seed=2, render=False)


@pytest.fixture(scope="module")
def warp(rig):
    return RGBTWarp(rig.calibration(30.0), distance_m=30.0)


def test_no_single_plane_fits_both_surfaces(rig, scene, warp):
    planes = [Plane(tuple(p.normal), p.distance_m) for p in scene.planes]
    planes += [Plane((0, 0, 1), d) for d in (3.0, 4.3, 6.0, 10.0)]  # 4.3 m: about the best compromise
    for p in planes:
        err, _ = truth_errors(rig, scene, warp, plane=p)
        assert rms_of(err) > 2.0, p


def test_depth_registered_to_the_rgb_camera(rig, scene, warp):
    err, _ = truth_errors(rig, scene, warp, depth=scene.depth_mm)
    assert len(err) > 0.75 * len(scene.rgb_uv)  # the rest sit on the panel's edges (occlusion boundaries)
    assert rms_of(err) <= 0.3 and rms_of(err) < 0.01
    # what is valid is what both cameras see: the thermal view behind the panel's edge is not
    _, ok = warp.rgb_sample_points(depth=scene.depth_mm)
    truth = covisible(rig, scene.planes)
    assert (~truth).sum() > 600  # a disoccluded band (~5 px wide) next to the panel
    disagree = (ok.numpy() != truth).mean()
    assert disagree < 0.004  # a pixel or so along the edges
    assert not (ok.numpy() & ~truth).sum() > 0.001 * truth.size  # never claims what the RGB camera cannot see


def test_a_default_depth_and_plane_given_to_the_warp(rig, scene, warp, tmp_path):
    f = tmp_path / "d.png"
    cv2.imwrite(str(f), scene.depth_mm)
    own = RGBTWarp(rig.calibration(30.0), distance_m=30.0, depth=f)
    a, ok_a = own.rgb_sample_points()
    b, ok_b = warp.rgb_sample_points(depth=scene.depth_mm)
    assert torch.equal(ok_a, ok_b) and torch.equal(a, b)
    p = Plane((0, 0.3, 0.95), 6.0)
    c, _ = RGBTWarp(rig.calibration(30.0), plane=p).rgb_sample_points()
    assert torch.equal(c, warp.rgb_sample_points(plane=p)[0])


def test_depth_at_half_resolution_and_in_metres(rig, scene, warp):
    half = cv2.resize(scene.depth_mm, (320, 240), interpolation=cv2.INTER_NEAREST)
    err, _ = truth_errors(rig, scene, warp, depth=half)
    assert rms_of(err) <= 0.3
    metres = scene.depth_mm.astype(np.float32) / 1000
    err_m, _ = truth_errors(rig, scene, warp, depth=torch.from_numpy(metres))
    assert rms_of(err_m) <= 0.3


def test_depth_registered_to_the_thermal_camera(rig, scene):
    warp_t = RGBTWarp(rig.calibration(30.0), distance_m=30.0, depth_camera="thermal")
    err, _ = truth_errors(rig, scene, warp_t, depth=scene.thermal_depth_mm)
    assert len(err) > 0.75 * len(scene.rgb_uv) and rms_of(err) <= 0.3
    _, ok = warp_t.rgb_sample_points(depth=scene.thermal_depth_mm)
    assert (ok.numpy() != covisible(rig, scene.planes)).mean() < 0.004


def test_no_depth_is_not_valid_and_bad_depth_images_are_named(rig, scene, warp):
    d = scene.depth_mm.copy()
    d[:, : d.shape[1] // 3] = 0  # the left third of the RGB image has no depth
    _, ok_full = warp.rgb_sample_points(depth=scene.depth_mm)
    pts, ok = warp.rgb_sample_points(depth=d)
    assert ok.sum() < ok_full.sum() * 0.95
    assert float(pts[..., 0][ok].min()) > d.shape[1] / 3 - 2  # nothing valid samples the depth-less part
    with pytest.raises(GeometryError, match="depth image"):
        warp.rgb_sample_points(depth=np.zeros((100, 300), np.uint16))  # another aspect ratio
    rgb, th = torch.rand(1, 3, 480, 640), torch.rand(1, 1, 256, 320)
    out, valid = warp(rgb, th, return_valid=True, depth=d)
    assert torch.equal(valid[0, 0], ok & warp.valid_mask()[0, 0]) and out.shape == (1, 4, 256, 320)
