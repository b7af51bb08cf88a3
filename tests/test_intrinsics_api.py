"""calibrate_camera end to end on rendered board images (detection included)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import FOCAL_TOL, detections_shared, focal_errors, interior, max_model_difference_px

from rgbt.board import load_board
from rgbt.calibration import CameraModel
from rgbt.detect import detect_files
from rgbt.intrinsics import calibrate_camera

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, detected in several tests


@pytest.fixture(scope="module")
def flight_detections(flight_dir, detections_store):
    """Detections in the rendered synthetic flight (24 board views per camera), once per module."""
    board = load_board(flight_dir / "board.yaml")
    out = {}
    for name in ("rgb", "thermal"):
        with detections_shared(detections_store):  # a module fixture: set up before shared_detections
            dets, bad = detect_files([flight_dir / "board" / name], board, camera=name, progress=False)
        assert not bad
        out[name] = dets
    return board, out


@pytest.mark.parametrize("name", ["rgb", "thermal"])
def test_end_to_end_on_rendered_images(flight_detections, flight_truth, name):
    board, dets = flight_detections
    truth = CameraModel.from_dict(flight_truth["calibration"][name])
    res = calibrate_camera(dets[name], board)
    assert truth.width >= (2400 if name == "rgb" else 640)
    assert res.camera.image_size == truth.image_size
    assert res.camera.views_used >= 20
    assert np.all(focal_errors(res, truth) < FOCAL_TOL[name]), (res.camera.K, truth.K)
    assert res.rms_px <= (0.3 if name == "rgb" else 0.5)
    assert max_model_difference_px(res.camera, truth, interior(res.coverage.cells)) < 0.5
    assert res.view_paths[0].endswith(("view_000.jpg", "view_000.png"))
    assert name in res.name

