"""The quality verdict on the real photographs in ../shared/realdata (skipped when absent; ``$RGBT_REALDATA``
points elsewhere): real sets that calibrate well must not be refused. A weak set may be *poor* (warned about),
never *failed*."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.realdata import _detect, board_for, default_data_dir
from rgbt.intrinsics import calibrate_camera

DATA = default_data_dir()


def _need(name: str) -> Path:
    folder = DATA / name
    if not folder.is_dir():
        pytest.skip(f"real-data set {name} not found under {DATA} (the shared real photographs are absent)")
    return folder


def _verdict(dets, board, model="pinhole-radtan"):
    items = [d for d in dets if len(d) >= 6]
    return calibrate_camera(items, board, model, image_size=items[0].image_size, min_views=4).verdict


@pytest.mark.parametrize("cam", ["thermal_5003", "thermal_5270", "rgb_13020556_resized640", "rgb_13232653"])
def test_vimslab_cameras_are_not_refused(cam):
    root = _need("vimslab_thermal_rgb_checkerboard")
    board = board_for("vimslab_thermal_rgb_checkerboard")
    kind = "thermal" if cam.startswith("thermal") else "rgb"
    files = sorted(p for p in (root / cam).iterdir() if p.suffix.lower() in (".pgm", ".png"))
    v = _verdict([_detect(f, board, kind) for f in files], board)
    # 8 views each, the board never in most frame corners: good or poor, and never for a wrong board file
    assert v.status in ("good", "poor") and "board_mismatch" not in v.causes, (cam, v.reasons)
    # held-out / fit RMS measured 1.0-1.09 before the saddle step, 1.86 after it (thermal_5003: the fit RMS
    # halved, one view at 0.83 px): below the 2x at which the verdict calls it poor
    assert v.evidence["cross_validation"]["ratio"] < 2.0, v.evidence["cross_validation"]


def test_mrt_coded_board_is_good():
    root = _need("mrt_thermal_coded_checkerboard")
    board = board_for("mrt_thermal_coded_checkerboard")
    files = sorted((root / "images").glob("*.png"))[::3]
    v = _verdict([_detect(f, board, "thermal") for f in files], board)
    assert v.status == "good", v.reasons


def test_kalibr_tum_vi_fisheye_is_not_refused():
    root = _need("aprilgrid_rs_tag36h11")
    board = board_for("aprilgrid_rs_tag36h11")
    dets = [_detect(root / f"{n}.png", board, "auto") for n in ("TUM_VI", "right", "r45", "top")]
    v = _verdict(dets, board, "fisheye")
    assert v.status in ("good", "poor") and "board_mismatch" not in v.causes, v.reasons
