"""Issue 10: every multi-file command keeps going past a bad file, names it with its reason, exits 3 and keeps
what it produced; a decompression bomb or a corrupt file among good images is one skipped file, not a crash."""

from __future__ import annotations

import json
import shutil

import pytest
from helpers import copy_views, jpeg_with_size, mini_flight, png_bomb

from rgbt.cli import main
from rgbt.dataset import RGBTDataset
from rgbt.errors import ImageReadError

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, detected in several tests


def _bad_files(folder, stem: str) -> list:
    """A 312-byte PNG claiming 60000x60000, a JPEG whose header claims 30000x22500, a truncated PNG."""
    bomb = folder / f"{stem}_bomb.png"
    bomb.write_bytes(png_bomb())
    good_png = sorted(p for p in folder.iterdir() if p.suffix == ".png")
    small_jpeg = folder / f"{stem}_sof.jpg"
    import cv2
    import numpy as np

    ok, enc = cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))
    small_jpeg.write_bytes(jpeg_with_size(enc.tobytes(), 30000, 22500))
    truncated = folder / f"{stem}_truncated.png"
    src = good_png[0].read_bytes() if good_png else png_bomb(64, 64)
    truncated.write_bytes(src[: len(src) // 3])
    return [bomb, small_jpeg, truncated]


def test_calibrate_camera_skips_bombs_and_corrupt_files_writes_and_exits_3(flight_dir, tmp_path, capsys):
    images = copy_views(flight_dir / "board/thermal", tmp_path / "thermal", 8)
    bad = _bad_files(images, "zz")
    out = tmp_path / "thermal.json"
    rc = main(["calibrate-camera", "--board", str(flight_dir / "board.yaml"), "--images", str(images),
               "--out", str(out), "--camera", "thermal", "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 3, captured.err
    assert "Traceback" not in captured.err
    for p in bad:
        assert str(p) in captured.err + captured.out
    assert "60000x60000" in captured.err and "30000x22500" in captured.err
    cam = json.loads(out.read_text())
    assert cam["views_used"] == 8


def test_calibrate_skips_an_unreadable_image_writes_and_exits_3(flight_dir, tmp_path, capsys):
    rgb, th = mini_flight(flight_dir, tmp_path, n=4)
    (th / "view_003.png").write_bytes(png_bomb())  # the thermal twin of view 3 is a bomb now
    out = tmp_path / "calibration.json"
    rc = main(["calibrate", "--board", str(flight_dir / "board.yaml"), "--rgb", str(rgb), "--thermal", str(th),
               "--rgb-camera", str(tmp_path / "rgb_cam.json"), "--thermal-camera", str(tmp_path / "thermal_cam.json"),
               "--holdout", "0", "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 3, captured.err
    assert "Traceback" not in captured.err
    assert str(th / "view_003.png") in captured.err and "60000x60000" in captured.err
    assert json.loads(out.read_text())["schema"] == "rgbt.calibration/1"


def test_export_skips_a_bomb_names_it_in_the_manifest_and_exits_3(flight_dir, tmp_path, capsys):
    rgb, th = tmp_path / "rgb", tmp_path / "thermal"
    copy_views(flight_dir / "facade/rgb", rgb, 3)
    copy_views(flight_dir / "facade/thermal", th, 3)
    shutil.copy(th / "scene_000.png", th / "scene_009.png")
    (rgb / "scene_009.jpg").write_bytes(png_bomb())  # a PNG bomb named .jpg: the header decides, not the name
    from rgbt.calibration import save_calibration
    from rgbt.synthetic import load_ground_truth

    cal = save_calibration(load_ground_truth(flight_dir)["rig"], tmp_path / "calibration.json")
    out = tmp_path / "shards"
    rc = main(["export", "--calibration", str(cal), "--rgb", str(rgb), "--thermal", str(th), "--out", str(out),
               "--quiet"])
    captured = capsys.readouterr()
    assert rc == 3 and "Traceback" not in captured.err
    assert "scene_009.jpg" in captured.err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["num_samples"] == 3 and manifest["num_skipped"] == 1 and len(manifest["samples"]) == 3
    assert any("scene_009.jpg" in json.dumps(s) for s in manifest["skipped"])


def test_dataset_names_the_bomb_with_an_image_read_error(flight_dir, tmp_path):
    rgb, th = tmp_path / "rgb", tmp_path / "thermal"
    copy_views(flight_dir / "facade/rgb", rgb, 1)
    copy_views(flight_dir / "facade/thermal", th, 1)
    (th / "scene_000.png").write_bytes(png_bomb())
    from rgbt.synthetic import load_ground_truth

    ds = RGBTDataset.from_folders(rgb, th, calibration=load_ground_truth(flight_dir)["rig"], distance_m=30.0)
    with pytest.raises(ImageReadError, match=r"scene_000.png: image claims 60000x60000 pixels"):
        ds[0]
