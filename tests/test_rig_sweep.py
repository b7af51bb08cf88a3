"""The paper's RGB resize sweep (``rgbt.rig.sweep``) on a rendered flight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rgbt.board import load_board
from rgbt.detect import detect, detect_file
from rgbt.pairing import pair_images
from rgbt.rig.correspondences import pair_points
from rgbt.rig.sweep import PAPER_SWEEP_SCALES, format_sweep, resize_sweep

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, detected in several tests


def test_paper_sweep_scales():
    assert PAPER_SWEEP_SCALES[0] == 0.9 and PAPER_SWEEP_SCALES[-1] == 0.1 and len(PAPER_SWEEP_SCALES) == 17
    assert np.allclose(np.diff(PAPER_SWEEP_SCALES), -0.05)


def test_resize_sweep(flight_a):
    flight_dir, cal, truth = flight_a
    board = load_board(flight_dir / "board.yaml")
    pairs = pair_images(flight_dir / "board/rgb", flight_dir / "board/thermal").pairs[:4]
    th, th_det = {}, {}
    for pr in pairs:
        th_det[pr.name] = detect_file(pr.thermal, board, camera="thermal")
        th[pr.name] = th_det[pr.name].keypoints(include_centres=True)
    rows = resize_sweep(pairs, cal.rgb, cal.thermal, th,
                        lambda img: detect(img, board, camera="rgb").keypoints(include_centres=True),
                        scales=(0.9, 0.5, 0.1), heldout=[pairs[-1].name])
    assert [r["scale"] for r in rows] == [0.9, 0.5, 0.1]
    assert rows[0]["points"] > 0 and rows[0]["baseline"]["rms"] < 1.0
    assert rows[0]["general_on"] == "held-out pairs"
    assert rows[-1]["points"] <= rows[0]["points"]  # 10 % of 1600 px leaves few tags readable
    text = format_sweep(rows)
    assert "0.90" in text and "0.10" in text
    # pair_points on the full-size detections of the three fitted pairs: every common point is one of the
    # generator's true points of that pair, in both cameras; the sweep at 0.9 found about as many.
    true_views = {Path(r["rgb"]).stem: r for r in truth["images"] if r["kind"] == "board"}
    n_full, errs = 0, []
    for pr in pairs[:3]:
        pp = pair_points(detect_file(pr.rgb, board, camera="rgb"), th_det[pr.name], cal.rgb, cal.thermal)
        rec = true_views[pr.name]
        for cam, px in (("rgb", pp.rgb_px), ("thermal", pp.thermal_px)):
            keys = (5 * np.asarray(rec[f"{cam}_ids"])[:, None] + np.arange(5)).ravel()
            common, i, j = np.intersect1d(pp.keys, keys, return_indices=True)
            assert len(common) == len(pp)
            errs.append(np.linalg.norm(px[i] - np.asarray(rec[f"{cam}_all"]).reshape(-1, 2)[j], axis=1))
        n_full += len(pp)
    rgb_err, th_err = np.concatenate(errs[0::2]), np.concatenate(errs[1::2])
    assert rgb_err.max() < 0.22 and th_err.max() < 0.16  # measured 0.148 and 0.105 px (RMS 0.070 / 0.033)
    assert abs(rows[0]["points"] - n_full) <= 0.02 * n_full  # measured 515 at 0.9 and 515 at full size
