"""``rgbt calibrate-camera``: a folder of board images to one camera file; errors name the folder and files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import FOCAL_TOL, copy_views

from rgbt.calibration import CameraModel
from rgbt.cli import main
from rgbt.intrinsics import load_camera

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, detected in several tests


def test_cli_calibrates_a_folder_and_skips_a_bad_image(flight_dir, flight_truth, tmp_path, capsys):
    images = copy_views(flight_dir / "board" / "thermal", tmp_path / "thermal", 8)
    (images / "broken.png").write_bytes(b"not a png")
    out = tmp_path / "out" / "thermal.json"
    argv = ["calibrate-camera", "--board", str(flight_dir / "board.yaml"), "--images", str(images),
            "--camera", "thermal", "--no-progress"]
    rc = main([*argv, "--out", str(tmp_path / "brief.json")])
    brief = capsys.readouterr()
    assert rc == 3
    # Default: one summary line, no per-view table; the skipped image named once, on stderr.
    (line,) = [ln for ln in brief.out.splitlines() if ln.startswith("thermal camera (")]
    assert "8 views (1 not used)" in line and "RMS" in line and "fx" in line and "quality" in line
    assert "rms px" not in brief.out and "view_000.png" not in brief.out
    (skip,) = [ln for ln in brief.err.splitlines() if "broken.png" in ln]
    assert skip.count("broken.png") == 1 and "skipped unreadable image" in skip
    rc = main([*argv, "--out", str(out), "--verbose"])
    text = capsys.readouterr().out
    assert rc == 3  # written, but an image was skipped (issue 10: the documented "something was skipped" code)
    assert "view_000.png" in text and "view_007.png" in text and "rms px" in text
    (row,) = [ln for ln in text.splitlines() if "broken.png" in ln]  # the table's row names the file once
    assert row.count("broken.png") == 1 and "unreadable" in row
    assert f"wrote {out}" in text
    assert "warning: only 8 views" in brief.out
    cam = load_camera(out)
    truth = CameraModel.from_dict(flight_truth["calibration"]["thermal"])
    assert cam.views_used == 8 and cam.model == "pinhole-radtan"
    assert abs(cam.K[0, 0] / truth.K[0, 0] - 1) < FOCAL_TOL["thermal"]
    assert cam.extra["rejected_views"][0]["path"].endswith("broken.png")
    # 8 views: a plain-words warning that more would be better
    assert "warning: only 8 views" in text


def test_cli_errors_name_the_folder_and_files(flight_dir, tmp_path, capsys):
    board = str(flight_dir / "board.yaml")
    few = copy_views(flight_dir / "board" / "thermal", tmp_path / "few", 3)
    cv2.imwrite(str(few / "blank.png"), np.full((512, 640), 128, np.uint8))
    rc = main(["calibrate-camera", "--board", board, "--images", str(few), "--out", str(tmp_path / "x.json"),
               "--camera", "thermal", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"thermal camera ({few}): only 3 usable views of 4 (need at least 4)" in err
    assert "blank.png" in err
    assert not (tmp_path / "x.json").exists()

    mixed = copy_views(flight_dir / "board" / "thermal", tmp_path / "mixed", 4)
    small = cv2.resize(cv2.imread(str(mixed / "view_000.png")), (320, 256))
    cv2.imwrite(str(mixed / "view_small.png"), small)
    rc = main(["calibrate-camera", "--board", board, "--images", str(mixed), "--out", str(tmp_path / "y.json"),
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "different sizes" in err and "640x512: view_000.png" in err and "320x256: view_small.png" in err

    rc = main(["calibrate-camera", "--board", board, "--images", str(tmp_path / "nothing"),
               "--out", str(tmp_path / "z.json")])
    assert rc == 2 and "nothing: not a folder of images" in capsys.readouterr().err

