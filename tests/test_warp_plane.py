"""RGBTWarp with a plane per call: H(n, d) = K_t (R + t nᵀ/d) K_rgb⁻¹, checked against the exact truth of
rgbt.synthetic_ground's drone scenes (no images rendered: the truth is geometric)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import geometry_rig, rms_of, truth_errors

from rgbt.calibration import Homography, RigCalibration, homography_from_extrinsics
from rgbt.errors import CalibrationError
from rgbt.io.xmp import DroneMetadata
from rgbt.pixels import grid_from_map, grid_from_map_fast
from rgbt.planes import Plane, plane_from_metadata
from rgbt.synthetic_ground import ground_scene
from rgbt.warp import RGBTWarp


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread (as a DataLoader worker; and kind to the shared test machine)."""


@pytest.fixture(scope="module")
def rig():
    return geometry_rig()


@pytest.fixture(scope="module")
def warp(rig):
    return RGBTWarp(rig.calibration(30.0), distance_m=30.0)


def test_the_fronto_parallel_plane_is_the_fixed_geometry(warp):
    fixed, ok_fixed = warp.rgb_sample_points()
    pts, ok = warp.rgb_sample_points(plane=Plane((0, 0, 1), 30.0))
    assert torch.equal(ok, ok_fixed)
    assert float((pts.double() - fixed)[ok].abs().max()) < 2e-3  # float32 per-sample map, float64 fixed one
    rgb = torch.rand(1, 3, 720, 960)
    th = torch.rand(1, 1, 512, 640)
    a, va = warp(rgb, th, return_valid=True)
    b, vb = warp(rgb, th, return_valid=True, plane=Plane((0, 0, 1), 30.0))
    assert torch.equal(va, vb) and float((a - b).abs().max()) < 5e-3  # white noise: |gradient| <= 1 per pixel


def _dji(alt, pitch, roll):
    """The plane rgbt reads from DJI XMP written at DJI's precision (two decimals)."""
    md = DroneMetadata(relative_altitude_m=round(alt, 2), gimbal_pitch_deg=round(pitch, 2),
                       gimbal_roll_deg=round(roll, 2), sources=["test"])
    plane, why = plane_from_metadata(md)
    assert plane is not None, why
    return plane


@pytest.mark.parametrize("alt,pitch,roll,yaw", [(8.0, -30.0, 0.0, 0.0), (10.0, -45.0, 3.0, 120.0),
                                                (12.5, -60.0, -4.0, -35.0), (15.0, -40.0, 0.0, 200.0)])
def test_oblique_drone_views_fixed_30m_is_off_in_the_near_rows_metadata_is_exact(rig, warp, alt, pitch, roll, yaw):
    scene = ground_scene(rig, alt, pitch, roll, yaw, seed=int(alt), render=False)
    h = rig.thermal.image_size[1]
    err_fixed, rows = truth_errors(rig, scene, warp)
    near = rows > 2 * h / 3
    assert near.sum() >= 5 and np.linalg.norm(err_fixed[near], axis=1).max() > 1.0
    err, _ = truth_errors(rig, scene, warp, plane=_dji(alt, pitch, roll))
    assert len(err) >= 20 and rms_of(err) <= 0.3
    assert rms_of(err) < 0.05  # in fact only the two-decimal rounding of the XMP remains


def test_at_15m_and_pitch_minus_30_the_fixed_30m_plane_stays_within_a_pixel(rig, warp):
    """Where the issue's "fixed 30 m is > 1 px off in the near rows at 8-15 m" cannot hold: at 15 m and -30 deg
    the nearest visible ground is about 20 m away, so a 6 cm baseline's parallax against 30 m stays under a pixel
    (scripts/geometry_truth.py: 0.84 px). It holds from -40 deg at 15 m (above) and at 8-12 m for every pitch;
    the metadata plane is exact here as everywhere."""
    scene = ground_scene(rig, 15.0, -30.0, 4.0, seed=15, render=False)
    err_fixed, rows = truth_errors(rig, scene, warp)
    near = rows > 2 * rig.thermal.image_size[1] / 3
    worst = float(np.linalg.norm(err_fixed[near], axis=1).max())
    assert 0.5 < worst < 1.0, worst  # measured 0.83
    err, _ = truth_errors(rig, scene, warp, plane=_dji(15.0, -30.0, 4.0))
    assert rms_of(err) < 0.05


