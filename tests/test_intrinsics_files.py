"""One-camera JSON files (rgbt.intrinsics.files): round trip, errors that name the file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rgbt.calibration import CalibrationError
from rgbt.intrinsics import load_camera, save_camera


def test_camera_json_round_trip(tmp_path, thermal_radtan):
    path = save_camera(thermal_radtan.camera, tmp_path / "sub" / "camera.json")
    d = json.loads(path.read_text())
    for key in ("image_size", "model", "camera_matrix", "dist_coeffs", "rms_px", "views_used",
                "per_view_rms_px", "std_fx", "std_dist_coeffs", "coverage"):
        assert key in d
    cam = load_camera(path)
    assert cam.image_size == thermal_radtan.camera.image_size and cam.model == "pinhole-radtan"
    assert np.array_equal(cam.K, thermal_radtan.camera.K)
    assert np.array_equal(cam.dist_coeffs, thermal_radtan.camera.dist_coeffs)
    assert cam.rms_px == thermal_radtan.rms_px and cam.views_used == thermal_radtan.camera.views_used
    assert cam.extra["std_fx"] == pytest.approx(thermal_radtan.std["fx"])
    assert cam.extra["coverage"]["fraction"] == pytest.approx(thermal_radtan.coverage.fraction, abs=1e-4)
    X = np.array([[0.1, -0.2, 2.0], [0.3, 0.25, 1.5]])
    assert np.allclose(cam.project(X), thermal_radtan.camera.project(X))


def test_camera_file_errors_name_the_file(tmp_path, thermal_radtan):
    missing = tmp_path / "nope.json"
    with pytest.raises(CalibrationError, match="nope.json"):
        load_camera(missing)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json.*not valid JSON"):
        load_camera(bad)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"image_size": [640, 512], "model": "pinhole-radtan"}))
    with pytest.raises(CalibrationError, match="partial.json.*missing camera_matrix, dist_coeffs"):
        load_camera(partial)
    rig_file = tmp_path / "rig.json"
    rig_file.write_text(json.dumps({"schema": "rgbt.calibration/1", "thermal": thermal_radtan.camera.to_dict(),
                                    "rgb": thermal_radtan.camera.to_dict()}))
    with pytest.raises(CalibrationError, match="rig.json.*say which"):
        load_camera(rig_file)
    assert np.array_equal(load_camera(rig_file, camera="thermal").K, thermal_radtan.camera.K)

