"""Decoding backends: corner order in both backends, pupil-apriltags' pixel convention, its destructor fix and
the error without it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import TAG_BOARD as BOARD
from helpers import board_homography, corner_errors, render_board_image, rig_board_views, rms_px, write_detect_images

import rgbt
from rgbt.board import Board
from rgbt.cli import main
from rgbt.detect import backends, detect


@pytest.fixture(scope="module")
def rig_views(rig):
    """Three rendered board views of the project's synthetic rig (RGB 2400x1800, thermal 640x512)."""
    return rig_board_views(rig)


@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    return write_detect_images(tmp_path_factory.mktemp("detect_images"))


@pytest.mark.parametrize("rz", [0.0, 90.0, 180.0, -125.0])
def test_corner_order_follows_the_tag(rz):
    """TL, TR, BR, BL are the tag's own corners whatever its rotation in the image, in both backends."""
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=10, ry=-15, rz=rz)
    img, truth = render_board_image(BOARD, H, size, blur=0.7, noise=1.0)
    for backend in ("opencv", "pupil"):
        d = detect(img, BOARD, camera="rgb", backend=backend)
        assert len(d) == len(BOARD.tag_ids)
        assert rms_px(corner_errors(d, BOARD, truth)) < 0.06


def test_pupil_backend_agrees_with_opencv():
    pytest.importorskip("pupil_apriltags")
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=20, ry=25, rz=30)
    img, truth = render_board_image(BOARD, H, size, blur=0.8, noise=1.0)
    cv_d = detect(img, BOARD, camera="rgb")
    # pupil's own corners (its +0.5 px convention and corner order converted), no refinement of ours
    pu_d = detect(img, BOARD, camera="rgb", backend="pupil", refine="none")
    assert cv_d.ids.tolist() == pu_d.ids.tolist() == BOARD.tag_ids.tolist()
    diff = np.linalg.norm(pu_d.corners - cv_d.corners, axis=2)
    assert diff.max() < 0.3 and np.abs((pu_d.corners - cv_d.corners).reshape(-1, 2).mean(axis=0)).max() < 0.05
    assert rms_px(corner_errors(pu_d, BOARD, truth)) < 0.15
    # the +0.5 px convention offset would show up as a mean shift; without it the raw corners are 0.5 px off
    raw = backends.decode_pupil(img, BOARD, "none")
    k = np.argsort(raw.ids)
    assert np.abs((raw.corners[k] + 0.5 - truth[np.searchsorted(BOARD.tag_ids, raw.ids[k]), :4]).mean()) > 0.4
    with pytest.raises(ValueError, match="2-bit border"):
        detect(img, Board(rows=2, cols=2, tag_size_m=0.08, tag_spacing_m=0.02, border_bits=2), backend="pupil")


def test_pupil_detector_is_freed_without_crashing(rig_views, tmp_path):
    """pupil-apriltags 1.0.4 segfaults when a detector that has seen a few large images is freed (at exit)."""
    pytest.importorskip("pupil_apriltags")
    names = []  # with the library's own destructor, these six images crash the process when it is freed
    for i, v in enumerate(rig_views):
        for kind, img in (("rgb", cv2.cvtColor(v.rgb, cv2.COLOR_RGB2GRAY)), ("thermal", 255 - v.thermal)):
            names.append(str(tmp_path / f"{kind}{i}.png"))
            cv2.imwrite(names[-1], img)
    script = tmp_path / "free_detector.py"
    script.write_text(
        "import gc, sys, cv2\n"
        "from rgbt.detect.backends import pupil_detector\n"
        "det = pupil_detector('tag36h11', 1.0)\n"
        "n = [len(det.detect(cv2.imread(p, 0))) for p in sys.argv[1:]]\n"
        "del det\n"
        "pupil_detector.cache_clear()\n"
        "gc.collect()\n"
        "print('freed', n)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(rgbt.__file__).resolve().parents[1])}
    res = subprocess.run([sys.executable, str(script), *names], capture_output=True, text=True, env=env,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-500:]
    assert res.stdout.startswith("freed [")


def test_missing_pupil_apriltags_is_a_clear_error(monkeypatch, image_dir, capsys):
    backends.pupil_detector.cache_clear()
    monkeypatch.setitem(sys.modules, "pupil_apriltags", None)  # "import pupil_apriltags" now fails
    img = np.full((100, 100), 255, np.uint8)
    with pytest.raises(ImportError, match="pip install"):
        detect(img, BOARD, backend="pupil")
    rc = main(["detect", "--board", str(image_dir / "board.yaml"), str(image_dir / "thermal_1.png"),
               "--backend", "pupil", "--no-progress"])
    assert rc == 2 and "pupil-apriltags" in capsys.readouterr().err
    backends.pupil_detector.cache_clear()