def test_nadir_and_high_views_the_plane_is_exact_too(rig, warp):
    for alt in (20.0, 40.0):
        scene = ground_scene(rig, alt, -90.0, render=False)
        err, _ = truth_errors(rig, scene, warp, plane=_dji(alt, -90.0, 0.0))
        assert rms_of(err) < 0.05


def test_one_plane_per_batch_element(rig, warp):
    planes = [Plane((0, 0.6, 0.8), 12.0), Plane((0, 0, 1), 25.0)]
    rgb = torch.rand(2, 3, 720, 960)
    th = torch.rand(2, 1, 512, 640)
    both, valid = warp(rgb, th, return_valid=True, plane=planes)
    for i, p in enumerate(planes):
        one, v = warp(rgb[i : i + 1], th[i : i + 1], return_valid=True, plane=p)
        assert torch.equal(both[i], one[0]) and torch.equal(valid[i], v[0])
    with pytest.raises(ValueError, match="planes for a batch"):
        warp(rgb, th, plane=planes[:1] * 3)


def test_homography_and_the_plane_at_infinity(rig, warp):
    p = Plane((0.1, 0.5, 0.86), 14.0)
    H = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, p.distance_m, normal=np.array(p.normal))
    assert np.allclose(warp.homography_for_plane(p), H)
    inf = RGBTWarp(rig.calibration(None))
    a, ok_a = inf.rgb_sample_points()
    b, ok_b = warp.rgb_sample_points(plane=Plane((0, 0, 1), math.inf))
    assert torch.equal(ok_a, ok_b) and float((b.double() - a)[ok_a].abs().max()) < 2e-3


def test_a_plane_needs_extrinsics(rig):
    cal = rig.calibration(30.0)
    only_h = RigCalibration(rgb=cal.rgb, thermal=cal.thermal, homography=Homography(cal.homography.H, 30.0))
    with pytest.raises(CalibrationError, match="no extrinsics"):
        RGBTWarp(only_h)(torch.rand(1, 3, 720, 960), torch.rand(1, 1, 512, 640), plane=Plane((0, 0, 1), 9.0))


def test_labels_drawn_on_the_rgb_image_follow_the_plane(rig, warp):
    plane = Plane((0, 0.7, 0.7), 9.0)
    labels = np.repeat(np.arange(720, dtype=np.int64)[:, None] // 10, 960, axis=1)  # one label per 10 RGB rows
    out = warp.warp_labels(labels, "rgb", plane=plane)
    pts, ok = warp.rgb_sample_points(plane=plane)
    expect = torch.floor(pts[..., 1].double() + 0.5).long() // 10
    seen = ok & (pts[..., 1] >= -0.5) & (pts[..., 1] < 719.5)
    assert torch.equal(out[seen], expect[seen])
    assert bool((out[~ok] == 255).all())


def test_the_fast_per_sample_grid_is_the_grid():
    pts = torch.rand(64, 80, 2, dtype=torch.float32) * torch.tensor([1000.0, 700.0]) - 20
    ok = torch.rand(64, 80) > 0.1
    for size, scale in (((1000, 700), (1.0, 1.0)), ((250, 175), (0.25, 0.25)), ((126, 88), (0.125, 0.125))):
        g1, in1 = grid_from_map(pts, ok, size, scale, torch.device("cpu"), torch.float32)
        g2, in2 = grid_from_map_fast(pts, ok, size, scale, torch.device("cpu"), torch.float32)
        assert float((g1 - g2).abs().max()) < 1e-6 and int((in1 != in2).sum()) <= 2  # ties at the border
