"""rgbt.sidecar: per-point evidence beside calibration.json, which stays small; the loader never reads it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rgbt.calibration import load_calibration, save_calibration
from rgbt.errors import CalibrationError
from rgbt.sidecar import (
    compact_errors,
    load_sidecar,
    prep_evidence,
    save_calibration_split,
    sidecar_path,
    split_calibration_file,
    with_full_errors,
)
from rgbt.synthetic import facade_board, make_rig


def _bulky_calibration(n_points: int = 4000):
    calib = make_rig(0).calibration(30.0)
    rng = np.random.default_rng(0)
    per_pair = [{"pair": f"view_{i:03d}", "n_points": 200, "rms": 0.1} for i in range(5)]
    section = {"overall": {"n_points": n_points, "rms_x": 0.1, "rms_y": 0.1, "rms": 0.14, "max": 0.4},
               "per_pair": per_pair, "dx": rng.normal(size=n_points).tolist(), "dy": rng.normal(size=n_points).tolist(),
               "pair_index": rng.integers(0, 5, n_points).tolist()}
    calib.errors = {"evaluated_on": "held-out pairs", "registration": {"homography": section},
                    "checks": {"pairs": ["scene_000"], "homography": section},
                    "rgb": {"per_view": [{"view": "view_000", "n_points": 200, "rms_px": 0.05}],
                            "coverage": {"fraction": 1.0, "counts": [[1] * 8] * 6,
                                         "points": rng.uniform(0, 100, (n_points, 2)).tolist()}}}
    return calib


def test_split_keeps_calibration_small_and_loader_ignores_sidecar(tmp_path):
    calib = _bulky_calibration()
    whole = save_calibration(calib, tmp_path / "whole.json").stat().st_size
    path, side = save_calibration_split(calib, tmp_path / "calibration.json", evidence={"checks": {"scene_000": {}}})
    assert side == tmp_path / "calibration.errors.json" == sidecar_path(path)
    small = path.stat().st_size
    assert small < 100_000 and small < whole / 10, (small, whole)
    loaded = load_calibration(path)
    text = path.read_text()
    assert '"dx"' not in text and '"points"' not in text and loaded.errors["details"] == "calibration.errors.json"
    # what the summary and the warnings read stays in calibration.json
    assert loaded.errors["registration"]["homography"]["overall"]["rms"] == 0.14
    assert loaded.errors["registration"]["homography"]["per_pair"][0]["pair"] == "view_000"
    assert loaded.errors["rgb"]["coverage"]["fraction"] == 1.0 and loaded.errors["rgb"]["per_view"]
    assert np.allclose(loaded.homography.H, calib.homography.H)
    # the report's view: the full errors, only through the sidecar
    full = with_full_errors(path)
    assert full.errors["registration"]["homography"]["dx"] == calib.errors["registration"]["homography"]["dx"]
    assert len(full.errors["rgb"]["coverage"]["points"]) == 4000 and full.extra["evidence"]["checks"]
    assert "dx" in calib.errors["registration"]["homography"]  # the in-memory calibration is unchanged


def test_sidecar_of_another_calibration_is_ignored(tmp_path):
    path, side = save_calibration_split(_bulky_calibration(), tmp_path / "calibration.json")
    other = make_rig(1).calibration(30.0)
    save_calibration(other, path)  # a new calibration written over the old one, the old sidecar left behind
    assert load_sidecar(path) is None
    assert with_full_errors(path).errors == {}
    side.write_text(json.dumps({"schema": "something else"}))
    with pytest.raises(CalibrationError, match="calibration.errors.json"):
        load_sidecar(path)


def test_split_calibration_file_is_idempotent(tmp_path):
    calib = _bulky_calibration()
    path = save_calibration(calib, tmp_path / "calibration.json")
    side = split_calibration_file(path)
    assert side is not None and path.stat().st_size < 100_000
    first = (path.read_bytes(), side.read_bytes())
    assert split_calibration_file(path) == side
    assert (path.read_bytes(), side.read_bytes()) == first  # nothing left to move: untouched
    split_calibration_file(path, evidence={"checks": {"scene_000": {"distance_m": 25.0}}})
    assert load_sidecar(path)["evidence"]["checks"]["scene_000"]["distance_m"] == 25.0
    assert compact_errors({"a": {"dx": [1], "b": [{"points": [2], "c": 3}]}}) == {"a": {"b": [{"c": 3}]}}
    # a count under a per-point name stays: the resize sweep's rows ("points": common points found)
    assert compact_errors({"sweep": [{"scale": 0.5, "points": 812}]}) == {"sweep": [{"scale": 0.5, "points": 812}]}


class _Pair:
    def __init__(self, name, keys, rgb_px, rgb_path, thermal_path):
        self.name, self.keys, self.rgb_px, self.rgb_all = name, keys, rgb_px, None
        self.rgb_path, self.thermal_path = rgb_path, thermal_path


class _Result:
    def __init__(self, calibration, points, checks):
        self.calibration, self.points, self.checks = calibration, points, checks


def test_prep_evidence_finds_each_scene_distance_from_its_rgb_points(tmp_path):
    rig = make_rig(0)
    fb = facade_board()
    rng = np.random.default_rng(0)
    checks, true_d = [], []
    centre = np.array([*np.asarray(fb.size_m) / 2, 0.0])
    for i, d in enumerate((20.0, 35.0)):
        R_b, t_b = rig.facade_pose(d, rng, fb)
        keys, uv = rig.true_keypoints(fb, "rgb", R_b, t_b)
        checks.append(_Pair(f"scene_{i}", keys, uv, f"rgb/scene_{i}.jpg", f"thermal/scene_{i}.png"))
        true_d.append(float(np.linalg.norm(R_b @ centre + t_b)))
    R_b, t_b = rig.board_poses(1, seed=1)[0]
    keys, uv = rig.true_keypoints(rig.board, "rgb", R_b, t_b)
    pairs = [_Pair("view_000", keys, uv, "rgb/view_000.jpg", "thermal/view_000.png")]
    ev = prep_evidence(_Result(rig.calibration(30.0), pairs, checks), check_board=fb)
    for i in range(2):
        rec = ev["checks"][f"scene_{i}"]
        assert rec["distance_m"] == pytest.approx(true_d[i], rel=1e-6)  # exact pixels give the exact pose
        assert rec["rgb"].endswith(f"rgb/scene_{i}.jpg") and rec["thermal"].endswith(f"thermal/scene_{i}.png")
    board = ev["pairs"]["view_000"]
    assert np.allclose(board["plane_normal"], R_b[:, 2], atol=1e-6)
    assert board["plane_distance_m"] == pytest.approx(float(R_b[:, 2] @ t_b), abs=1e-6)
    # the check scenes' tags are not on the calibration board: no distance, no error
    assert prep_evidence(_Result(rig.calibration(30.0), pairs, checks))["checks"]["scene_0"].get("distance_m") is None
