"""``rgbt calibrate`` end to end on rendered synthetic images (the ``flight_a`` / ``flight_b`` session fixtures
in conftest.py): accuracy against the truth, what the file records, the report, help and bad inputs."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from helpers import mini_flight, rotation_angle_deg

from rgbt.board import load_board
from rgbt.calibration import load_calibration
from rgbt.cli import build_parser, main
from rgbt.detect import detect_file
from rgbt.rig import error_stats, registration_errors

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, calibrated many ways


def far_scene_errors(flight_dir, cal, truth):
    """End to end on the facades: detected RGB corner → undistort → H → distort vs the *true* thermal pixel."""
    fboard = load_board(flight_dir / "facade_board.yaml")
    out = {"homography": [], "homography_paper": []}
    for rec in truth["images"]:
        if rec["kind"] != "facade":
            continue
        det = detect_file(flight_dir / rec["rgb"], fboard, camera="rgb")
        k, uv = det.keypoints(include_centres=True)
        kt = (5 * rec["thermal_ids"][:, None] + np.arange(5)).ravel()
        common, i, j = np.intersect1d(k, kt, return_indices=True)
        assert len(common) >= 20, f"{rec['rgb']}: only {len(common)} points"
        true_t = rec["thermal_all"].reshape(-1, 2)[j]
        for name, H in (("homography", cal.homography.H), ("homography_paper", cal.homography_paper.H)):
            out[name].append(registration_errors(H, cal.rgb, cal.thermal, uv[i], true_t))
    return {k: error_stats(np.concatenate(v)) for k, v in out.items()}


# Bounds at ~1.5x the values measured on each flight's fixed seed, end to end (rendered images, detection,
# intrinsics and rig estimated): rotation deg, translation mm, far facades detected in RGB vs true thermal pixels,
# held-out boards through their own plane, the calibration's own check scenes (all RMS thermal px).
E2E_BOUNDS = {
    # measured 0.0172 deg, 0.657 mm, 0.210 px, 0.0567 px, 0.210 px
    "flight_a": {"rot_deg": 0.026, "t_mm": 1.0, "far_px": 0.315, "board_plane_px": 0.085, "checks_px": 0.315},
    # measured 0.0020 deg, 0.315 mm, 0.249 px, 0.0736 px, 0.251 px
    "flight_b": {"rot_deg": 0.0031, "t_mm": 0.47, "far_px": 0.37, "board_plane_px": 0.11, "checks_px": 0.375},
}


@pytest.mark.parametrize("flight", ["flight_a", "flight_b"])
def test_end_to_end_synthetic_rig(flight, request):
    flight_dir, cal, truth = request.getfixturevalue(flight)
    rig = truth["rig"]
    bound = E2E_BOUNDS[flight]
    assert rotation_angle_deg(cal.extrinsics.R, rig.extrinsics.R) < bound["rot_deg"]
    assert np.linalg.norm(cal.extrinsics.t_m - rig.extrinsics.t_m) < bound["t_mm"] * 1e-3
    # Far scenes (20-40 m) through the default homography for 30 m, end to end.
    far = far_scene_errors(flight_dir, cal, truth)
    assert far["homography"]["rms"] < bound["far_px"], far
    # The paper's method on the same scenes: several pixels off.
    assert far["homography_paper"]["rms"] > 3.0, far
    # What the file records: held-out evaluation for every homography, the checks, the evidence.
    e = cal.errors
    assert e["evaluated_on"] == "held-out pairs" and e["holdout"]["heldout_pairs"]
    assert not set(e["holdout"]["heldout_pairs"]) & set(e["extrinsics"]["inlier_pairs"])
    assert e["registration"]["board_plane"]["overall"]["rms"] < bound["board_plane_px"]
    assert e["checks"]["homography"]["overall"]["rms"] < bound["checks_px"]
    assert e["checks"]["homography_paper"]["overall"]["rms"] > 3.0
    for cam in ("rgb", "thermal"):
        assert e[cam]["per_view"] and 0 < e[cam]["coverage"]["fraction"] <= 1
    assert cal.homography.distance_m == 30.0 and cal.inputs_hash and cal.versions["rgbt"]
    assert cal.extra["sample_pair"]["kind"] == "check"


def test_end_to_end_report(flight_a, tmp_path):
    flight_dir, _, _ = flight_a
    assert main(["report", str(flight_dir / "calibration.json"), "--out", str(tmp_path / "rep")]) == 0
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"errors_scatter.png", "per_view_rms.png", "coverage.png", "overlay.png", "report.txt"} <= names


def test_calibration_file_is_small_and_the_sidecar_holds_the_errors(flight_a, tmp_path):
    """``rgbt calibrate`` writes calibration.json without the per-point errors and calibration.errors.json beside
    it with them (and the report's evidence); loading never needs the sidecar, the report reads it."""
    flight_dir, cal, _ = flight_a
    path, side = flight_dir / "calibration.json", flight_dir / "calibration.errors.json"
    assert path.stat().st_size < 100_000  # measured 32,498 B (full errors inside: 539,908 B)
    assert '"dx"' not in path.read_text() and cal.errors["details"] == "calibration.errors.json"
    doc = json.loads(side.read_text())
    reg = doc["errors"]["registration"]
    for name in ("homography", "homography_paper", "board_plane"):
        assert len(reg[name]["dx"]) == len(reg[name]["dy"]) == reg[name]["overall"]["n_points"] > 0
    assert len(doc["errors"]["checks"]["homography"]["dx"]) == cal.errors["checks"]["homography"]["overall"][
        "n_points"]
    pairs = doc["evidence"]["pairs"]
    assert len(pairs) == 14 and all(p["rgb"] and p["thermal"] for p in pairs.values())
    checks = doc["evidence"]["checks"]  # distances from the check board recorded in extra["inputs"]
    assert len(checks) == 3 and all(15 < c["distance_m"] < 45 for c in checks.values())
    assert cal.extra["inputs"]["check_board"] == str(flight_dir / "facade_board.yaml")
    # The calibration file alone loads the same; the report then has no per-point scatter, but is written.
    (tmp_path / "alone").mkdir()
    alone = load_calibration(shutil.copy(path, tmp_path / "alone" / "calibration.json"))
    assert alone.geometry_hash() == cal.geometry_hash() and alone.errors == cal.errors
    assert main(["report", str(tmp_path / "alone" / "calibration.json"), "--out", str(tmp_path / "rep")]) == 0
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert "report.txt" in names and "errors_scatter.png" not in names


def test_per_view_tables_only_with_verbose(flight_a, tmp_path, capsys):
    """Default: one summary line per calibrated camera; --verbose: the per-view table of each."""
    flight_dir, _, _ = flight_a
    rgb, th = mini_flight(flight_dir, tmp_path, n=8)
    argv = ["calibrate", "--board", str(flight_dir / "board.yaml"), "--rgb", str(rgb), "--thermal", str(th),
            "--rgb-camera", str(tmp_path / "rgb_cam.json"), "--distance-m", "30", "--holdout", "0", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "brief/calibration.json")]) == 0
    brief = capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "full/calibration.json"), "--verbose"]) == 0
    full = capsys.readouterr().out
    header = "view                              points  rms px  status"
    assert header not in brief and "view_003.png" not in brief
    (line,) = [ln for ln in brief.splitlines() if ln.startswith("thermal camera:")]
    assert "8 views" in line and "RMS" in line and "fx" in line and "quality" in line
    assert full.count(header) == 1 and all(f"view_{i:03d}.png" in full for i in range(8))
    assert len(full.splitlines()) >= len(brief.splitlines()) + 8
    for out in (brief, full):
        assert "wrote " + str(tmp_path) in out and "calibration.errors.json" in out


