"""``rgbt calibrate-camera`` on a circle grid: unbiased circle centres (issue 9), recorded in the camera file."""

from __future__ import annotations

import cv2
import yaml
from helpers import THERMAL_CIRCLES, circle_rig, circle_views

from rgbt.cli import main
from rgbt.intrinsics import load_camera


def test_cli_calibrates_circle_grids_with_unbiased_centres(tmp_path, capsys):
    rig = circle_rig(THERMAL_CIRCLES, seed=6, thermal_ink="cold")
    views, _ = circle_views(rig, THERMAL_CIRCLES, 10, seed=3, fill=(0.4, 0.8))
    images = tmp_path / "thermal"
    images.mkdir()
    for i, v in enumerate(views):
        cv2.imwrite(str(images / f"view_{i:02d}.png"), v.thermal)
    board = tmp_path / "board.yaml"
    board.write_text(yaml.safe_dump({**THERMAL_CIRCLES.to_dict(), "circle_diameter_m": 0.06}))
    out = tmp_path / "thermal.json"
    rc = main(["calibrate-camera", "--board", str(board), "--images", str(images), "--out", str(out),
               "--camera", "thermal", "--no-progress"])
    assert rc == 0, capsys.readouterr()
    cam = load_camera(out)
    cc = cam.extra["circle_centres"]
    assert cam.views_used == 10 and cc["radius_source"] == "board file" and cc["mean_correction_px"] > 0.5
    assert abs(cam.K[0, 0] / rig.thermal.K[0, 0] - 1) < 0.003 and cam.rms_px < 0.2
