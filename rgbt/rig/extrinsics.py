"""Rig extrinsics ``X_thermal = R X_rgb + t`` from board views seen by both cameras, intrinsics fixed:
outlier pairs rejected robustly, then ``cv2.stereoCalibrate`` or a joint Huber refinement of R, t and
every board pose, whichever predicts unseen pairs better."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from rgbt.board import Board
from rgbt.calibration import CameraModel, Extrinsics
from rgbt.errors import RigError
from rgbt.rig.correspondences import PairPoints
from rgbt.rig.poses import _huber_lm, _pair_pose, _PairPose, _predict_rms, _reproject, _rodrigues, _rvec
from rgbt.utils.residuals import rms

__all__ = ["ExtrinsicsResult", "solve_extrinsics"]


@dataclass
class ExtrinsicsResult:
    """Rig pose ``X_thermal = R X_rgb + t`` and the evidence behind it.

    ``candidates[method]`` holds each solver's R, t, its fitted residuals and ``check_rms_px``: thermal RMS
    of the check pairs' points predicted from their RGB-only board pose through (R, t) (the measure the
    ``auto`` choice uses). ``pair_rms_px``: the same prediction error for every pair under the chosen pose;
    ``rejected``: pairs left out as outliers (name -> that error).
    """

    R: np.ndarray
    t: np.ndarray
    method: str
    inliers: list[str]
    rejected: dict[str, float]
    pair_rms_px: dict[str, float]
    candidates: dict[str, dict[str, Any]]
    board_distance_m: dict[str, float]
    skipped: dict[str, str] = field(default_factory=dict)

    def extrinsics(self) -> Extrinsics:
        extra = {"method": self.method, "pairs_used": len(self.inliers), "pairs_rejected": sorted(self.rejected)}
        return Extrinsics(self.R, self.t, extra=extra)



def _equal_size_views(views: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], min_part: int = 20
                      ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Views (board points (N, 3), RGB and thermal pixels (N, 2)) as parts of one common size ``m``.

    ``cv2.fisheye.stereoCalibrate`` (OpenCV <= 5.1, opencv#21748) reads every view as having the first view's
    point count. A view of N points becomes ``N // m`` interleaved parts (every k-th point, so each part still
    spans the board), each its own board pose. ``m``, from ``min_part`` points (parts of a few points fail
    OpenCV's pose start) up to the smallest view's size, keeps the most points (ties: the larger parts).
    """
    sizes = np.array([len(v[0]) for v in views])
    n0 = int(sizes.min())
    m = max(range(min(n0, min_part), n0 + 1), key=lambda c: (int((sizes // c).sum()) * c, c))
    out = []
    for X, a, b in views:
        k = len(X) // m
        for j in range(k):
            idx = np.arange(j, len(X), k)[:m]
            out.append((X[idx], a[idx], b[idx]))
    return out


def _stereo_calibrate(poses: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel
                      ) -> tuple[np.ndarray, np.ndarray] | str:
    """``cv2.stereoCalibrate`` (``cv2.fisheye.stereoCalibrate`` for two fisheye lenses) with both cameras'
    intrinsics fixed; where it cannot run, why (the models cannot mix, or OpenCV's error)."""
    views = [(pp.X_common, pp.common_rgb, pp.common_th) for pp in poses if len(pp.X_common) >= 4]
    if not views:
        return "no pair has 4 or more common points"
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    fisheye = rgb.model == "fisheye", thermal.model == "fisheye"
    if fisheye[0] != fisheye[1]:
        return f"cv2.stereoCalibrate cannot mix {rgb.model} and {thermal.model} models"
    try:
        if all(fisheye):
            # OpenCV 5.1 takes (1, N, 3) / (1, N, 2) float64 points, D (4, 1); R, T come back as outputs
            parts = _equal_size_views(views)
            obj = [X.reshape(1, -1, 3).astype(np.float64) for X, _, _ in parts]
            p1 = [a.reshape(1, -1, 2).astype(np.float64) for _, a, _ in parts]
            p2 = [b.reshape(1, -1, 2).astype(np.float64) for _, _, b in parts]
            d1 = np.asarray(rgb.dist_coeffs, np.float64)[:4].reshape(4, 1).copy()
            d2 = np.asarray(thermal.dist_coeffs, np.float64)[:4].reshape(4, 1).copy()
            out = cv2.fisheye.stereoCalibrate(obj, p1, p2, rgb.K.astype(np.float64), d1, thermal.K.astype(np.float64),
                                              d2, rgb.image_size, flags=cv2.fisheye.CALIB_FIX_INTRINSIC,
                                              criteria=crit)
        else:
            obj = [X.reshape(-1, 1, 3).astype(np.float64) for X, _, _ in views]
            p1 = [a.reshape(-1, 1, 2).astype(np.float64) for _, a, _ in views]
            p2 = [b.reshape(-1, 1, 2).astype(np.float64) for _, _, b in views]
            # OpenCV 5 refuses CALIB_USE_EXTRINSIC_GUESS here; it initializes from per-view PnP itself. Without
            # CALIB_RATIONAL_MODEL it reads only 5 coefficients; with it, every one given (8, or 12 / 14 with the
            # thin-prism and tilt terms), so both lists go in whole, zero-padded to one length (5, 8, 12 or 14)
            n = max(len(rgb.dist_coeffs), len(thermal.dist_coeffs))
            flags = cv2.CALIB_FIX_INTRINSIC if n <= 5 else cv2.CALIB_FIX_INTRINSIC | cv2.CALIB_RATIONAL_MODEL
            d1, d2 = (np.r_[np.asarray(c.dist_coeffs, np.float64), np.zeros(n - len(c.dist_coeffs))]
                      for c in (rgb, thermal))
            out = cv2.stereoCalibrate(obj, p1, p2, rgb.K.copy(), d1, thermal.K.copy(), d2, rgb.image_size,
                                      flags=flags, criteria=crit)
    except cv2.error as e:
        lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
        return f"{'cv2.fisheye' if all(fisheye) else 'cv2'}.stereoCalibrate failed: {lines[-1] if lines else e}"
    R, T = out[5], out[6]
    return np.asarray(R, float), np.asarray(T, float).reshape(3)



def _joint_refine(poses: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel, R0: np.ndarray,
                  t0: np.ndarray, loss_scale_px: float = 1.0) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Joint least squares over R, t and every pair's board→RGB pose, intrinsics fixed.

    Residuals are the distorted-pixel reprojection errors of *all* points each camera saw in each pair
    (not only the common ones), through each camera's own lens model; a Huber loss (scale
    ``loss_scale_px``) keeps single bad points from pulling the pose.
    """
    n = len(poses)
    x0 = [_rvec(R0), t0]
    for pp in poses:
        x0 += [_rvec(pp.R_rgb), pp.t_rgb]
    x0 = np.concatenate(x0)
    sizes = [2 * (len(pp.X_rgb) + len(pp.X_th)) for pp in poses]
    offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)

    def res(x: np.ndarray) -> np.ndarray:
        R, t = _rodrigues(x[:3]), x[3:6]
        out = []
        for i, pp in enumerate(poses):
            Rb, tb = _rodrigues(x[6 + 6 * i: 9 + 6 * i]), x[9 + 6 * i: 12 + 6 * i]
            out.append((_reproject(rgb, Rb, tb, pp.X_rgb) - pp.px_rgb).ravel())
            out.append((_reproject(thermal, R @ Rb, R @ tb + t, pp.X_th) - pp.px_th).ravel())
        return np.concatenate(out)

    def jac(x: np.ndarray) -> np.ndarray:
        # Forward differences in 12 evaluations: each pair's residuals depend only on its own pose, so
        # parameter k of every pose is perturbed at once; the 6 rig parameters one by one.
        f0 = res(x)
        J = np.zeros((len(f0), len(x)))
        for k in range(6):
            h = 1e-7 * max(1.0, abs(x[k]))
            xk = x.copy()
            xk[k] += h
            J[:, k] = (res(xk) - f0) / h
        for k in range(6):
            cols = 6 + 6 * np.arange(n) + k
            h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))
            xk = x.copy()
            xk[cols] += h
            df = res(xk) - f0
            for i in range(n):
                J[offs[i]: offs[i + 1], cols[i]] = df[offs[i]: offs[i + 1]] / h[i]
        return J

    x, r, nit = _huber_lm(res, jac, x0, loss_scale_px)
    rgb_parts, th_parts = [], []
    for i, pp in enumerate(poses):
        a = int(offs[i])
        rgb_parts.append(r[a: a + 2 * len(pp.X_rgb)])
        th_parts.append(r[a + 2 * len(pp.X_rgb): int(offs[i + 1])])
    info = {"fit_rms_rgb_px": rms(np.concatenate(rgb_parts)), "fit_rms_thermal_px": rms(np.concatenate(th_parts)),
            "iterations": nit}
    return _rodrigues(x[:3]), x[3:6].copy(), info



def _robust_rig_pose(poses: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel, outlier_px: float
                     ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], np.ndarray, np.ndarray, np.ndarray | None]:
    """LMedS over the pairs' own rig poses, then joint refinement with inlier re-selection until stable.

    The hypothesis with the least median error starts; its inliers: error at most ``max(2 outlier_px, 3 x median)``.
    Then up to 4 joint refinements, each followed by re-selection (error at most ``max(outlier_px, 3 x the
    inliers' median)``), stopping when the set repeats.

    Returns ``(R, t, info, inliers, errors, refined_on)``: the last joint refinement's pose and info, the
    inlier mask (P,), every pair's prediction error (P,) under (R, t), and the mask (R, t) was fitted on.
    """
    hyps = [(pp.R_th @ pp.R_rgb.T, pp.t_th - pp.R_th @ pp.R_rgb.T @ pp.t_rgb) for pp in poses]
    E = np.array([[_predict_rms(pp, thermal, R, t) for pp in poses] for R, t in hyps])
    best = int(np.argmin(np.median(E, axis=1)))
    R, t = hyps[best]
    e = E[best]
    inl = e <= max(2 * outlier_px, 3 * float(np.median(e)))
    refined_on = None
    for _ in range(4):
        R, t, info = _joint_refine([pp for pp, k in zip(poses, inl, strict=True) if k], rgb, thermal, R, t)
        refined_on = inl.copy()
        e = np.array([_predict_rms(pp, thermal, R, t) for pp in poses])
        new = e <= max(outlier_px, 3 * float(np.median(e[inl])))
        if np.array_equal(new, inl) or new.sum() < 1:
            break
        inl = new
    return R, t, info, inl, e, refined_on


def _fit(m: str, subset: Sequence[_PairPose], rgb: CameraModel, thermal: CameraModel, R: np.ndarray,
         t: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | str:
    """One solver's rig pose on ``subset``, started from (R, t) (the joint solver); why, where it cannot run."""
    if m == "joint":
        return _joint_refine(subset, rgb, thermal, R, t)
    st = _stereo_calibrate(subset, rgb, thermal)
    return st if isinstance(st, str) else (st[0], st[1], {})


def _predict(thermal: CameraModel, Rc: np.ndarray, tc: np.ndarray, judge: Sequence[_PairPose]) -> np.ndarray:
    """Thermal residuals (N, 2) of the ``judge`` pairs predicted from their RGB-only poses through (Rc, tc)."""
    return np.concatenate([(_reproject(thermal, Rc @ pp.R_rgb, Rc @ pp.t_rgb + tc, pp.X_th) - pp.px_th)
                           for pp in judge])


def _candidates(method: str, used: Sequence[_PairPose], check_poses: Sequence[_PairPose], rgb: CameraModel,
                thermal: CameraModel, refined: tuple[np.ndarray, np.ndarray, dict[str, Any]],
                reuse_refined: bool, progress: bool) -> dict[str, dict[str, Any]]:
    """Each solver's pose on the inlier pairs ``used`` and its ``check_rms_px`` on pairs it did not see.

    ``refined``: the robust stage's (R, t, info), the start of every fit (and the joint candidate itself
    when ``reuse_refined``: it was fitted on exactly these inliers).
    """
    R, t, info = refined
    # Without explicit check pairs, "auto" compares the solvers by k-fold cross-validation over the inlier
    # pairs (each fold predicted by a fit on the others), so no pair scores a fit it took part in: with 6 or more
    # pairs, min(4, n // 2) folds of a fixed shuffle (numpy default_rng(0)); with fewer, the fitted pairs.
    folds = [] if check_poses or len(used) < 6 else np.array_split(
        np.random.default_rng(0).permutation(len(used)), min(4, len(used) // 2))
    candidates: dict[str, dict[str, Any]] = {}
    todo = ["stereo", "joint"] if method == "auto" else [method]
    for m in tqdm(todo, desc="rig pose", unit="solver", disable=not progress, leave=False):
        out = (R, t, info) if m == "joint" and reuse_refined else _fit(m, used, rgb, thermal, R, t)
        if isinstance(out, str):
            candidates[m] = {"available": False, "why": out}
            continue
        Rm, tm, minfo = out
        c: dict[str, Any] = {"available": True, "R": Rm, "t_m": tm, **minfo}
        if check_poses:
            c["check_rms_px"], c["check_on"] = rms(_predict(thermal, Rm, tm, check_poses)), "check pairs"
        elif folds and method == "auto":
            res, why = [], ""
            for f in folds:
                held = set(int(i) for i in f)
                o = _fit(m, [pp for i, pp in enumerate(used) if i not in held], rgb, thermal, R, t)
                if isinstance(o, str):
                    why = f"{o} (on a cross-validation fold)"
                    break
                res.append(_predict(thermal, o[0], o[1], [used[i] for i in sorted(held)]))
            if why:
                candidates[m] = {"available": False, "why": why}
                continue
            c["check_rms_px"], c["check_on"] = rms(np.concatenate(res)), f"{len(folds)}-fold cross-validation"
        else:
            c["check_rms_px"], c["check_on"] = rms(_predict(thermal, Rm, tm, used)), "fitted pairs"
        candidates[m] = c
    return candidates


def solve_extrinsics(pairs: Sequence[PairPoints], rgb: CameraModel, thermal: CameraModel, board: Board, *,
                     method: str = "auto", check: Sequence[PairPoints] = (), outlier_px: float = 1.0,
                     progress: bool = False) -> ExtrinsicsResult:
    """Rig pose ``X_thermal = R X_rgb + t`` from board views seen by both cameras, intrinsics fixed.

    1. Every pair's board pose in each camera (:func:`board_pose`) gives one rig pose
       ``R_i = R_th R_rgbᵀ``, ``t_i = t_th - R_i t_rgb``.
    2. Outlier pairs (moved between the two exposures, wrongly paired, a bad detection) are rejected by
       RANSAC over pairs with every pair as a hypothesis: each (R_i, t_i) predicts every pair's thermal
       points from that pair's RGB-only pose; the hypothesis with the least median error wins (LMedS,
       so no threshold has to be guessed up front). After refinement a pair is an inlier when its
       prediction error is at most ``max(outlier_px, 3 × median)``; repeated until the set is stable.
    3. Candidates on the inliers: ``"stereo"`` = ``cv2.stereoCalibrate`` with ``CALIB_FIX_INTRINSIC``
       (common points only; both cameras must be pinhole or both fisheye; where OpenCV fails, e.g. fisheye
       views of 4 points, the candidate is unavailable with OpenCV's reason) and ``"joint"`` = a joint
       Huber least squares over R, t and every board pose using all points of each camera
       (:func:`_joint_refine`). ``method="auto"`` keeps the candidate that predicts unseen pairs better:
       the ``check`` pairs when given, else a k-fold cross-validation over the inlier pairs. The measure
       is the thermal RMS of a pair's points predicted from its RGB-only board pose through (R, t).

    Args:
        pairs: the fit's pairs; ``check``: other pairs used only to choose between candidates.
        outlier_px: floor of the inlier threshold, thermal pixels.

    Raises:
        RigError: no pair has enough points in both cameras, or no solver could run (a ValueError).
    """
    if method not in ("auto", "stereo", "joint"):
        raise ValueError(f"unknown extrinsics method {method!r}; expected auto, stereo or joint")
    poses: list[_PairPose] = []
    skipped: dict[str, str] = {}
    for p in tqdm(pairs, desc="board poses", unit="pair", disable=not progress, leave=False):
        try:
            poses.append(_pair_pose(p, rgb, thermal, board))
        except ValueError as e:
            skipped[p.name] = str(e)
    if not poses:
        raise RigError("no image pair has 4 or more keypoints in both cameras, so the rig pose cannot be "
                       "solved" + (f" (skipped: {', '.join(sorted(skipped))})" if skipped else ""))
    R, t, info, inl, e, refined_on = _robust_rig_pose(poses, rgb, thermal, outlier_px)
    used = [pp for pp, k in zip(poses, inl, strict=True) if k]
    check_poses = []
    for p in check:
        try:
            check_poses.append(_pair_pose(p, rgb, thermal, board))
        except ValueError:
            continue
    reuse = refined_on is not None and np.array_equal(refined_on, inl)
    candidates = _candidates(method, used, check_poses, rgb, thermal, (R, t, info), reuse, progress)
    avail = {m: c for m, c in candidates.items() if c.get("available")}
    if not avail:
        raise RigError(f"no extrinsics solver could run: {candidates}")
    chosen = min(avail, key=lambda m: avail[m]["check_rms_px"])
    Rf, tf = avail[chosen]["R"], avail[chosen]["t_m"]
    pair_rms = {pp.name: _predict_rms(pp, thermal, Rf, tf) for pp in poses}
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    dist = {pp.name: float(np.linalg.norm(pp.R_rgb @ centre + pp.t_rgb)) for pp in poses}
    return ExtrinsicsResult(
        R=Rf, t=tf, method=chosen, inliers=[pp.name for pp in used],
        rejected={pp.name: float(ei) for pp, ei, k in zip(poses, e, inl, strict=True) if not k},
        pair_rms_px=pair_rms, candidates=candidates, board_distance_m=dist, skipped=skipped)
