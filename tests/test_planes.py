"""rgbt.planes: DJI's gimbal conventions, ground and laser-range planes in the RGB camera frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import realdata_path

from rgbt.io.xmp import DroneMetadata, read_drone_metadata
from rgbt.planes import (
    GeometryError,
    Plane,
    as_plane,
    camera_rotation,
    fixed_plane,
    ground_plane,
    lrf_plane,
    parse_normal,
    plane_from_metadata,
)
from rgbt.synthetic_ground import gimbal_camera_axes


def test_nadir_is_the_fronto_parallel_plane_at_the_height():
    p = ground_plane(30.0, -90.0)
    assert np.allclose(p.normal, (0, 0, 1), atol=1e-12) and p.distance_m == 30.0 and p.source == "metadata:ground"
    assert p.axis_distance_m == pytest.approx(30.0)


def test_oblique_pitch_tilts_the_normal_towards_the_image_bottom():
    p = ground_plane(25.63, -42.5)
    a = math.radians(42.5)
    assert np.allclose(p.normal, (0, math.cos(a), math.sin(a)))  # lower image rows are nearer
    assert p.axis_distance_m == pytest.approx(25.63 / math.sin(a))
    # the horizon (pitch 0) and above give no ground plane
    for pitch in (0.0, 10.0):
        with pytest.raises(GeometryError, match="horizon"):
            ground_plane(20.0, pitch)
    with pytest.raises(GeometryError, match="not above"):
        ground_plane(-1.0, -60.0)


def test_roll_sign_right_side_down_brings_the_right_of_the_image_nearer():
    p = ground_plane(20.0, -60.0, roll_deg=10.0)
    assert p.normal[0] > 0
    # the camera's right side is turned down: a ray to the right of the image meets the ground sooner
    ray_r, ray_l = np.array([0.3, 0, 1.0]), np.array([-0.3, 0, 1.0])
    assert p.distance_m / (ray_r @ p.normal) < p.distance_m / (ray_l @ p.normal)


def test_yaw_does_not_change_the_ground_plane_and_the_two_derivations_agree():
    for yaw, pitch, roll in [(0, -30, 0), (123.4, -45, 5), (-170, -75, -12), (45, -89.9, 30)]:
        R = camera_rotation(yaw, pitch, roll)
        assert np.allclose(R, gimbal_camera_axes(yaw, pitch, roll), atol=1e-12)  # rgbt.synthetic_ground's own
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.allclose(R[:, 2], [math.cos(math.radians(pitch)) * math.cos(math.radians(yaw)),
                                     math.cos(math.radians(pitch)) * math.sin(math.radians(yaw)),
                                     -math.sin(math.radians(pitch))])  # optical axis in NED
        assert np.allclose(ground_plane(10, pitch, roll).normal, R.T @ [0, 0, 1])  # down, seen from the camera


def test_laser_range_plane_passes_through_the_ranged_point():
    p = lrf_plane(40.0, -30.0)
    assert p.source == "metadata:lrf"
    assert np.dot(p.normal, [0, 0, 40.0]) == pytest.approx(p.distance_m)  # the point r (0, 0, 1) is on it
    assert p.axis_distance_m == pytest.approx(40.0)
    with pytest.raises(GeometryError):
        lrf_plane(0.0, -30.0)


def test_plane_from_metadata_prefers_a_valid_laser_range_and_says_why_not():
    md = DroneMetadata(relative_altitude_m=30.0, gimbal_pitch_deg=-60.0, lrf_status="Normal",
                       lrf_target_distance_m=20.0, sources=["a.jpg"])
    p, why = plane_from_metadata(md)
    assert p.source == "metadata:lrf" and p.axis_distance_m == pytest.approx(20.0) and why == ""
    md.lrf_status = "TooFar"
    p, _ = plane_from_metadata(md)
    assert p.source == "metadata:ground" and p.distance_m == 30.0
    p, why = plane_from_metadata(DroneMetadata(gimbal_pitch_deg=-60.0, sources=["a.jpg"]))
    assert p is None and "RelativeAltitude" in why
    p, why = plane_from_metadata(DroneMetadata(relative_altitude_m=30.0, sources=["a.jpg"]))
    assert p is None and "GimbalPitchDegree" in why
    p, why = plane_from_metadata(DroneMetadata(relative_altitude_m=30.0, gimbal_pitch_deg=5.0, sources=["a.jpg"]))
    assert p is None and "horizon" in why


M2EA = realdata_path("m2ea_dji_irmapper", "M2EA_IR.JPG")


@pytest.mark.skipif(M2EA is None, reason="shared real data (m2ea_dji_irmapper/M2EA_IR.JPG) not found; "
                    "set RGBT_REALDATA")
def test_the_m2ea_file_gives_its_ground_plane():
    p, why = plane_from_metadata(read_drone_metadata(M2EA))
    assert why == "" and p.distance_m == pytest.approx(25.63)
    assert p.normal[1] == pytest.approx(math.cos(math.radians(42.5)))


def test_parse_normal_and_plane_checks():
    for text in ("0 0 1", "0;0;1", "0,0,2", " 0 ; 0 ; 1 "):
        assert parse_normal(text) == (0.0, 0.0, 1.0)
    assert parse_normal([0, 3, 4]) == pytest.approx((0, 0.6, 0.8))
    for bad in ("0 0", "a b c", "0 0 0", "nan 0 1"):
        with pytest.raises(GeometryError):
            parse_normal(bad)
    with pytest.raises(GeometryError):
        Plane((0, 0, 1), -2.0)
    assert fixed_plane(math.inf).distance_m == math.inf
    assert as_plane(((0, 0, 2), 5.0)).normal == (0.0, 0.0, 1.0)
    assert fixed_plane(30.0).to_meta() == {"normal": [0.0, 0.0, 1.0], "distance_m": 30.0, "source": "fixed"}