def test_calibrate_help_documents_every_option(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    p = sub.choices["calibrate"]
    for action in p._actions:
        assert action.help and action.help.strip(), action.option_strings
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    text = capsys.readouterr().out
    for opt in ("--board", "--rgb", "--thermal", "--out", "--distance-m", "--model-rgb", "--model-thermal",
                "--sweep", "--manifest", "--holdout", "--extrinsics", "--rgb-camera", "--check-rgb"):
        assert opt in text


def _run(capsys, *argv):
    rc = main(["calibrate", *map(str, argv), "--no-progress"])
    return rc, capsys.readouterr().err


def test_calibrate_bad_inputs(flight_a, tmp_path, capsys):
    flight_dir, _, _ = flight_a
    rgb, th = mini_flight(flight_dir, tmp_path)
    board = flight_dir / "board.yaml"
    cams = ["--rgb-camera", tmp_path / "rgb_cam.json", "--thermal-camera", tmp_path / "thermal_cam.json"]
    out = tmp_path / "cal.json"
    # Unpaired files: listed by name; --strict stops.
    (rgb / "view_099.jpg").write_bytes((rgb / "view_000.jpg").read_bytes())
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, "--strict", *cams)
    assert rc == 2 and "view_099.jpg" in err and "no thermal image" in err
    (rgb / "view_099.jpg").unlink()
    # An unreadable calibration is named.
    bad = tmp_path / "broken.json"
    bad.write_text("{")
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, "--rgb-camera", bad)
    assert rc == 2 and "broken.json" in err
    # No common tags in any pair (the thermal images show nothing): every pair is named.
    blank = tmp_path / "blank"
    blank.mkdir()
    for p in th.iterdir():
        cv2.imwrite(str(blank / p.name), np.full((512, 640), 90, np.uint8))
    (blank / "lonely.png").write_bytes((blank / "view_000.png").read_bytes())
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", blank, "--out", out, *cams)
    assert rc == 2 and "no image pair has tags seen by both cameras" in err
    assert "view_000.jpg" in err and "view_002.png" in err
    assert "warning: 1 thermal file(s) without a partner" in err and "lonely.png" in err  # listed, not fatal
    # Mismatched image sizes within one camera: the odd file is named.
    img = cv2.imread(str(rgb / "view_001.jpg"))
    cv2.imwrite(str(rgb / "view_001.jpg"), cv2.resize(img, (800, 600)))
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, *cams)
    assert rc == 2 and "do not all have the same size" in err and "view_001.jpg" in err and "800x600" in err
    # Nothing to pair at all.
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, err = _run(capsys, "--board", board, "--rgb", empty, "--thermal", th, "--out", out)
    assert rc == 2 and "no RGB/thermal image pairs" in err
    assert not out.exists()
