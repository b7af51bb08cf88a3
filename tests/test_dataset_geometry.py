"""RGBTDataset(geometry=..., depth_dir=..., score=...): per-sample planes from DJI XMP or the manifest, depth
images, fallbacks counted per epoch, and the registration score in meta."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from helpers import geometry_rig, rms_of, truth_errors, write_drone_flight
from PIL import Image

from rgbt.calibration import save_calibration
from rgbt.dataset import RGBTDataset, RGBTPair, read_rgb
from rgbt.errors import DatasetError
from rgbt.synthetic_ground import ground_scene, two_plane_scene, write_two_plane_scene
from rgbt.warp import RGBTWarp

POSES = [(9.0, -40.0, 2.0), (14.0, -65.0, -3.0)]


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread (as a DataLoader worker; and kind to the shared test machine)."""


@pytest.fixture(scope="module")
def drone(tmp_path_factory):
    """Two DJI-named ground pairs with XMP and one pair without any metadata; the calibration file."""
    rig = geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))
    root = tmp_path_factory.mktemp("drone")
    cal, scenes = write_drone_flight(rig, root, POSES, 10.0)
    return root, cal, scenes


def test_fixed_stays_the_default_and_says_so(drone):
    root, cal, _ = drone
    ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, distance_m=30.0)
    m = ds[0]["meta"]
    assert m["plane"] == {"normal": [0.0, 0.0, 1.0], "distance_m": 30.0, "source": "fixed"}
    assert m["geometry"] == "fixed" and m["plane_note"] == "" and m["distance_m"] == 30.0
    assert "registration" not in m and ds.geometry_fallbacks() == {}


def test_metadata_geometry_warps_each_pair_with_its_own_ground_plane(drone):
    root, cal, scenes = drone
    ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, distance_m=30.0, geometry="metadata",
                                  score=True)
    fixed = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, distance_m=30.0, score=True)
    warp = RGBTWarp(cal, distance_m=30.0)
    for i, scene in enumerate(scenes):
        s = ds[i]
        p = s["meta"]["plane"]
        assert p["source"] == "metadata:ground" and s["meta"]["geometry"] == "plane"
        assert np.allclose(p["normal"], scene.planes[0].normal, atol=1e-4)
        assert p["distance_m"] == pytest.approx(scene.planes[0].distance_m, abs=0.01)
        assert s["meta"]["rgb_reduction"] == 1
        rgb = torch.from_numpy(read_rgb(s["meta"]["rgb_path"])[0].astype(np.float32)).permute(2, 0, 1)[None] / 255
        th = torch.from_numpy(scene.thermal).float()[None, None] / 255
        direct = warp(rgb, th, plane=(p["normal"], p["distance_m"]))
        assert float((direct[0, :3] - s["image"][:3]).abs().max()) < 1e-5
        reg = s["meta"]["registration"]
        assert set(reg) >= {"score", "shift_px"} and len(reg["shift_px"]) == 2
        assert reg["score"] > fixed[i]["meta"]["registration"]["score"]  # the right plane lines up better
        assert max(abs(v) for v in reg["shift_px"]) < 0.3


def test_fallbacks_are_in_meta_and_warned_once_per_epoch(drone):
    root, cal, _ = drone
    ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, distance_m=30.0, geometry="metadata")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        metas = [ds[i]["meta"] for i in range(len(ds))]
        first_epoch = [str(w.message) for w in caught]
        metas += [ds[i]["meta"] for i in range(len(ds))]
        both = [str(w.message) for w in caught]
    bad = metas[2]
    assert bad["plane"]["source"] == "fixed-fallback" and bad["plane"]["distance_m"] == 30.0
    assert "no XMP packet" in bad["plane_note"] and "fixed distance" in bad["plane_note"]
    assert bad["geometry"] == "fixed"
    assert len(first_epoch) == 2  # the first fallback at once, then the epoch's count
    assert "1 of 3 samples read this epoch fell back" in first_epoch[1]
    assert len(both) == 3 and "1 of 3" in both[2]  # the second epoch: its count only
    assert list(ds.geometry_fallbacks()) == [2]
    batch = torch.utils.data.default_collate([ds[0], ds[1]])  # meta keys agree across samples: batches collate
    assert batch["image"].shape == (2, 4, 256, 320)


