"""Strict calibration files: every bad size, shape, type or value is a CalibrationError naming the file and the
key path; good files (hand-written, other tools' conventions) still load."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from rgbt.calibration import (
    FOCAL_RANGE,
    CalibrationError,
    CameraModel,
    Extrinsics,
    Homography,
    RigCalibration,
    homography_from_extrinsics,
    load_calibration,
)
from rgbt.synthetic import rotation_matrix
from rgbt.utils import as_int, describe, is_real, real_array


@pytest.fixture(scope="module")
def good() -> dict:
    rgb = CameraModel((2400, 1800), [[2000, 0, 1200], [0, 2000, 900], [0, 0, 1]], [-0.05, 0.02, 0, 0, 0])
    th = CameraModel((640, 512), [[750, 0, 320], [0, 750, 256], [0, 0, 1]], [-0.3, 0.1, 0, 0, 0], rms_px=0.3)
    R = rotation_matrix(0.01, -0.005, 0.002)
    t = np.array([0.025, 0.001, 0.0])
    H = homography_from_extrinsics(rgb.K, th.K, R, t, 30.0)
    calib = RigCalibration(rgb, th, Extrinsics(R, t), Homography(H, 30.0), homography_paper=Homography(H))
    return calib.to_dict()


def _set(path: str, value):
    """A mutation that sets ``d[a][b]...`` (a dotted path; integers index lists) to ``value``."""
    def mutate(d: dict) -> None:
        *head, last = [int(k) if k.isdigit() else k for k in path.split(".")]
        for k in head:
            d = d[k]
        d[last] = value
    return mutate


def _drop(path: str):
    def mutate(d: dict) -> None:
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        del d[last]
    return mutate


K_T = [[750, 0, 320], [0, 750, 256], [0, 0, 1]]


def _k(**entries) -> list:
    """The thermal camera matrix with some entries replaced, e.g. ``_k(fx=-750)``."""
    k = copy.deepcopy(K_T)
    where = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2), "k20": (2, 0), "k22": (2, 2)}
    for name, v in entries.items():
        i, j = where[name]
        k[i][j] = v
    return k


BAD = {
    # image sizes
    "size-zero": (_set("thermal.image_size", [0, 0]), "thermal.image_size must be two positive integers <= 100000"),
    "size-negative": (_set("thermal.image_size", [-640, 512]), "thermal.image_size must be two positive integers"),
    "size-fraction": (_set("rgb.image_size", [2400.5, 1800]), "rgb.image_size must be two positive integers"),
    "size-bool": (_set("thermal.image_size", [True, 512]), "thermal.image_size must be two positive integers"),
    "size-1e7": (_set("thermal.image_size", [1e7, 1e7]), "thermal.image_size must be two positive integers <= 100000"),
    "size-over-100000": (_set("rgb.image_size", [100001, 1800]), "rgb.image_size must be two positive integers"),
    "size-one-value": (_set("thermal.image_size", [640]), "thermal.image_size must be two positive integers"),
    "size-three-values": (_set("thermal.image_size", [640, 512, 1]), "thermal.image_size must be two"),
    "size-string": (_set("thermal.image_size", "640x512"), "thermal.image_size must be two positive integers"),
    "size-string-items": (_set("thermal.image_size", ["640", "512"]), "thermal.image_size must be two"),
    "size-null-item": (_set("thermal.image_size", [640, None]), "thermal.image_size must be two positive integers"),
    "size-huge-but-K-unchanged": (_set("thermal.image_size", [64000, 51200]),
                                  "thermal.camera_matrix: fx = 750 px is not a plausible focal length"),
    # camera matrices
    "K-shape": (_set("rgb.camera_matrix", [[1, 2], [3, 4]]), "rgb.camera_matrix must be a 3x3 matrix"),
    "K-ragged": (_set("thermal.camera_matrix", [[750, 0, 320], [0, 750], [0, 0, 1]]),
                 "thermal.camera_matrix must be a 3x3 matrix of numbers (shape (3, 3))"),
    "K-flat": (_set("thermal.camera_matrix", [750, 0, 320, 0, 750, 256, 0, 0, 1]), "thermal.camera_matrix must be"),
    "K-string": (_set("thermal.camera_matrix", _k(fx="750")), "thermal.camera_matrix must be a 3x3 matrix of numbers "
                 "(shape (3, 3)), got something that is not a number in [['750', 0, 320]"),
    "K-bool": (_set("thermal.camera_matrix", _k(k22=True)), "thermal.camera_matrix must be a 3x3 matrix"),
    "K-nan": (_set("thermal.camera_matrix", _k(fx=float("nan"))), "thermal.camera_matrix must hold finite numbers"),
    "K-principal-point-inf": (_set("thermal.camera_matrix", _k(cx=float("inf"))),
                              "thermal.camera_matrix must hold finite numbers"),
    "K-last-row": (_set("thermal.camera_matrix", _k(k22=2)), "thermal.camera_matrix must end with the row [0, 0, 1]"),
    "K-last-row-skewed": (_set("thermal.camera_matrix", _k(k20=0.5)), "thermal.camera_matrix must end with the row"),
    "fx-negative": (_set("thermal.camera_matrix", _k(fx=-750)), "thermal.camera_matrix: fx = -750 px is not"),
    "fy-zero": (_set("thermal.camera_matrix", _k(fy=0)), "thermal.camera_matrix: fy = 0 px is not a plausible"),
    "fx-identity": (_set("rgb.camera_matrix", np.eye(3).tolist()), "rgb.camera_matrix: fx = 1 px is not a plausible"),
    "fx-in-millimetres": (_set("thermal.camera_matrix", _k(fx=13, fy=13)), "thermal.camera_matrix: fx = 13 px"),
    "fx-too-long": (_set("thermal.camera_matrix", _k(fx=1e6)), "expected 32 to 64000 px"),
    # distortion
    "dist-nested": (_set("thermal.dist_coeffs", [[-0.3, 0.1, 0, 0, 0]]), "thermal.dist_coeffs must be a flat list"),
    "dist-length-6": (_set("thermal.dist_coeffs", [0.0] * 6), "thermal.dist_coeffs: pinhole-radtan needs 5 distortion"),
    "dist-length-3": (_set("rgb.dist_coeffs", [0.0] * 3), "rgb.dist_coeffs: pinhole-radtan needs 5 distortion"),
    "dist-empty": (_set("thermal.dist_coeffs", []), "thermal.dist_coeffs: pinhole-radtan needs 5 distortion"),
    "dist-fisheye-5": (lambda d: (_set("thermal.model", "fisheye")(d), _set("thermal.dist_coeffs", [0.0] * 5)(d)),
                       "thermal.dist_coeffs: fisheye needs 4 distortion coefficients"),
    "dist-nan": (_set("thermal.dist_coeffs", [float("nan"), 0, 0, 0, 0]), "thermal.dist_coeffs must hold finite"),
    "dist-string": (_set("thermal.dist_coeffs", "0 0 0 0 0"), "thermal.dist_coeffs must be a flat list of numbers"),
    "dist-bool": (_set("thermal.dist_coeffs", [False, 0, 0, 0, 0]),
                  "thermal.dist_coeffs must be a list of 5 numbers (shape (5,)), got something that is not a number"),
    "model-unknown": (_set("thermal.model", "pinhole"), "thermal.model must be one of pinhole-radtan"),
    "model-number": (_set("rgb.model", 5), "rgb.model must be one of"),
    "camera-missing-key": (_drop("thermal.camera_matrix"), "thermal: missing camera_matrix"),
    # extrinsics and homographies
    "R-shape": (_set("extrinsics.R", [[1, 0, 0], [0, 1, 0]]), "extrinsics.R must be a 3x3 matrix"),
    "R-nan": (_set("extrinsics.R.0.0", float("nan")), "extrinsics.R must hold finite numbers"),
    "R-not-a-rotation": (_set("extrinsics.R", (2 * np.eye(3)).tolist()), "extrinsics.R is not a rotation matrix"),
    "t-length-2": (_set("extrinsics.t_m", [0.025, 0.001]),
                   "extrinsics.t_m must be a list of 3 numbers (shape (3,)), got shape (2,)"),
    "t-column": (_set("extrinsics.t_m", [[0.025], [0.001], [0.0]]), "extrinsics.t_m must be a list of 3 numbers"),
    "t-inf": (_set("extrinsics.t_m.2", float("inf")), "extrinsics.t_m must hold finite numbers"),
    "t-missing": (_drop("extrinsics.t_m"), "extrinsics: missing t_m"),
    "extrinsics-list": (_set("extrinsics", [1, 2]), "extrinsics must be an object with keys 'R' and 't_m'"),
    "H-shape": (_set("homography.H", [[1, 0], [0, 1], [0, 0]]), "homography.H must be a 3x3 matrix"),
    "H-nan": (_set("homography.H.1.2", float("nan")), "homography.H must hold finite numbers"),
    "H-string": (_set("homography.H.0.0", "1"), "homography.H must be a 3x3 matrix"),
    "H-paper-inf": (_set("homography_paper.H.0.1", float("-inf")), "homography_paper.H must hold finite numbers"),
    "distance-negative": (_set("homography.distance_m", -30), "homography.distance_m must be a positive number"),
    "distance-nan": (_set("homography.distance_m", float("nan")), "homography.distance_m must be a positive number"),
    "distance-string": (_set("homography.distance_m", "far"), "homography.distance_m must be a positive number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_value_is_named_with_file_and_key(good, tmp_path, case):
    mutate, needle = BAD[case]
    d = copy.deepcopy(good)
    mutate(d)
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps(d))  # NaN and Infinity are written as JSON's common extension, as numpy users do
    with pytest.raises(CalibrationError) as e:
        load_calibration(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and needle in msg, msg


def test_issue_example_message(good, tmp_path):
    d = copy.deepcopy(good)
    d["thermal"]["image_size"] = [0, 0]
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps(d))
    with pytest.raises(CalibrationError) as e:
        load_calibration(p)
    assert str(e.value) == (f"{p}: thermal.image_size must be two positive integers <= 100000 ([width, height]), "
                            "got [0, 0]")


@pytest.mark.parametrize("mutate", [
    _set("thermal.image_size", [640.0, 512.0]),  # integral floats, as some converters write them
    _set("thermal.dist_coeffs", [-0.3, 0.1, 0, 0]),  # 4 coefficients: padded to 5, as before
    _set("thermal.dist_coeffs", [-0.3, 0.1, 0, 0, 0, 0.01, 0, 0]),  # OpenCV's rational 8
    _set("thermal.dist_coeffs", [0.0] * 14),
    lambda d: (_set("thermal.model", "fisheye")(d), _set("thermal.dist_coeffs", [0.01, 0, 0, 0])(d)),
    _set("homography.distance_m", None),  # infinity
    _set("homography.distance_m", float("inf")),
    _drop("homography_paper"),
    _set("extrinsics", None),
    _set("thermal.camera_matrix", _k(fx=0.06 * 640, fy=0.06 * 640)),  # an extreme fisheye
    _set("thermal.camera_matrix", _k(fx=90 * 640, fy=90 * 640)),  # an extreme telephoto
    _set("thermal.camera_matrix", [[750, 0.5, 320], [0, 751, 256], [0, 0, 1]]),  # skew
])
def test_good_variants_still_load(good, tmp_path, mutate):
    d = copy.deepcopy(good)
    mutate(d)
    p = tmp_path / "ok.json"
    p.write_text(json.dumps(d))
    c = load_calibration(p)
    assert c.thermal.image_size == (640, 512) and all(isinstance(v, int) for v in c.thermal.image_size)
    assert c.thermal.dist_coeffs.size >= 4


def test_round_trip_of_a_saved_calibration_is_unchanged(good, tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(good))
    assert load_calibration(p).to_dict() == RigCalibration.from_dict(good).to_dict()


def test_one_camera_objects_name_the_caller(good):
    d = copy.deepcopy(good["thermal"])
    d["image_size"] = [640, -1]
    with pytest.raises(CalibrationError, match=r"^cam\.json: image_size must be two positive integers"):
        CameraModel.from_dict(d, name="cam.json")
    d["image_size"] = [640, 512]
    d["camera_matrix"] = np.eye(3).tolist()
    with pytest.raises(CalibrationError, match=r"^cam\.json: camera_matrix: fx = 1 px"):
        CameraModel.from_dict(d, name="cam.json")
    with pytest.raises(CalibrationError, match=r"^cam\.json: missing camera_matrix, dist_coeffs"):
        CameraModel.from_dict({"image_size": [640, 512]}, name="cam.json")


def test_focal_range_admits_fisheye_and_long_lenses():
    lo, hi = FOCAL_RANGE
    assert lo * 2 * np.pi < 1  # an equidistant fisheye seeing 360 degrees across the width: f = W / (2 pi)
    assert np.degrees(2 * np.arctan(0.5 / hi)) < 0.6  # a 0.57-degree telephoto


def test_strict_value_helpers():
    assert [as_int(v) for v in (640, np.int64(5), 640.0, 640.5, True, "6", None, float("inf"))] == \
        [640, 5, 640, None, None, None, None, None]
    assert is_real(1.5) and is_real(np.float32(2)) and not is_real(True) and not is_real("1")
    assert real_array([[1, 2], [3, 4]], (2, 2)).dtype == np.float64
    assert real_array([[1, 2], [3]], (2, 2)) is None and real_array([1, True], (2,)) is None
    assert real_array(np.zeros((2, 2), bool), (2, 2)) is None and real_array(np.eye(3), (3, 3)) is not None
    assert describe(list(range(100)), 20).endswith("...") and len(describe(list(range(100)), 20)) == 20
