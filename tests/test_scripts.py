"""Each script of scripts/ on tiny inputs, asserting what it prints or writes (issue 13).

Covered elsewhere: ``prepare_calibration.py`` (tests/test_pipeline.py::test_script_writes_what_the_command_writes),
``build_dataset.py`` (tests/test_export_command.py::test_held_out_command_line), ``benchmark.py``
(tests/test_dataset.py::test_benchmark_script_small) and ``train_segmentation.py`` from the demo's folders and
shards (tests/test_readme.py); here: ``memcheck.py``, ``benchmark_geometry.py``, ``geometry_truth.py``,
``validate_real.py`` and ``train_segmentation.py`` on the export data.
"""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from helpers import REPO, realdata_path

SCRIPTS = REPO / "scripts"
EXPECTED = {"benchmark.py", "benchmark_geometry.py", "build_dataset.py", "geometry_truth.py", "memcheck.py",
            "prepare_calibration.py", "train_segmentation.py", "validate_real.py",
            # tested in tests/test_plant_bugs.py, tests/test_mutation_check_script.py and below
            "plant_bugs.py", "mutation_check.py", "compare_chessboard_sb.py"}


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
            "OMP_NUM_THREADS": "1"}


@pytest.fixture
def threads_restored():
    """The scripts pin torch and OpenCV to one thread, as a DataLoader worker: give the rest of the suite its own."""
    t, c = torch.get_num_threads(), cv2.getNumThreads()
    yield
    torch.set_num_threads(t)
    cv2.setNumThreads(c)


def test_every_script_has_a_test():
    """A new script needs a test here (or in the files the module docstring names)."""
    assert {p.name for p in SCRIPTS.glob("*.py")} == EXPECTED


