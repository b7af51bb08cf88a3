"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations

# --- rig/pairing/pipeline
import math
import shutil
from pathlib import Path

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel, RigCalibration, load_calibration
from rgbt.cli import main as cli_main
from rgbt.intrinsics import save_camera
from rgbt.rig import PairPoints, match_keypoints
from rgbt.synthetic import SyntheticRig, facade_board, load_ground_truth

# The paper's 5x7 board with two holes (rig B of the end-to-end tests).
PAPER_BOARD = Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12, 22), name="paper")


def visible(cam: CameraModel, X_cam: np.ndarray, border: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """(N, 5) bool per tag point: in front, inside the image and inside the lens model's valid field."""
    uv = cam.project(X_cam.reshape(-1, 3)).reshape(X_cam.shape[:-1] + (2,))
    back = cam.undistort_points(uv.reshape(-1, 2), to_normalized=True).reshape(uv.shape)
    xy = X_cam[..., :2] / X_cam[..., 2:3]
    w, h = cam.image_size
    return ((X_cam[..., 2] > 0) & (np.linalg.norm(back - xy, axis=-1) < 1e-6)
            & (uv[..., 0] >= border) & (uv[..., 0] <= w - 1 - border)
            & (uv[..., 1] >= border) & (uv[..., 1] <= h - 1 - border)), uv


def project_view(rig: SyntheticRig, board, R_b, t_b, rng, noise_rgb=0.15, noise_thermal=0.1, name="",
                 thermal_R=None, thermal_t=None) -> PairPoints:
    """Exact keypoints of one board pose in both cameras (+ noise) as ``PairPoints``."""
    ids = board.tag_ids
    P = board.tag_points(ids)
    X_r = P @ R_b.T + t_b
    R, t = (rig.R, rig.t) if thermal_R is None else (thermal_R, thermal_t)
    X_t = X_r @ R.T + t
    ok_r, uv_r = visible(rig.rgb, X_r)
    ok_t, uv_t = visible(rig.thermal, X_t)
    keys = 5 * ids[:, None] + np.arange(5)
    kr, ur = keys[ok_r.all(1)].ravel(), uv_r[ok_r.all(1)].reshape(-1, 2)
    kt, ut = keys[ok_t.all(1)].ravel(), uv_t[ok_t.all(1)].reshape(-1, 2)
    ur = ur + rng.normal(0, noise_rgb, ur.shape)
    ut = ut + rng.normal(0, noise_thermal, ut.shape)
    return match_keypoints(kr, ur, kt, ut, rig.rgb, rig.thermal, name=name)


def board_pairs(rig: SyntheticRig, n: int, seed: int, **kw) -> list[PairPoints]:
    """``n`` board views of the rig's own board as exact projections (+ noise), named view_000, ..."""
    rng = np.random.default_rng(seed)
    return [project_view(rig, rig.board, Rb, tb, rng, name=f"view_{i:03d}", **kw)
            for i, (Rb, tb) in enumerate(rig.board_poses(n, seed=seed))]


def facade_pairs(rig: SyntheticRig, n: int, seed: int, noise_rgb: float = 0.15) -> list[PairPoints]:
    """``n`` facade scenes 20-40 m away as exact projections (RGB noise only), named scene_0, ..."""
    rng = np.random.default_rng(seed)
    fb = facade_board()
    out = []
    for i, d in enumerate(np.linspace(20, 40, n)):
        Rb, tb = rig.facade_pose(float(d), rng, fb)
        out.append(project_view(rig, fb, Rb, tb, rng, noise_rgb=noise_rgb, noise_thermal=0.0, name=f"scene_{i}"))
    return out


def rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (degrees) of the rotation between two rotation matrices."""
    return math.degrees(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0]))


def calibrate_flight_argv(out: Path, cal: Path, extra=()) -> list[str]:
    """``rgbt calibrate`` arguments for a rendered flight: board pairs, facades as check scenes, d = 30 m."""
    return ["calibrate", "--board", str(out / "board.yaml"), "--rgb", str(out / "board/rgb"),
            "--thermal", str(out / "board/thermal"), "--out", str(cal), "--distance-m", "30",
            "--check-rgb", str(out / "facade/rgb"), "--check-thermal", str(out / "facade/thermal"),
            "--check-board", str(out / "facade_board.yaml"), "--no-progress", *extra]


def calibrate_flight(out: Path, extra=()) -> RigCalibration:
    """Run ``rgbt calibrate`` on a rendered flight (into ``out/calibration.json``) and load the result."""
    cal = out / "calibration.json"
    rc = cli_main(calibrate_flight_argv(out, cal, extra))
    assert rc == 0
    return load_calibration(cal)


def mini_flight(flight_dir: Path, tmp: Path, n: int = 3) -> tuple[Path, Path]:
    """A copy of the first ``n`` board pairs of a flight, plus the true cameras as one-camera files
    (``tmp/rgb_cam.json``, ``tmp/thermal_cam.json``); returns the RGB and thermal folders."""
    rgb, th = tmp / "rgb", tmp / "thermal"
    rgb.mkdir()
    th.mkdir()
    for i in range(n):
        shutil.copy(flight_dir / f"board/rgb/view_{i:03d}.jpg", rgb)
        shutil.copy(flight_dir / f"board/thermal/view_{i:03d}.png", th)
    truth = load_ground_truth(flight_dir)["rig"]
    save_camera(truth.rgb, tmp / "rgb_cam.json")
    save_camera(truth.thermal, tmp / "thermal_cam.json")
    return rgb, th
