"""The calibration file: JSON round trip, schema checks, plane homographies, atomic saves, lens models."""

from __future__ import annotations

import json

import numpy as np
import pytest

import rgbt.calibration as calibration_mod
import rgbt.errors as errors_mod
import rgbt.utils.files as files_mod
from rgbt.calibration import (
    SCHEMA,
    CalibrationError,
    CameraModel,
    Extrinsics,
    Homography,
    RigCalibration,
    homography_from_extrinsics,
    load_calibration,
    save_calibration,
)
from rgbt.synthetic import rotation_matrix


def _calib():
    rgb = CameraModel((2400, 1800), [[2000, 0, 1200], [0, 2000, 900], [0, 0, 1]], [-0.05, 0.02, 0, 0, 0])
    th = CameraModel((640, 512), [[750, 0, 320], [0, 750, 256], [0, 0, 1]], [-0.3, 0.1, 0, 0, 0], rms_px=0.3)
    R = rotation_matrix(0.01, -0.005, 0.002)
    t = np.array([0.025, 0.001, 0.0])
    H = homography_from_extrinsics(rgb.K, th.K, R, t, 30.0)
    return RigCalibration(rgb, th, Extrinsics(R, t), Homography(H, 30.0), errors={"x": [1.0, np.float64(2.0)]})


def test_round_trip(tmp_path):
    c = _calib()
    p = save_calibration(c, tmp_path / "calibration.json")
    d = json.loads(p.read_text())
    assert d["schema"] == SCHEMA and d["homography"]["distance_m"] == 30.0
    c2 = load_calibration(p)
    np.testing.assert_allclose(c2.homography.H, c.homography.H)
    np.testing.assert_allclose(c2.extrinsics.R, c.extrinsics.R)
    assert c2.thermal.rms_px == 0.3 and c2.geometry_hash() == c.geometry_hash()


def test_homography_for_distance_matches_formula():
    c = _calib()
    K_r, K_t, R, t = c.rgb.K, c.thermal.K, c.extrinsics.R, c.extrinsics.t_m
    H10 = c.homography_for(10.0)
    M = K_t @ (R + np.outer(t, [0, 0, 1]) / 10.0) @ np.linalg.inv(K_r)
    np.testing.assert_allclose(H10, M / M[2, 2])
    # A point on the plane z = 10 m maps exactly.
    X = np.array([0.7, -0.4, 10.0])
    u_r = K_r @ X
    u_t = K_t @ (R @ X + t)
    p = H10 @ u_r
    np.testing.assert_allclose(p[:2] / p[2], u_t[:2] / u_t[2], atol=1e-9)
    np.testing.assert_allclose(c.homography_for(None), c.homography.H)  # file default
    Hinf = c.homography_for(float("inf"), use_default=False)
    M = K_t @ R @ np.linalg.inv(K_r)
    np.testing.assert_allclose(Hinf, M / M[2, 2])


def test_homography_of_a_tilted_plane():
    """``normal=`` gives any plane n·X = d; the default normal is the optical axis (same numbers)."""
    c = _calib()
    K_r, K_t, R, t = c.rgb.K, c.thermal.K, c.extrinsics.R, c.extrinsics.t_m
    np.testing.assert_array_equal(homography_from_extrinsics(K_r, K_t, R, t, 10.0, normal=[0.0, 0.0, 1.0]),
                                  homography_from_extrinsics(K_r, K_t, R, t, 10.0))
    n = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    H = homography_from_extrinsics(K_r, K_t, R, t, 4.0, normal=n)
    M = K_t @ (R + np.outer(t, n) / 4.0) @ np.linalg.inv(K_r)
    np.testing.assert_array_equal(H, M / M[2, 2])
    X = np.array([0.5, 0.2, 0.0])
    X[2] = (4.0 - n[:2] @ X[:2]) / n[2]  # a point on the plane
    p = H @ (K_r @ X)
    u_t = K_t @ (R @ X + t)
    np.testing.assert_allclose(p[:2] / p[2], u_t[:2] / u_t[2], atol=1e-9)
    # (n, d) and (-n, -d) are the same plane
    np.testing.assert_allclose(homography_from_extrinsics(K_r, K_t, R, t, -4.0, normal=-n), H, atol=1e-12)
    with pytest.raises(ValueError, match="positive"):
        homography_from_extrinsics(K_r, K_t, R, t, -4.0)


