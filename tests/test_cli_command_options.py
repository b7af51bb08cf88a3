"""Options of ``rgbt detect``, ``calibrate-camera``, ``report``, ``preview`` and ``demo`` through the command line,
each by an effect (issue 13); small inputs only."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import yaml
from helpers import TAG_BOARD, board_homography, copy_views, render_board_image, report_calibration, small_report_rig

from rgbt.calibration import load_calibration
from rgbt.cli import main
from rgbt.synthetic import load_ground_truth, make_rig

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, calibrated many ways


# ------------------------------------------------------------------------------------------------ detect
@pytest.fixture(scope="module")
def board_image(tmp_path_factory):
    """A 640x480 render of TAG_BOARD (blur 0.8, noise 2), its inverted copy, the board file and the true corners."""
    d = tmp_path_factory.mktemp("cli_detect")
    size = (640, 480)
    img, truth = render_board_image(TAG_BOARD, board_homography(TAG_BOARD, size, 700, 1.0, rx=15), size, blur=0.8,
                                    noise=2.0)
    cv2.imwrite(str(d / "dark_tags.png"), img)
    cv2.imwrite(str(d / "light_tags.png"), 255 - img)
    (d / "board.yaml").write_text(yaml.safe_dump(TAG_BOARD.to_dict()))
    return d, truth


def _detect(d, capsys, *argv):
    rc = main(["detect", "--board", str(d / "board.yaml"), *map(str, argv), "--no-progress"])
    return rc, capsys.readouterr().out


def _corner_rms(d, truth, capsys, *argv):
    rc, out = _detect(d, capsys, d / "dark_tags.png", "--json", *argv)
    assert rc == 0
    (j,) = json.loads(out)
    ids, corners = np.array(j["ids"]), np.array(j["corners"])
    assert len(ids) == len(TAG_BOARD.tag_ids)
    e = corners - truth[np.searchsorted(TAG_BOARD.tag_ids, ids), :4]
    return float(np.sqrt((e**2).sum(-1).mean()))


def test_detect_refine(board_image, capsys):
    """--refine: the sub-pixel method decides the corner error against the exact truth."""
    d, truth = board_image
    rms = {r: _corner_rms(d, truth, capsys, "--refine", r) for r in ("none", "subpix", "edges", "template")}
    assert rms["none"] > 0.5  # measured 0.76 px: the decoder's corners
    assert 0.1 < rms["subpix"] < 0.45  # measured 0.29 px (cv2.cornerSubPix)
    assert rms["edges"] < 0.04 and rms["template"] < 0.042  # measured 0.026 and 0.028 px


def test_detect_camera_and_debug_dir(board_image, tmp_path, capsys):
    """--camera: light tags on a dark plate are what a thermal camera shows, a remark for an RGB one;
    --debug-dir: the preprocessed image as the decoder saw it, with the detections drawn."""
    d, _ = board_image
    rc, out = _detect(d, capsys, d / "light_tags.png", "--camera", "rgb")
    assert rc == 0 and "19 tags (inverted polarity)" in out and "light tags on a dark plate" in out
    rc, out = _detect(d, capsys, d / "light_tags.png", "--camera", "thermal")
    assert rc == 0 and "19 tags (inverted polarity)" in out and "light tags on a dark plate" not in out
    rc, out = _detect(d, capsys, d / "light_tags.png", "--camera", "thermal", "--json")
    assert json.loads(out)[0]["camera"] == "thermal"
    dbg = tmp_path / "debug"
    rc, out = _detect(d, capsys, d / "dark_tags.png", "--debug-dir", dbg)
    assert rc == 0 and f"debug images written to {dbg}" in out
    (png,) = dbg.iterdir()
    drawn = cv2.imread(str(png))
    assert png.name == "dark_tags.detect.png" and drawn.ndim == 3
    assert (np.abs(drawn.astype(int) - drawn.mean(axis=2, keepdims=True)) > 40).any()  # coloured drawings


# ---------------------------------------------------------------------------------------- calibrate-camera
def test_calibrate_camera_model_min_views_and_centres(flight_dir, tmp_path, capsys):
    """--model: the lens model fitted; --min-views: fewer usable views is an error; --include-centres: 5 points
    per tag instead of 4."""
    images = copy_views(flight_dir / "board" / "thermal", tmp_path / "thermal", 6)
    board = str(flight_dir / "board.yaml")

    def run(out, *extra):
        return main(["calibrate-camera", "--board", board, "--images", str(images), "--out", str(out),
                     "--camera", "thermal", "--no-progress", *extra])

    assert run(tmp_path / "fisheye.json", "--model", "fisheye", "--include-centres", "--min-views", "6") == 0
    assert run(tmp_path / "radtan.json") == 0
    fish, radtan = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("fisheye", "radtan"))
    assert fish["model"] == "fisheye" and len(fish["dist_coeffs"]) == 4
    assert radtan["model"] == "pinhole-radtan" and len(radtan["dist_coeffs"]) == 5
    assert fish["points_used"] * 4 == radtan["points_used"] * 5  # measured 970 and 776
    capsys.readouterr()
    assert run(tmp_path / "seven.json", "--min-views", "7") == 2
    assert "only 6 usable views of 6 (need at least 7)" in capsys.readouterr().err
    assert not (tmp_path / "seven.json").exists()


# ------------------------------------------------------------------------------------------------ report
def test_report_overlay_of_given_images(tmp_path, capsys):
    """--rgb-image/--thermal-image: the overlay is drawn from those images (this file records no image paths
    for its sample pair, so without them there is no overlay)."""
    cal = report_calibration(small_report_rig(), tmp_path / "cal", n_pairs=10, n_checks=2)
    assert main(["report", str(cal), "--out", str(tmp_path / "default")]) == 0
    assert not (tmp_path / "default" / "overlay.png").exists()
    assert (tmp_path / "default" / "report.txt").exists()
    capsys.readouterr()
    for name in ("scene_0", "scene_1"):
        rgb, thermal = tmp_path / f"cal/rgb/{name}.jpg", tmp_path / f"cal/thermal/{name}.png"
        assert main(["report", str(cal), "--out", str(tmp_path / name), "--rgb-image", str(rgb),
                     "--thermal-image", str(thermal)]) == 0
        assert f"wrote {tmp_path / name / 'overlay.png'}" in capsys.readouterr().out
    a, b = (cv2.imread(str(tmp_path / n / "overlay.png")) for n in ("scene_0", "scene_1"))
    assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).mean() > 2.0  # two different scenes


# ------------------------------------------------------------------------------------------------ preview
def test_preview_manifest_classes_and_mask_frame(data, tmp_path, capsys):
    """--manifest: the pairs of a CSV; --classes: each label's colour in the mask panel; --mask-frame rgb: masks
    drawn on the RGB images (a thermal-size mask is refused there)."""
    csv = tmp_path / "pairs.csv"
    csv.write_text("rgb,thermal,mask\n" + "".join(
        f"{data}/clean/rgb/scene_{i:03d}.jpg,{data}/clean/thermal/scene_{i:03d}.png,{data}/clean/masks/scene_{i:03d}.png\n"
        for i in (2, 0)))
    colours = [[250, 1, 2], [3, 250, 4], [5, 6, 250], [250, 250, 7], [8, 250, 250]]
    classes = tmp_path / "classes.json"
    classes.write_text(json.dumps({"classes": [{"label": i, "name": f"c{i}", "colour": c}
                                               for i, c in enumerate(colours)], "ignore_index": 255}))
    out = tmp_path / "pv"
    argv = ["preview", "--manifest", str(csv), "--calibration", str(data / "calibration.json"), "--out", str(out),
            "--index", "0", "1"]
    assert main([*argv, "--classes", str(classes)]) == 0
    written = [line.split("wrote ", 1)[1] for line in capsys.readouterr().out.splitlines()]
    assert len(written) == 2
    panel = cv2.imread(written[0])[..., ::-1].reshape(-1, 3)
    found = {i for i, c in enumerate(colours) if (panel == c).all(axis=1).any()}
    assert found == {0, 1, 2, 3, 4}
    assert main([*argv, "--out", str(tmp_path / "plain")]) == 0  # the default palette has none of those colours
    plain = cv2.imread(str(tmp_path / "plain" / written[0].rsplit("/", 1)[1]))[..., ::-1].reshape(-1, 3)
    assert not any((plain == c).all(axis=1).any() for c in colours)
    capsys.readouterr()
    rgb_masks = tmp_path / "rgb_masks"
    rgb_masks.mkdir()
    for i in range(3):
        cv2.imwrite(str(rgb_masks / f"scene_{i:03d}.png"), np.full((600, 800), 2, np.uint8))
    folders = ["preview", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"),
               "--calibration", str(data / "calibration.json"), "--classes", str(classes)]
    assert main([*folders, "--masks", str(rgb_masks), "--mask-frame", "rgb", "--out", str(tmp_path / "rgbf")]) == 0
    panel = cv2.imread(str(next((tmp_path / "rgbf").iterdir())))[..., ::-1].reshape(-1, 3)
    assert (panel == colours[2]).all(axis=1).sum() > 160 * 128 * 0.9  # the whole mask panel is label 2
    capsys.readouterr()
    assert main([*folders, "--masks", str(data / "clean/masks"), "--mask-frame", "rgb", "--out",
                 str(tmp_path / "bad")]) == 2
    assert "160x128" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ demo
def test_demo_seed_distance_and_no_training_scenes(tmp_path, capsys):
    """rgbt demo, small: --seed picks the rig (the truth written is make_rig(seed)'s), --distance-m the default
    homography's plane, --scenes 0 no training folder (the tensor is served from a facade); --views/--facades
    the numbers of pairs rendered."""
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--views", "8", "--facades", "1", "--scenes", "0", "--seed", "1",
               "--rgb-size", "480x360", "--distance-m", "25", "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert len(list((out / "flight/board/rgb").iterdir())) == 8
    assert len(list((out / "flight/facade/thermal").iterdir())) == 1
    assert not (out / "train").exists() and "serving an RGBT tensor from the first facade scene" in text
    truth = load_ground_truth(out / "flight")["rig"]
    assert np.allclose(truth.extrinsics.t_m, make_rig(1, (480, 360)).t)
    assert not np.allclose(truth.extrinsics.t_m, make_rig(0, (480, 360)).t)
    cal = load_calibration(out / "calibration.json")
    assert cal.homography.distance_m == 25.0
    assert "--distance-m 25" in text and "far facades, H(25 m)" in text
    # the estimate is near the seed-1 truth (measured 0.96 mm; the seed-0 rig is 45 mm away)
    assert np.linalg.norm(cal.extrinsics.t_m - truth.extrinsics.t_m) < 1.5e-3
    assert "rig translation (mm)" in text
    shutil.rmtree(out)


# ------------------------------------------------------------------------------------------ inspect, --version
def test_inspect_json_of_a_calibration(data, capsys):
    """inspect --json: the calibration's summary as JSON (its geometry hash, both cameras)."""
    cal = data / "calibration.json"
    assert main(["inspect", "--json", str(cal)]) == 0
    (info,) = json.loads(capsys.readouterr().out)
    assert info["kind"] == "calibration" and info["geometry_hash"] == load_calibration(cal).geometry_hash()
    assert info["thermal"]["image_size"] == [160, 128] and info["rgb"]["image_size"] == [800, 600]
    assert main(["inspect", str(cal)]) == 0
    assert "rgbt calibration" in capsys.readouterr().out


def test_version(capsys):
    """rgbt --version: the package's version."""
    import rgbt

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"rgbt {rgbt.__version__}"


def test_the_command_turns_numpys_huge_pages_off_unless_asked(tmp_path):
    """``rgbt`` (``cli.main``) sets ``NUMPY_MADVISE_HUGEPAGE=0`` before numpy loads, so numpy asks for no transparent
    huge pages; a value the caller set is kept, and a process that imported numpy first is left alone."""
    import os
    import subprocess
    import sys

    code = ("import sys, rgbt.cli as cli; early = 'numpy' in sys.modules; {pre}cli._numpy_without_huge_pages(); "
            "import os, numpy; print(early, os.environ.get('NUMPY_MADVISE_HUGEPAGE'), "
            "numpy._core.multiarray._get_madvise_hugepage())")
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}

    def run(pre="", **extra):
        out = subprocess.run([sys.executable, "-c", code.format(pre=pre)], env={**env, **extra}, capture_output=True,
                             text=True, check=True, timeout=60).stdout.split()
        return out

    assert run() == ["False", "0", "False"]  # importing rgbt.cli does not load numpy; the switch is set in time
    assert run(NUMPY_MADVISE_HUGEPAGE="1") == ["False", "1", "True"]
    assert run(pre="import numpy; ") == ["False", "None", "True"]  # numpy first: nothing changed