def test_manifest_geometry_and_bad_normals(drone, tmp_path):
    root, cal, scenes = drone
    n = scenes[1].planes[0].normal
    csv = tmp_path / "m.csv"
    csv.write_text("rgb,thermal,distance_m,plane_normal\n"
                   f"{root}/rgb/DJI_0000_W.JPG,{root}/thermal/DJI_0000_T.png,12.5,\n"
                   f"{root}/rgb/DJI_0001_W.JPG,{root}/thermal/DJI_0001_T.png,14.0,{n[0]};{n[1]};{n[2]}\n"
                   f"{root}/rgb/DJI_0009_W.JPG,{root}/thermal/DJI_0009_T.png,,\n")
    ds = RGBTDataset.from_manifest(csv, cal, distance_m=30.0, geometry="manifest")
    with pytest.warns(UserWarning, match="no distance_m or plane_normal"):
        metas = [ds[i]["meta"] for i in range(3)]
    assert metas[0]["plane"] == {"normal": [0.0, 0.0, 1.0], "distance_m": 12.5, "source": "manifest"}
    assert np.allclose(metas[1]["plane"]["normal"], n) and metas[1]["distance_m"] == 14.0
    assert metas[2]["plane"]["source"] == "fixed-fallback"
    # in metadata mode the manifest's columns override the file's metadata
    meta_ds = RGBTDataset.from_manifest(csv, cal, distance_m=30.0, geometry="metadata")
    assert meta_ds[0]["meta"]["plane"]["source"] == "manifest"
    csv.write_text(f"rgb,thermal,plane_normal\n{root}/rgb/DJI_0000_W.JPG,{root}/thermal/DJI_0000_T.png,0 0\n")
    with pytest.raises(DatasetError, match=r"m.csv:2: plane_normal"):
        RGBTDataset.from_manifest(csv, cal)
    with pytest.raises(ValueError, match="geometry must be"):
        RGBTDataset([RGBTPair(root / "a.jpg", root / "b.png")], cal, geometry="lidar")


def test_depth_dir_and_a_missing_depth_file(tmp_path):
    rig = geometry_rig(seed=1, rgb_size=(640, 480), thermal_size=(320, 256), baseline_m=0.05)
    for sub in ("rgb", "thermal", "depth"):
        (tmp_path / sub).mkdir()
    for i in range(2):
        s = two_plane_scene(rig, 2.5, 15.0, seed=i)
        write_two_plane_scene(s, tmp_path / "rgb" / f"{i}.jpg", tmp_path / "thermal" / f"{i}.png",
                              tmp_path / "depth" / f"{i}.png")
    (tmp_path / "depth" / "1.png").unlink()
    cal = save_calibration(rig.calibration(30.0), tmp_path / "calibration.json")
    ds = RGBTDataset.from_folders(tmp_path / "rgb", tmp_path / "thermal", cal, distance_m=30.0,
                                  depth_dir=tmp_path / "depth")
    with pytest.warns(UserWarning, match="no depth file"):
        a, b = ds[0], ds[1]
    assert a["meta"]["geometry"] == "depth" and a["meta"]["depth_path"].endswith("0.png")
    assert b["meta"]["geometry"] == "fixed" and b["meta"]["depth_path"] == ""
    assert a["valid"].float().mean() < b["valid"].float().mean() - 0.01  # the occluded band is not valid


def test_dji_xmp_written_by_another_tool_in_the_thermal_jpeg_only(tmp_path):
    """As a held-out check would: XMP written by Pillow (element form, no explicit '+', more decimals) into the
    thermal JPEG; the RGB file carries none."""
    rig = geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))
    scene = ground_scene(rig, 10.5, -47.3, 1.7, -120.0, seed=4)
    for sub in ("rgb", "thermal"):
        (tmp_path / sub).mkdir()
    Image.fromarray(scene.rgb).save(tmp_path / "rgb" / "DJI_0042_W.JPG", quality=95)
    xmp = ('<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">'
           '<rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/">'
           "<drone-dji:RelativeAltitude>10.500</drone-dji:RelativeAltitude>"
           "<drone-dji:GimbalPitchDegree>-47.300</drone-dji:GimbalPitchDegree>"
           "<drone-dji:GimbalRollDegree>1.700</drone-dji:GimbalRollDegree>"
           "<drone-dji:GimbalYawDegree>-120.0</drone-dji:GimbalYawDegree>"
           "</rdf:Description></rdf:RDF></x:xmpmeta>")
    Image.fromarray(scene.thermal).save(tmp_path / "thermal" / "DJI_0042_T.JPG", quality=95, xmp=xmp.encode())
    cal = save_calibration(rig.calibration(30.0), tmp_path / "calibration.json")
    ds = RGBTDataset.from_folders(tmp_path / "rgb", tmp_path / "thermal", cal, distance_m=30.0, geometry="metadata")
    p = ds[0]["meta"]["plane"]
    assert p["source"] == "metadata:ground"
    assert np.allclose(p["normal"], scene.planes[0].normal, atol=1e-9)
    assert p["distance_m"] == pytest.approx(10.5)
    warp = RGBTWarp(cal, distance_m=30.0)
    err, _ = truth_errors(rig, scene, warp, plane=(p["normal"], p["distance_m"]))
    assert rms_of(err) < 0.01
