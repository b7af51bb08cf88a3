"""``rgbt inspect``: camera, size, DJI metadata and plane per file or pair; calibration files summarised."""

from __future__ import annotations

import json

import pytest
from helpers import geometry_rig, realdata_path

from rgbt.calibration import save_calibration
from rgbt.cli import main
from rgbt.synthetic_ground import ground_scene, write_ground_scene

M2EA = realdata_path("m2ea_dji_irmapper", "M2EA_IR.JPG")


@pytest.mark.skipif(M2EA is None, reason="shared real data (m2ea_dji_irmapper/M2EA_IR.JPG) not found; "
                    "set RGBT_REALDATA")
def test_the_m2ea_file(capsys):
    assert main(["inspect", str(M2EA)]) == 0
    out = capsys.readouterr().out
    assert "DJI MAVIC2-ENTERPRISE-ADVANCED, 640x512" in out
    assert "relative +25.63 m" in out and "pitch -42.50" in out and "absolute +217.60 m" in out
    assert "plane: metadata:ground" in out and "distance 25.63 m" in out
    assert main(["inspect", "--json", str(M2EA)]) == 0
    info = json.loads(capsys.readouterr().out)[0]
    assert info["metadata"]["relative_altitude_m"] == 25.63 and info["plane"]["source"] == "metadata:ground"


def test_a_pair_with_metadata_in_the_thermal_file_only_and_a_calibration(tmp_path, capsys):
    rig = geometry_rig(rgb_size=(320, 240), thermal_size=(160, 128))
    scene = ground_scene(rig, 12.0, -60.0, 0.0, seed=2, lrf=True)
    rgb, th = tmp_path / "x_W.jpg", tmp_path / "x_T.png"
    write_ground_scene(scene, rgb, th, xmp_in=("thermal",), model="M30T")
    assert main(["inspect", "--pair", str(rgb), str(th)]) == 0
    out = capsys.readouterr().out
    assert "x_W.jpg: camera unknown, 320x240" in out and "x_T.png: DJI M30T, 160x128" in out
    assert "plane: metadata:lrf" in out and "laser range:" in out and "LRFStatus Normal" in out
    cal = save_calibration(rig.calibration(30.0), tmp_path / "calibration.json")
    assert main(["inspect", str(cal)]) == 0
    out = capsys.readouterr().out
    assert "rgb: pinhole-radtan 320x240" in out and "rig: baseline 60.0 mm" in out
    assert "homography: for 30 m" in out


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "missing.jpg")]) == 2
    assert "missing.jpg" in capsys.readouterr().err
    assert main(["inspect", "--pair", str(tmp_path / "a.jpg")]) == 2
    assert "even number" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{}")
    assert main(["inspect", str(tmp_path / "bad.json")]) == 2