def test_memcheck_reports_each_workers_memory(data):
    """memcheck.py over the export flight, 2 spawned workers: a JSON report per process and exit 0 (flat)."""
    proc = subprocess.run(
        [sys.executable, str(SCRIPTS / "memcheck.py"), "--rgb", str(data / "clean/rgb"), "--thermal",
         str(data / "clean/thermal"), "--calibration", str(data / "calibration.json"), "--distance-m", "30",
         "--samples", "48", "--workers", "2", "--batch-size", "4", "--start-method", "spawn"],
        capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    assert report["samples"] == 48 and report["workers"] == 2 and report["batch_size"] == 4
    for name in ("main", "worker0", "worker1"):
        r = report[name]
        assert 50 < r["after_warmup_mb"] <= r["peak_mb"] < 4000, (name, r)
        assert len(r["checkpoints_mb"]) >= 2 and "slope_kb_per_sample" in r


def test_benchmark_geometry_small(tmp_path, capsys, threads_restored):
    """benchmark_geometry.py at 800x600 + 160x128: the four cases timed, the metadata plane used."""
    main = runpy.run_path(str(SCRIPTS / "benchmark_geometry.py"))["main"]
    out = tmp_path / "geom.json"
    assert main(["--rgb-size", "800x600", "--thermal-size", "160x128", "--repeats", "1", "--copies", "5",
                 "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["timing"]) == {"fixed", "metadata", "fixed + score", "depth"}
    assert all(t["wall_s"] > 0 and t["cpu_s"] > 0 for t in res["timing"].values())
    assert res["overhead_fixed"] == {"wall": 0.0, "cpu": 0.0}
    # a 1280x960 depth image per sample costs far more than the warp of a small JPEG (measured 50x the CPU)
    assert res["timing"]["depth"]["cpu_s"] > 5 * res["timing"]["fixed"]["cpu_s"]
    text = capsys.readouterr().out
    assert "median of 5 (800x600 JPEG + 160x128 PNG)" in text and "over fixed" in text


def test_geometry_truth_quick(tmp_path, capsys, threads_restored):
    """geometry_truth.py --quick: metadata planes and depth register to ~0 px where the fixed distance does not,
    and the score finds a planted shift."""
    main = runpy.run_path(str(SCRIPTS / "geometry_truth.py"))["main"]
    out = tmp_path / "truth.json"
    assert main(["--quick", "--json", str(out), "--realdata", str(tmp_path / "none")]) == 0
    res = json.loads(out.read_text())
    ground = res["ground_baseline_6cm"]
    assert [(r["altitude_m"], r["pitch_deg"]) for r in ground] == [(10, -45), (10, -90), (25, -45), (25, -90)]
    for r in ground:
        assert r["metadata_max"] < 0.0017  # measured 0.0011 px: XMP's two decimals
    assert ground[1]["fixed_rms"] > 2.0  # measured 3.04 px: 10 m straight down, warped for 30 m
    (scene,) = res["two_planes"]["scenes"]
    assert scene["depth_rgb_rms"] < 0.0008 and scene["best_fronto_parallel"]["rms"] > 4.0  # measured 0.00055, 6.13
    (score,) = res["score"]["scenes"]
    assert score["right_plane"] > score["fixed_30m"] > score["half_distance"]  # measured 0.96 > 0.69 > 0.43
    assert max(s["error_px"] for s in score["shifts"]) < 0.08  # measured 0.055 px
    assert "m2ea" not in res and "ground scenes, baseline 6 cm" in capsys.readouterr().out


def test_validate_real_without_and_with_data(tmp_path, capsys):
    """validate_real.py: exit 2 naming the folder when the real data is absent; the M2EA set when present."""
    main = runpy.run_path(str(SCRIPTS / "validate_real.py"))["main"]
    assert main(["--data", str(tmp_path / "nowhere"), "--sets", "m2ea_dji_irmapper"]) == 2
    err = capsys.readouterr().err
    assert f"real-data folder {tmp_path / 'nowhere'} not found" in err and "m2ea_dji_irmapper" in err
    m2ea = realdata_path("m2ea_dji_irmapper", "M2EA_IR.JPG")
    if m2ea is None:  # the absent-data path above is the part that always runs
        return
    rows = tmp_path / "rows.json"
    assert main(["--data", str(m2ea.parents[1]), "--sets", "m2ea_dji_irmapper", "--json", str(rows),
                 "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "| m2ea | R-JPEG raw (APP3) | 1 | 640x512 uint16" in table
    (row,) = json.loads(rows.read_text())
    assert row["ok"] is True


def test_train_segmentation_on_the_export_folders(data, tmp_path, caplog, one_torch_thread):
    """train_segmentation.py on 3 pairs with masks: the loss falls; stats, model and log are written."""
    main = runpy.run_path(str(SCRIPTS / "train_segmentation.py"))["main"]
    caplog.set_level("INFO")
    out = tmp_path / "run"
    assert main(["--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--masks",
                 str(data / "clean/masks"), "--calibration", str(data / "calibration.json"), "--distance-m", "30",
                 "--epochs", "6", "--batch-size", "3", "--stats-samples", "3", "--width", "8", "--lr", "0.01",
                 "--device", "cpu", "--out", str(out), "--quiet"]) == 0
    log = json.loads((out / "log.json").read_text())
    assert len(log["epochs"]) == 6 and all(e["steps"] == 1 for e in log["epochs"])
    assert log["epochs"][-1]["loss"] < 0.9 * log["steps"][0]["loss"]
    stats = json.loads((out / "stats.json").read_text())
    assert len(stats["mean"]) == len(stats["std"]) == 4
    state = torch.load(out / "model.pt", weights_only=True)
    assert state and all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())
    assert "loss fell: first step" in caplog.text and "model: TinySegNet(classes=5, width=8)" in caplog.text


def _chessboard_view(H: np.ndarray, cols: int, rows: int, sq: int = 40, size=(640, 480)) -> np.ndarray:
    """A (rows+1)×(cols+1)-square chessboard (inner corners cols × rows) warped by H, white margin, blur, noise."""
    board = np.full(((rows + 3) * sq, (cols + 3) * sq), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                board[(r + 1) * sq:(r + 2) * sq, (c + 1) * sq:(c + 2) * sq] = 30
    img = cv2.warpPerspective(board, H, size, flags=cv2.INTER_AREA, borderValue=128)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    return np.clip(img + np.random.default_rng(0).normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)


def test_compare_chessboard_sb_on_synthetic_views(tmp_path):
    """compare_chessboard_sb.py's row on four warped synthetic chessboards: every view found by rgbt and by SB,
    the two within a fraction of a pixel, and all three calibrations (SB, rgbt, classic) reported."""
    from rgbt.board import Board

    mod = runpy.run_path(str(SCRIPTS / "compare_chessboard_sb.py"))
    board = Board(rows=5, cols=7, type="chessboard", square_size_m=0.03)
    files = []
    for k, (a, b, s) in enumerate([(0.0006, 0.0, 1.0), (-0.0005, 0.0003, 0.9), (0.0, -0.0006, 1.1),
                                   (0.0004, 0.0004, 0.95)]):
        H = np.array([[s, 0.05 * k, 120.0 + 10 * k], [-0.04 * k, s, 80.0], [a, b, 1.0]])
        p = tmp_path / f"view{k}.png"
        cv2.imwrite(str(p), _chessboard_view(H, board.cols, board.rows))
        files.append(p)
    row = mod["compare_camera"](files, board, "rgb")
    assert row["views"] == row["sb_views"] == 4 and row["corners"] == 4 * 35, row
    assert row["vs_sb_median"] < 0.14 and row["over_1px"] == 0, row  # measured 0.091 px (max 0.33)
    for name, rms in (("sb", 0.212), ("ours", 0.172), ("classic", 0.178)):  # measured calibration RMS
        assert row[name]["rms"] < 1.5 * rms and abs(row[name]["fx"] / 199.6 - 1) < 0.01, (name, row[name])
    assert "synthetic" in mod["format_rows"]([("synthetic", row)])  # the table has the row
