"""Checks on the real photographs in ../shared/realdata (skipped, with the reason, when it is absent;
``$RGBT_REALDATA`` points elsewhere). The benchmark itself is ``benchmarks/realdata.py``, outside the wheel.

The unit tests (test_io.py, test_patterns.py) stand on their own; these measure the same code on what
real cameras produce. The photographs are read in place, never copied into the repository.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks.realdata import (
    APRILGRID_EXPECTED,
    _check_aprilgrid,
    _check_mrt,
    _check_sean,
    _check_vimslab,
    board_for,
    boards_for,
    default_data_dir,
)
from rgbt.detect import detect_file
from rgbt.intrinsics import calibrate_camera
from rgbt.io import read_thermal

DATA = default_data_dir()


def _need(name: str):
    folder = DATA / name
    if not folder.is_dir():
        pytest.skip(f"real-data set {name} not found under {DATA} (the shared real photographs are absent)")
    return folder


def test_m2ea_rjpeg_raw_counts():
    root = _need("m2ea_dji_irmapper")
    raw, info = read_thermal(root / "M2EA_IR.JPG")
    assert raw.shape == (512, 640) and raw.dtype == np.uint16 and info["source"] == "dji_rjpeg"
    assert info["segments"] == 11 and "MAVIC2-ENTERPRISE-ADVANCED" in info["camera"]
    assert 15000 < raw.min() < raw.max() < 20000  # ~17120..18176 in this image
    # The visible picture's palette scalar follows the raw counts (better than its luminance does).
    pal, pinfo = read_thermal(root / "M2EA_IR.JPG", "palette")
    grey, _ = read_thermal(root / "M2EA_IR.JPG", "grey")

    def rank(a):
        return np.argsort(np.argsort(a.ravel())).astype(float)

    r_pal = np.corrcoef(rank(pal), rank(raw))[0, 1]
    r_lum = np.corrcoef(rank(grey), rank(raw))[0, 1]
    assert r_pal > 0.98 and r_pal > r_lum


def test_kalibr_grid_ids_run_right_to_left_with_upright_tags():
    """Kalibr draws tag 0 at the bottom-left with its tags rotated 180° from OpenCV's corner order:
    only the right_to_left layout fits real grids with one homography."""
    root = _need("aprilgrid_rs_tag36h11")
    board = board_for("aprilgrid_rs_tag36h11", DATA)
    assert board.id_order == "right_to_left"
    for name in ("EuRoC", "TUM_VI"):
        d = detect_file(root / f"{name}.png", board)
        keys, uv = d.keypoints(include_centres=False)
        err = {}
        for order in ("right_to_left", "bottom_up"):
            X = replace(board, id_order=order).keypoint_positions(keys)[:, :2]
            H, _ = cv2.findHomography(X, uv, 0)
            err[order] = np.median(np.linalg.norm(cv2.perspectiveTransform(X[None], H)[0] - uv, axis=1))
        assert err["right_to_left"] < 5 and err["bottom_up"] > 30, err


@pytest.fixture(scope="module")
def aprilgrid_rows():
    return {r.item: r for r in _check_aprilgrid(_need("aprilgrid_rs_tag36h11"), False)}


# Every image now gives aprilgrid-rs' expected count. Until the detector recovered predicted tags by
# matching their pattern in a locally rectified patch (and retrying them as neighbours were found), the
# grazing TUM-VI views gave right 32/36 and top 32/36; two_boards gave 36/72 with one 6 x 6 board for both.
@pytest.mark.parametrize("name", list(APRILGRID_EXPECTED))
def test_aprilgrid_expected_counts(aprilgrid_rows, name):
    row = aprilgrid_rows[name]
    assert row.values["tags"] == APRILGRID_EXPECTED[name] and row.ok, (name, row.found, row.note)


def test_two_boards_are_two_grids_with_ids_0_to_71(aprilgrid_rows):
    """two_boards.png: the left grid carries ids 0-35 and the right one 36-71 (read off the image), so the
    table detects one 6 x 6 board per id range and sums them."""
    boards = boards_for("aprilgrid_rs_tag36h11", DATA, "two_boards")
    assert [(b.first_id, len(b.tag_ids), b.rows, b.cols) for b in boards] == [(0, 36, 6, 6), (36, 36, 6, 6)]
    assert board_for("aprilgrid_rs_tag36h11", DATA, "two_boards").first_id == 0
    row = aprilgrid_rows["two_boards"]
    assert row.values["ids"] == list(range(72)), row.found


def test_recovered_fisheye_tags_fit_a_calibration_from_decoded_tags():
    """The tags recovered in the grazing fisheye views (right, top) sit where a fisheye calibration made
    from the decoder's own tags alone puts them: within the decoded tags' residual range (measured: worst
    corner 0.86 px on top.png, whose decoded tags reach 1.2 px; 0.36 px on right.png)."""
    root = _need("aprilgrid_rs_tag36h11")
    board = board_for("aprilgrid_rs_tag36h11", DATA)
    names = ("TUM_VI", "right", "r45", "top")
    decoded = [detect_file(root / f"{n}.png", board, recover=False) for n in names]
    cal = calibrate_camera(decoded, board, "fisheye", image_size=(1024, 1024), min_views=4)
    assert cal.rms_px < 0.23  # measured 0.153 px
    poses = {Path(v).stem: pose for v, pose in zip(cal.view_paths, cal.board_poses, strict=True)}
    for name in ("right", "top"):
        R, t = poses[name]
        d = detect_file(root / f"{name}.png", board)
        rec = np.isin(d.ids, d.info.get("recovered", []))
        assert len(d) == 36 and rec.sum() >= 10
        X = board.tag_points(d.ids)[:, :4].reshape(-1, 3) @ np.asarray(R).T + np.asarray(t).reshape(1, 3)
        err = np.linalg.norm(cal.camera.project(X) - d.corners.reshape(-1, 2), axis=1).reshape(-1, 4).max(axis=1)
        worst = dict(zip(d.ids[rec].tolist(), err[rec].round(2).tolist(), strict=True))
        assert err[rec].max() < max(1.0, err[~rec].max()), (name, worst)


@pytest.fixture(scope="module")
def vimslab():
    return {r.item: r for r in _check_vimslab(_need("vimslab_thermal_rgb_checkerboard"), False)}


def test_vimslab_heated_boards_found(vimslab):
    assert vimslab["all thermal frames"].ok, vimslab["all thermal frames"].found
    assert vimslab["all rgb frames"].ok, vimslab["all rgb frames"].found
    # calibration RMS at ~1.5x the measured values (0.185, 0.194, 0.122, 0.247 px)
    for cam, bound in (("thermal_5003", 0.28), ("thermal_5270", 0.29), ("rgb_13020556_resized640", 0.18),
                       ("rgb_13232653", 0.37)):
        assert vimslab[cam].values["rms_px"] < bound, (cam, vimslab[cam].rms)
        assert vimslab[cam].values["views_used"] == 8


def test_vimslab_labels_agree_between_cameras(vimslab):
    """One homography per frame maps the RGB corners onto the thermal ones to well under a pixel:
    the two cameras labelled every board (partial views too) the same way."""
    # ~1.5x the measured values: per-frame homography 0.135 / 0.163 px, rig board-plane 0.511 / 0.433 px
    bounds = {"rgb_13020556_resized640": (0.20, 0.77), "rgb_13232653": (0.245, 0.65)}
    rows = {item: row for item, row in vimslab.items() if item.startswith("registration")}
    assert len(rows) == 2
    for item, row in rows.items():
        h_bound, plane_bound = bounds[item.split()[1]]
        assert row.values["frames"] == 8 and row.values["per_frame_h_mean_px"] < h_bound, (item, row.rms)
        assert row.values["board_plane_rms"] < plane_bound, (item, row.values)


def test_mrt_coded_board_calibrates():
    (row,) = _check_mrt(_need("mrt_thermal_coded_checkerboard"), False, step=3)
    # measured 1,018 corners, RMS 0.141 px (985 / 0.138 when the saddle step still dropped faint outer corners)
    assert row.values["frames"] == 20 and row.values["corners"] >= 1000
    assert row.values["rms_px"] < 0.21
    # no reference focal length for this set: within 1 % of the measured 373.7 px (a regression bound)
    assert abs(row.values["fx"] / 373.7 - 1) < 0.01, row.values["fx"]


def test_sean85914_pair():
    rows = {r.item: r for r in _check_sean(_need("sean85914_realsense_thermal_pair"), False)}
    assert rows["thermal"].ok and rows["rgb"].ok
    # one board pose with the author's intrinsics: RMS at ~1.5x the measured 0.660 (thermal) and 0.376 px (RGB)
    assert float(rows["thermal"].rms) < 1.0 and float(rows["rgb"].rms) < 0.56
    assert float(rows["registration rgb -> thermal"].rms) < 0.87  # measured 0.58 px
