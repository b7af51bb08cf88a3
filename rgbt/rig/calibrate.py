"""Everything together: solve the rig from matched pairs on a seeded held-out split and measure every
homography on pairs the fit never saw (:func:`calibrate_rig` → ``RigCalibration``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rgbt.board import Board
from rgbt.calibration import CameraModel, Homography, RigCalibration, homography_from_extrinsics
from rgbt.errors import RigError
from rgbt.rig.correspondences import PairPoints
from rgbt.rig.evaluation import camera_evidence, evaluate_homography, holdout_split
from rgbt.rig.extrinsics import ExtrinsicsResult, solve_extrinsics
from rgbt.rig.paper import PaperHomography, homography_paper
from rgbt.rig.poses import board_pose
from rgbt.rig.summary import format_summary

__all__ = ["RigResult", "calibrate_rig"]

_Pose = tuple[np.ndarray, np.ndarray]


@dataclass
class RigResult:
    """What :func:`calibrate_rig` found: the calibration plus the intermediate results."""

    calibration: RigCalibration
    extrinsics: ExtrinsicsResult
    paper: PaperHomography
    fit_pairs: list[str]
    heldout_pairs: list[str]

    def summary(self) -> str:
        return format_summary(self.calibration)


def _rgb_board_poses(pairs: Sequence[PairPoints], rgb: CameraModel, board: Board
                     ) -> tuple[dict[str, _Pose], dict[str, float]]:
    """Each pair's board pose from its RGB view alone (the board's own plane) and its board-centre distance."""
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    rgb_pose: dict[str, _Pose] = {}
    pair_distance: dict[str, float] = {}
    for p in pairs:
        kr, ur = p.rgb_all if p.rgb_all is not None else (p.keys, p.rgb_px)
        try:
            R_b, t_b, _ = board_pose(rgb, kr, ur, board)
        except ValueError:
            continue
        rgb_pose[p.name] = (R_b, t_b)
        pair_distance[p.name] = float(np.linalg.norm(R_b @ centre + t_b))
    return rgb_pose, pair_distance


def _board_plane_H(ext: ExtrinsicsResult, rgb: CameraModel, thermal: CameraModel, pose: _Pose) -> np.ndarray:
    """The homography of one board's own plane (its pose in the RGB frame), from the rig's R, t."""
    R_b, t_b = pose
    n = R_b[:, 2]
    return homography_from_extrinsics(rgb.K, thermal.K, ext.R, ext.t, float(n @ t_b), normal=n)


def _errors(H: np.ndarray, ext: ExtrinsicsResult, paper: PaperHomography, fit: list[PairPoints],
            held: list[PairPoints], rgb_pose: dict[str, _Pose], pair_distance: dict[str, float],
            rgb: CameraModel, thermal: CameraModel, distance_m: float | None, holdout: float,
            seed: int) -> dict[str, Any]:
    """The calibration file's ``errors``: registration on the held-out (else fitted) pairs, the paper's
    baseline, the extrinsics' evidence and the board distances."""
    evaluated = held or fit
    on = "held-out pairs" if held else "fitted pairs (no pairs held out)"
    pair_H = dict(zip(paper.names, paper.pair_H, strict=True))
    registration = {
        "homography": {"distance_m": distance_m, **evaluate_homography(H, evaluated, rgb, thermal)},
        "homography_paper": evaluate_homography(paper.H_G, evaluated, rgb, thermal),
        "board_plane": evaluate_homography(lambda p: _board_plane_H(ext, rgb, thermal, rgb_pose[p.name]),
                                           [p for p in evaluated if p.name in rgb_pose], rgb, thermal),
    }
    # The paper's own "baseline" error (eq. 11): each fitted pair through its own normalization.
    baseline = evaluate_homography(lambda p: pair_H[p.name], [p for p in fit if p.name in pair_H], rgb, thermal,
                                   keep_points=False)
    dists = np.array([pair_distance[n] for n in ext.inliers if n in pair_distance])
    return {
        "evaluated_on": on,
        "holdout": {"fraction": holdout, "seed": seed, "fit_pairs": [p.name for p in fit],
                    "heldout_pairs": [p.name for p in held]},
        "registration": registration,
        "paper_baseline_fitted_pairs": baseline["overall"],
        "extrinsics": {
            "method": ext.method, "inlier_pairs": ext.inliers, "rejected_pairs": ext.rejected,
            "skipped_pairs": ext.skipped, "pair_rms_px": ext.pair_rms_px,
            "candidates": {m: {k: v for k, v in c.items()} for m, c in ext.candidates.items()},
        },
        "board_distance_m": {"median": float(np.median(dists)), "min": float(dists.min()),
                             "max": float(dists.max())} if len(dists) else {},
        "pair_distance_m": pair_distance,
    }