def test_json_helpers_are_the_utils_ones():
    assert calibration_mod.jsonable is files_mod.jsonable
    assert calibration_mod.read_json_file is files_mod.read_json_file
    assert calibration_mod.atomic_write_text is files_mod.atomic_write_text
    assert CalibrationError is errors_mod.CalibrationError and issubclass(CalibrationError, ValueError)


def test_minimal_hand_written_file_loads(tmp_path):
    p = tmp_path / "hand.json"
    # plausible camera matrices: an identity matrix (fx = 1 px) is refused since loading became strict
    k_rgb, k_th = [[700, 0, 400], [0, 700, 300], [0, 0, 1]], [[600, 0, 320], [0, 600, 256], [0, 0, 1]]
    p.write_text(json.dumps({
        "schema": SCHEMA,
        "rgb": {"image_size": [800, 600], "camera_matrix": k_rgb, "dist_coeffs": [0, 0, 0, 0]},
        "thermal": {"image_size": [640, 512], "camera_matrix": k_th, "dist_coeffs": []},
        "homography": {"H": np.eye(3).tolist()},
    }))
    with pytest.raises(CalibrationError, match="5 distortion coefficients"):
        load_calibration(p)
    d = json.loads(p.read_text())
    d["thermal"]["dist_coeffs"] = [0, 0, 0, 0, 0]
    p.write_text(json.dumps(d))
    c = load_calibration(p)
    assert c.rgb.dist_coeffs.shape == (5,) and c.extrinsics is None
    with pytest.raises(CalibrationError, match="no extrinsics"):
        c.homography_for(30.0)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d.update(schema="rgbt.calibration/2"), "not supported"),
        (lambda d: d.pop("schema"), "schema"),
        (lambda d: d.update(schema="kalibr"), "not an rgbt calibration"),
        (lambda d: d["thermal"].pop("camera_matrix"), "thermal: missing camera_matrix"),
        (lambda d: (d.pop("homography"), d.pop("extrinsics")), "extrinsics or homography"),
        (lambda d: d["rgb"].update(camera_matrix=[[1, 2], [3, 4]]), "shape"),
    ],
)
def test_bad_files_are_named(tmp_path, mutate, needle):
    d = _calib().to_dict()
    mutate(d)
    p = tmp_path / "bad_calib.json"
    p.write_text(json.dumps(d))
    with pytest.raises(CalibrationError) as e:
        load_calibration(p)
    assert "bad_calib.json" in str(e.value) and needle in str(e.value)


def test_unreadable_and_non_json(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "none.json")
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(p)


def test_save_is_atomic_and_keeps_old_file_on_failure(tmp_path, monkeypatch):
    p = save_calibration(_calib(), tmp_path / "c.json")
    before = p.read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(files_mod.os, "replace", boom)
    with pytest.raises(RuntimeError):
        save_calibration(_calib(), p)
    assert p.read_text() == before
    assert [q.name for q in tmp_path.iterdir()] == ["c.json"]


def test_camera_model_points_round_trip():
    cam = CameraModel((640, 512), [[700, 0, 320], [0, 700, 256], [0, 0, 1]], [-0.38, 0.16, 1e-3, -1e-3, -0.01])
    uv = np.array([[0.0, 0.0], [639, 511], [320.3, 256.7], [5.0, 500.0]])
    np.testing.assert_allclose(cam.distort_points(cam.undistort_points(uv)), uv, atol=1e-8)
    fish = CameraModel((1024, 1024), [[600, 0, 512], [0, 600, 512], [0, 0, 1]], [0.01, -0.005, 0.001, 0],
                       model="fisheye")
    np.testing.assert_allclose(fish.distort_points(fish.undistort_points(uv)), uv, atol=1e-6)
