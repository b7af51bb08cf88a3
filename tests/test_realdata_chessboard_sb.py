"""rgbt's chessboard corners against ``cv2.findChessboardCornersSB(..., CALIB_CB_ACCURACY)`` on the shared
real chessboards (skipped when ../shared/realdata is absent; ``$RGBT_REALDATA`` points elsewhere).

SB runs on the very image rgbt's finder saw (the same thermal preprocessing; SB is also tried on the
locally contrast-equalised copy, as rgbt does). SB is not ground truth: where the two disagree by more
than a pixel, a leave-one-out check decides: each camera is calibrated from one method's corners, the
board pose of each view is fitted without the corner in question, and the corner is compared with where
that pose puts it. Measured (2 cores; issue 9; ``scripts/compare_chessboard_sb.py`` prints the whole table):

| set | SB finds | vs SB median / max px, before the saddle step -> now | calibration RMS px, SB / rgbt |
| --- | --- | --- | --- |
| VimsLab thermal 5003, 5270 | 8/8, 8/8 | 0.48 / 4.60 -> 0.32 / 3.48, 0.31 / 3.41 | 0.51 / 0.18, 0.51 / 0.19 |
| VimsLab RGB 640, 1280 | 7/8, 8/8 | 0.28 / 0.88 -> 0.12 / 0.60, 0.25 / 0.70 | 0.14 / 0.12, 0.27 / 0.23 |
| sean85914 thermal, RGB (partial) | 1, 1 | 0.27 / 1.11 -> 0.11 / 0.38; 0.22 / 1.03 -> 0.14 / 0.88 | - |

On the heated thermal boards SB's corners are the ones off (mostly the outermost): where rgbt and SB
differ by more than 1 px (24 + 27 corners) the leave-one-out pose puts the corner 0.13-0.17 px (median)
from rgbt's and 1.1-1.3 px from SB's. On the VimsLab RGB 1280 set the two differ mostly by one
translation per view (0.04-0.35 px; its colour channels are 1-2 px apart, B against R, differently in
each view, and the local centre of such a corner depends on the window): with each view's mean offset
removed they differ by 0.15 px (median), and a translation of a whole view changes its pose, not the
intrinsics. On synthetic boards with exact corners (tests/test_detect_points_saddle.py) the saddle step
is 0.02 px from the truth where SB is 0.11 px. The MRT coded board (a marker covers 4 x 4 squares) is
never found by SB (0/60), so it has no SB comparison.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks.realdata import _detect, board_for, default_data_dir, sb_corners
from rgbt.detect.files import read_for_detection
from rgbt.detect.preprocess import prepare
from rgbt.utils import list_images, to_gray

DATA = default_data_dir()
VIMS = "vimslab_thermal_rgb_checkerboard"
SEAN = "sean85914_realsense_thermal_pair"


def _need(name: str) -> Path:
    folder = DATA / name
    if not folder.is_dir():
        pytest.skip(f"real-data set {name} not found under {DATA} (the shared real photographs are absent)")
    return folder




def _compare(files: list[Path], board, camera: str) -> dict:
    """Per view: rgbt's corners matched to SB's (nearest, within 0.4 of a square)."""
    views = []
    for f in files:
        d = _detect(f, board, camera)  # polarity "normal" for a chessboard; shared with the other real-data tests
        img, cam, _ = read_for_detection(f, camera)
        u8 = prepare(to_gray(img), cam, False, bool(d.info.get("flatten", False)))
        got = sb_corners(u8, board)
        if got is None or len(d) == 0:
            continue
        q, s = got
        g = q.reshape(s[1], s[0], 2)
        spacing = float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=2)))
        D = np.linalg.norm(d.centres[:, None] - q[None], axis=2)
        j = D.argmin(1)
        m = D[np.arange(len(j)), j] < 0.4 * spacing
        views.append({"name": f.name, "size": s, "sb": q, "ours": d.centres[m], "sb_index": j[m], "n_ours": len(d),
                      "image_size": u8.shape[::-1]})
    return {"views": views, "diff": np.concatenate([np.linalg.norm(v["ours"] - v["sb"][v["sb_index"]], axis=1)
                                                    for v in views]) if views else np.zeros(0)}


def _leave_one_out(views: list[dict], board) -> dict[str, np.ndarray]:
    """Calibrate from each method's corners (complete SB views only, common corners), then for every
    corner where the methods differ by > 1 px: its distance to where a pose fitted without it puts it."""
    views = [v for v in views if v["size"] == (board.cols, board.rows)]
    sq = board.square_size_m
    obj = np.zeros((board.rows * board.cols, 3), np.float32)
    obj[:, 0] = (np.arange(board.rows * board.cols) % board.cols) * sq
    obj[:, 1] = (np.arange(board.rows * board.cols) // board.cols) * sq
    out: dict[str, list[float]] = {"sb": [], "ours": []}
    rms = {}
    for name in ("sb", "ours"):
        objs = [obj[v["sb_index"]] for v in views]
        imgs = [(v["sb"][v["sb_index"]] if name == "sb" else v["ours"]).astype(np.float32) for v in views]
        rms[name], K, D, _, _ = cv2.calibrateCamera(objs, imgs, views[0]["image_size"], None, None)
        for v, o, p in zip(views, objs, imgs, strict=True):
            other = v["ours"] if name == "sb" else v["sb"][v["sb_index"]]
            for i in np.flatnonzero(np.linalg.norm(p - other, axis=1) > 1.0):
                keep = np.arange(len(p)) != i
                _, r, t = cv2.solvePnP(o[keep], p[keep], K, D)
                pr = cv2.projectPoints(o[i : i + 1], r, t, K, D)[0].reshape(2)
                out[name].append(float(np.linalg.norm(p[i] - pr)))
    return {"rms_sb": rms["sb"], "rms_ours": rms["ours"], "loo_sb": np.array(out["sb"]),
            "loo_ours": np.array(out["ours"])}


@pytest.fixture(scope="module")
def vimslab() -> dict:
    root = _need(VIMS)
    board = board_for(VIMS)
    return {cam: _compare(list_images(root / cam), board, "thermal" if cam.startswith("thermal") else "rgb")
            for cam in ("thermal_5003", "thermal_5270", "rgb_13020556_resized640", "rgb_13232653")}


def test_vimslab_rgb_corners_agree_with_sb(vimslab):
    diff = np.concatenate([vimslab[c]["diff"] for c in ("rgb_13020556_resized640", "rgb_13232653")])
    n_views = sum(len(vimslab[c]["views"]) for c in ("rgb_13020556_resized640", "rgb_13232653"))
    assert n_views >= 15  # every view where SB finds the board is found by rgbt too
    # measured 0.20 / 0.70 px (before this step: 0.28 / 0.88); SB itself fits a calibration worse
    assert np.median(diff) < 0.25 and diff.max() < 1.0, (np.median(diff), diff.max())


def test_vimslab_rgb_1280_differs_from_sb_by_a_shift_per_view(vimslab):
    """Most of the 0.25 px between rgbt and SB on the 1280 x 960 camera is one offset per view."""
    views = vimslab["rgb_13232653"]["views"]
    d = [v["ours"] - v["sb"][v["sb_index"]] for v in views]
    raw = np.concatenate([np.linalg.norm(x, axis=1) for x in d])
    rest = np.concatenate([np.linalg.norm(x - x.mean(0), axis=1) for x in d])
    # measured 0.254 raw, 0.146 with each view's mean offset removed
    assert np.median(rest) < 0.2 and np.median(rest) < 0.7 * np.median(raw), (np.median(rest), np.median(raw))


def test_vimslab_thermal_corners_agree_with_sb_or_beat_it(vimslab):
    """Heated paper, low contrast, strong blur and a hot spot: SB's outermost corners drift. Where rgbt and
    SB disagree by more than a pixel, a pose fitted without that corner sides with rgbt."""
    board = board_for(VIMS)
    for cam in ("thermal_5003", "thermal_5270"):
        r = vimslab[cam]
        assert len(r["views"]) == 8
        assert all(len(v["ours"]) >= 48 for v in r["views"])  # measured: all 54 kept
        assert np.median(r["diff"]) < 0.4  # measured 0.32 / 0.31 (before 0.48)
        loo = _leave_one_out(r["views"], board)
        assert loo["rms_ours"] < 0.6 * loo["rms_sb"], loo  # measured 0.183 vs 0.508, 0.194 vs 0.511
        if len(loo["loo_ours"]):
            assert np.median(loo["loo_ours"]) < 0.5 < np.median(loo["loo_sb"]), loo


def test_vimslab_rgb_calibrates_at_least_as_well_as_sb(vimslab):
    board = board_for(VIMS)
    for cam in ("rgb_13020556_resized640", "rgb_13232653"):
        loo = _leave_one_out(vimslab[cam]["views"], board)
        assert loo["rms_ours"] <= loo["rms_sb"] * 1.02, loo


def test_sean85914_partial_boards_agree_with_sb():
    root = _need(SEAN)
    board = board_for(SEAN)
    for name, cam in (("thermal0000.jpg", "thermal"), ("rgb0000.jpg", "rgb")):
        r = _compare([root / name], board, cam)
        assert len(r["views"]) == 1 and len(r["diff"]) >= 18
        # measured 0.11 / 0.38 px (thermal), 0.14 / 0.88 px (RGB); before 0.27 / 1.11 and 0.22 / 1.03
        assert np.median(r["diff"]) < 0.2 and r["diff"].max() < 1.0, (name, np.median(r["diff"]), r["diff"].max())