def _sample_pair(checks: Sequence[PairPoints], held: list[PairPoints], fit: list[PairPoints],
                 rgb_pose: dict[str, _Pose]) -> dict[str, Any]:
    """The report's overlay: a far check scene through the default homography when there is one, else a
    held-out board through its own plane (a near board through H(working distance) shows parallax)."""
    if checks:
        c = checks[0]
        return {"name": c.name, "rgb": c.rgb_path, "thermal": c.thermal_path, "kind": "check"}
    sample = held[0] if held else fit[0]
    out: dict[str, Any] = {"name": sample.name, "rgb": sample.rgb_path, "thermal": sample.thermal_path,
                           "kind": "board"}
    if sample.name in rgb_pose:
        R_b, t_b = rgb_pose[sample.name]
        out.update(plane_normal=R_b[:, 2].tolist(), plane_distance_m=float(R_b[:, 2] @ t_b))
    return out


def calibrate_rig(pairs: Sequence[PairPoints], rgb: CameraModel, thermal: CameraModel, board: Board, *,
                  distance_m: float | None = None, holdout: float = 0.25, seed: int = 0, method: str = "auto",
                  outlier_px: float = 1.0, rgb_views: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
                  thermal_views: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
                  checks: Sequence[PairPoints] = (), progress: bool = False) -> RigResult:
    """Solve the rig from matched pairs and measure it on held-out pairs.

    Args:
        pairs: every usable image pair (:func:`pair_points`); a seeded ``holdout`` fraction is kept out
            of all fitting and used only for evaluation (and to choose the extrinsics solver).
        rgb, thermal: the cameras (intrinsics are not changed).
        distance_m: working distance of the default homography ``H(d)`` (None = infinity).
        rgb_views, thermal_views: every view of each camera ``(name, keys, px)`` (paired or not) for the
            per-view RMS and coverage evidence in the report.
        checks: optional far-scene pairs (e.g. facades) to evaluate every homography on.

    Returns:
        RigResult; ``.calibration.errors`` holds everything the report plots.

    Raises:
        RigError: no pair has 4 or more common keypoints, a bad holdout fraction, or no solver could run.
    """
    pairs = [p for p in pairs if len(p) >= 4]
    if not pairs:
        raise RigError("no image pair has 4 or more keypoints seen by both cameras")
    fit_i, held_i = holdout_split([p.name for p in pairs], holdout, seed)
    fit = [pairs[i] for i in fit_i]
    held = [pairs[i] for i in held_i]
    # The held-out pairs stay out of every choice too: "auto" picks its solver by cross-validation.
    ext = solve_extrinsics(fit, rgb, thermal, board, method=method, outlier_px=outlier_px, progress=progress)
    inl = set(ext.inliers)
    paper = homography_paper([p for p in fit if p.name in inl], rgb.image_size, thermal.image_size)
    H = homography_from_extrinsics(rgb.K, thermal.K, ext.R, ext.t, distance_m)
    rgb_pose, pair_distance = _rgb_board_poses([*fit, *held], rgb, board)
    errors = _errors(H, ext, paper, fit, held, rgb_pose, pair_distance, rgb, thermal, distance_m, holdout, seed)
    if checks:
        errors["checks"] = {
            "pairs": [p.name for p in checks],
            "homography": evaluate_homography(H, checks, rgb, thermal),
            "homography_paper": evaluate_homography(paper.H_G, checks, rgb, thermal),
        }
    if rgb_views:
        errors["rgb"] = camera_evidence(rgb, rgb_views, board)
    if thermal_views:
        errors["thermal"] = camera_evidence(thermal, thermal_views, board)
    calib = RigCalibration(
        rgb=rgb, thermal=thermal, extrinsics=ext.extrinsics(),
        homography=Homography(H, distance_m, extra={"method": "extrinsics: K_t (R + t n^T / d) K_rgb^-1"}),
        homography_paper=paper.homography(), errors=errors, board=board.to_dict())
    calib.extra["sample_pair"] = _sample_pair(checks, held, fit, rgb_pose)
    return RigResult(calib, ext, paper, [p.name for p in fit], [p.name for p in held])
