"""``rgbt calibrate-camera`` and ``rgbt calibrate`` refuse a calibration that failed its quality check: exit 4, the
cause in plain words, nothing written (an existing file untouched) unless ``--force``, which writes it marked
``quality: failed``; ``rgbt report`` shows the verdict. Good rendered flights stay good."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml
from helpers import copy_views, mini_flight

from rgbt.calibration import load_calibration
from rgbt.cli import main
from rgbt.commands.calibrate_camera import EXIT_QUALITY_FAILED
from rgbt.errors import CalibrationError, CalibrationQualityError
from rgbt.intrinsics import load_camera
from rgbt.intrinsics.quality import check_calibration_quality

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, calibrated many ways


@pytest.fixture
def wrong_board(flight_dir, tmp_path):
    """The rendered flight's 6x8 board, described by a board file that says 5x7."""
    d = yaml.safe_load((flight_dir / "board.yaml").read_text())
    assert (d["rows"], d["cols"]) == (6, 8)
    d.update(rows=5, cols=7)
    p = tmp_path / "board_5x7.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def _calibrate_camera(capsys, board, images, out, *extra):
    rc = main(["calibrate-camera", "--board", str(board), "--images", str(images), "--out", str(out),
               "--camera", "thermal", "--no-progress", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_wrong_board_file_is_refused_and_nothing_is_written(flight_dir, wrong_board, tmp_path, capsys):
    images = copy_views(flight_dir / "board" / "thermal", tmp_path / "thermal", 10)
    out = tmp_path / "cam.json"
    rc, text, err = _calibrate_camera(capsys, wrong_board, images, out)
    assert rc == EXIT_QUALITY_FAILED == 4
    assert "failed its quality check" in err and f"{out} was not written" in err
    # the most likely cause first, with both grids (the detector does not report ids the file lacks, so the
    # rows are a lower bound unless it does)
    first = err.splitlines()[1]
    assert first.startswith("  - the board file says 5×7 tags but the detections fit a"), err
    assert "6×8 grid" in first or "a grid 8 tags wide" in first, first
    assert "quality: failed" in text and not out.exists()
    # An existing file is left exactly as it was.
    out.write_text('{"keep": "me"}\n')
    before = out.read_bytes()
    rc, _, err = _calibrate_camera(capsys, wrong_board, images, out)
    assert rc == 4 and out.read_bytes() == before and "an existing file is left as it was" in err
    # --force writes it, marked failed (and a dataset would refuse it).
    rc, text, _ = _calibrate_camera(capsys, wrong_board, images, out, "--force")
    assert rc == 0 and f"wrote {out}" in text and "written anyway (--force)" in text
    q = json.loads(out.read_text())["quality"]
    assert q["status"] == "failed" and q["forced"] is True and q["causes"][0] == "board_mismatch"
    assert "the board file says 5×7" in q["reasons"][0]
    # this forced calibration is nonsense (fx ~ 1e-5 px): the strict loader refuses it, naming the key
    with pytest.raises(CalibrationError, match=r"cam.json: camera_matrix: fx = .* is not a plausible focal length"):
        load_camera(out)


def test_the_right_board_file_writes_a_good_calibration(flight_dir, tmp_path, capsys):
    images = copy_views(flight_dir / "board" / "thermal", tmp_path / "thermal", 10)
    out = tmp_path / "cam.json"
    rc, text, _ = _calibrate_camera(capsys, flight_dir / "board.yaml", images, out)
    assert rc == 0 and out.exists()
    q = load_camera(out).extra["quality"]
    assert q["status"] in ("good", "poor") and "board_mismatch" not in q["causes"], q
    assert q["evidence"]["cross_validation"]["ratio"] < 1.5 and q["evidence"]["rms_px"] < 0.5


def test_help_documents_the_exit_codes(capsys):
    for cmd in ("calibrate-camera", "calibrate"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "exit codes:" in text and "--force" in text
        assert "4  the calibration failed its quality check" in text and "2  bad input" in text


def _shuffled_flight(flight_dir, tmp_path, n=6):
    """``n`` board pairs whose thermal images are each paired with the next view's RGB image (true cameras given)."""
    rgb, th = mini_flight(flight_dir, tmp_path, n)
    shifted = tmp_path / "thermal_shifted"
    shifted.mkdir()
    files = sorted(th.iterdir())
    for i, f in enumerate(files):
        shutil.copy(f, shifted / files[(i + 1) % len(files)].name)
    return rgb, shifted


def test_wrongly_paired_rig_is_refused_unless_forced(flight_dir, tmp_path, capsys):
    rgb, th = _shuffled_flight(flight_dir, tmp_path)
    out = tmp_path / "calibration.json"
    argv = ["calibrate", "--board", str(flight_dir / "board.yaml"), "--rgb", str(rgb), "--thermal", str(th),
            "--rgb-camera", str(tmp_path / "rgb_cam.json"), "--thermal-camera", str(tmp_path / "thermal_cam.json"),
            "--out", str(out), "--no-progress"]
    rc = main(argv + ["--report", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 4 and not out.exists() and not (tmp_path / "rep").exists()
    assert "rgbt calibrate: the calibration failed its quality check" in err
    assert "paired wrongly" in err.splitlines()[1], err
    rc = main(argv + ["--force", "--report", str(tmp_path / "rep")])
    text = capsys.readouterr().out
    assert rc == 0 and out.exists() and "written anyway (--force)" in text
    calib = load_calibration(out)
    assert calib.extra["quality"]["status"] == "failed" and calib.extra["quality"]["forced"]
    with pytest.raises(CalibrationQualityError, match="failed its quality check: the image pairs do not agree"):
        check_calibration_quality(calib)
    assert check_calibration_quality(calib, accept=True) == "failed"
    report = (tmp_path / "rep" / "report.txt").read_text()
    assert "quality: failed (written with --force)" in report and "The quality check says failed" in report
    assert "quality of the rgb camera" not in report  # given cameras without a record of their own


def test_good_flights_are_good_in_the_file(flight_a):
    flight_dir, cal, _ = flight_a
    d = json.loads((flight_dir / "calibration.json").read_text())
    assert d["quality"]["status"] == "good", d["quality"]
    assert d["quality"]["evidence"]["cameras"] == {"rgb": "good", "thermal": "good"}
    for cam in ("rgb", "thermal"):
        assert d[cam]["quality"]["status"] == "good", d[cam]["quality"]
    assert check_calibration_quality(cal) == "good"
