"""rgbt.synthetic_ground: drone ground scenes with DJI XMP in the files, two-plane scenes with depth images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import geometry_rig

from rgbt.io.depth import read_depth
from rgbt.io.xmp import read_drone_metadata, read_xmp_packet
from rgbt.planes import plane_from_metadata
from rgbt.synthetic_ground import ground_scene, two_plane_scene, write_ground_scene, write_two_plane_scene


@pytest.fixture(scope="module")
def rig():
    return geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))


def test_ground_scene_files_carry_dji_xmp_that_gives_the_true_plane(rig, tmp_path):
    scene = ground_scene(rig, 11.0, -52.5, -3.25, 140.0, seed=1, lrf=True)
    assert scene.rgb.shape == (480, 640, 3) and scene.thermal.shape == (256, 320)
    assert len(scene.rgb_uv) >= 20 and scene.rgb_uv.shape == scene.thermal_uv.shape
    write_ground_scene(scene, tmp_path / "DJI_0001_W.JPG", tmp_path / "DJI_0001_T.png")
    assert cv2.imread(str(tmp_path / "DJI_0001_W.JPG")).shape == (480, 640, 3)
    packet = read_xmp_packet(tmp_path / "DJI_0001_W.JPG")
    assert b'xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"' in packet
    assert b'drone-dji:GimbalPitchDegree="-52.50"' in packet and b'drone-dji:RelativeAltitude="+11.00"' in packet
    for f in ("DJI_0001_W.JPG", "DJI_0001_T.png"):
        md = read_drone_metadata(tmp_path / f, strict=True)
        assert (md.relative_altitude_m, md.gimbal_pitch_deg, md.gimbal_roll_deg) == (11.0, -52.5, -3.25)
        assert md.lrf_status == "Normal"
        plane, _ = plane_from_metadata(md)
        assert plane.source == "metadata:lrf"
        assert np.allclose(plane.normal, scene.planes[0].normal, atol=1e-6)
        assert plane.distance_m == pytest.approx(scene.planes[0].distance_m, abs=2e-3)
    write_ground_scene(scene, tmp_path / "a.jpg", tmp_path / "a.png", xmp_in=("thermal",))
    assert read_xmp_packet(tmp_path / "a.jpg") is None and read_xmp_packet(tmp_path / "a.png") is not None


def test_two_plane_scene_and_its_depth_file(rig, tmp_path):
    scene = two_plane_scene(rig, 2.0, 12.0, seed=3)
    assert set(np.unique(scene.plane_index)) == {0, 1}
    d = scene.depth_mm
    assert d.dtype == np.uint16 and d.shape == (480, 640) and (d > 0).all()
    near = d < 4000
    assert 0.1 < near.mean() < 0.7  # the panel covers the middle of the view
    write_two_plane_scene(scene, tmp_path / "0.jpg", tmp_path / "0.png", tmp_path / "0_depth.png")
    assert np.allclose(read_depth(tmp_path / "0_depth.png"), d / 1000.0)
    assert scene.thermal_depth_mm.shape == (256, 320)
    with pytest.raises(ValueError, match="render=False"):
        write_ground_scene(ground_scene(rig, 10, -90, render=False), tmp_path / "b.jpg", tmp_path / "b.png")
