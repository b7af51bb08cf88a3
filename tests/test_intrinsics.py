"""One-camera calibration: accuracy on exact projections, outliers, uncertainty, coverage, files, CLI."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from rgbt.calibration import CalibrationError, CameraModel
from rgbt.intrinsics import (
    CameraCalibrationResult,
    IntrinsicsError,
    TooFewViewsError,
    calibrate_camera,
    image_coverage,
    load_camera,
    parameter_std_from_jacobian,
    save_camera,
)
from rgbt.io import ImageReadError
from rgbt.synthetic import rotation_matrix

FOCAL_TOL = {"rgb": 0.002, "thermal": 0.004}


# ------------------------------------------------------------------------------ synthetic views
def aim_points(n: int, rng: np.random.Generator) -> list[tuple[float, float]]:
    """Fractions of the frame to aim the board at: a 3x3 stratification plus the four corners."""
    cells = [(i, j) for i in range(3) for j in range(3)]
    corners = [(0.03, 0.03), (0.97, 0.03), (0.03, 0.97), (0.97, 0.97)]
    out = []
    for k in range(n):
        if k % 4 == 1:
            out.append(corners[(k // 4) % 4])
        else:
            i, j = cells[rng.integers(9)]
            out.append(((j + rng.uniform(0.1, 0.9)) / 3, (i + rng.uniform(0.1, 0.9)) / 3))
    return out


def board_poses(cam: CameraModel, board, n: int, rng: np.random.Generator, distance=(1.2, 2.6),
                max_tilt_deg: float = 45.0, aims=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board->camera poses: board centre on the ray through an aim pixel, 1.2-2.6 m, tilts up to 45 deg."""
    w, h = cam.image_size
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    poses = []
    for fu, fv in aims or aim_points(n, rng):
        ray = cam.undistort_points(np.array([[fu * (w - 1), fv * (h - 1)]]), to_normalized=True)[0]
        X = np.array([ray[0], ray[1], 1.0]) * rng.uniform(*distance)
        tilt = math.radians(max_tilt_deg) * math.sqrt(rng.uniform(0, 1))
        phi = rng.uniform(0, 2 * math.pi)
        R = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-25, 25)))
        poses.append((R, X - R @ centre))
    return poses


def observe(cam: CameraModel, board, pose, rng: np.random.Generator, noise_px: float, border: float = 4.0):
    """Keys and noisy pixels of the tag corners of every tag fully inside the frame (partial boards)."""
    R, t = pose
    keys = (board.tag_ids[:, None] * 5 + np.arange(4)).reshape(-1)
    Xc = board.keypoint_positions(keys) @ R.T + t
    uv = cam.project(Xc)
    w, h = cam.image_size
    inside = ((uv[:, 0] >= border) & (uv[:, 0] <= w - 1 - border) & (uv[:, 1] >= border)
              & (uv[:, 1] <= h - 1 - border) & (Xc[:, 2] > 0))
    # Beyond the lens model's valid field a barrel polynomial folds back: such points are not seen.
    back = cam.undistort_points(uv, to_normalized=True)
    inside &= np.linalg.norm(back - Xc[:, :2] / Xc[:, 2:3], axis=1) < 1e-6
    keep = np.repeat(inside.reshape(-1, 4).all(axis=1), 4)
    return keys[keep], uv[keep] + rng.normal(0.0, noise_px, (int(keep.sum()), 2))


def make_views(cam, board, n=24, seed=0, noise_px=0.25, with_poses=False, **pose_kw):
    """Noisy exact projections of ``n`` board views (those with at least 8 points), optionally with poses."""
    rng = np.random.default_rng(seed)
    poses = board_poses(cam, board, n, rng, **pose_kw)
    views = [observe(cam, board, p, rng, noise_px) for p in poses]
    keep = [i for i, v in enumerate(views) if len(v[0]) >= 8]
    if with_poses:
        return [views[i] for i in keep], [poses[i] for i in keep]
    return [views[i] for i in keep]


def interior(cells: np.ndarray) -> np.ndarray:
    """Covered cells without the outer ring of the grid."""
    inner = np.zeros_like(cells)
    inner[1:-1, 1:-1] = True
    return inner & cells


def camera_of(rig, name: str) -> CameraModel:
    return rig.rgb if name == "rgb" else rig.thermal


def focal_errors(result: CameraCalibrationResult, truth: CameraModel) -> np.ndarray:
    K = result.camera.K
    return np.abs(np.array([K[0, 0] / truth.K[0, 0], K[1, 1] / truth.K[1, 1]]) - 1)


def max_model_difference_px(fit: CameraModel, truth: CameraModel, coverage_cells: np.ndarray) -> float:
    """Largest pixel disagreement of the two models on rays through the covered part of the frame.

    As in mrcal, the two camera frames may differ by a small rotation (a principal-point error is
    mostly absorbed by the board poses), so the best-aligning rotation is fitted first.
    """
    from scipy.optimize import least_squares

    w, h = truth.image_size
    gr, gc = coverage_cells.shape
    uu, vv = np.meshgrid(np.linspace(0, w - 1, 4 * gc), np.linspace(0, h - 1, 4 * gr))
    g = np.stack([uu.ravel(), vv.ravel()], axis=1)
    cell = (np.minimum((g[:, 1] / h * gr).astype(int), gr - 1), np.minimum((g[:, 0] / w * gc).astype(int), gc - 1))
    g = g[coverage_cells[cell]]
    rays = truth.undistort_points(g, to_normalized=True)
    rays = np.c_[rays, np.ones(len(rays))]

    def diff(rvec):
        return (fit.project(rays @ cv2.Rodrigues(rvec)[0].T) - g).ravel()

    best = least_squares(diff, np.zeros(3), x_scale=1e-3)
    return float(np.max(np.linalg.norm(diff(best.x).reshape(-1, 2), axis=1)))


@pytest.fixture(scope="module")
def views_by_camera(rig):
    return {name: make_views(camera_of(rig, name), rig.board, n=24, seed=1, noise_px=0.25)
            for name in ("rgb", "thermal")}


@pytest.fixture(scope="module")
def thermal_radtan(rig, views_by_camera):
    return calibrate_camera(views_by_camera["thermal"], rig.board, image_size=rig.thermal.image_size,
                            name="thermal")


# ------------------------------------------------------------------------- accuracy, all models
@pytest.mark.parametrize("name", ["rgb", "thermal"])
def test_radtan_recovers_the_synthetic_cameras(rig, views_by_camera, name):
    truth = camera_of(rig, name)
    views = views_by_camera[name]
    res = calibrate_camera(views, rig.board, image_size=truth.image_size)
    assert res.camera.views_used == len(views) >= 20
    assert np.all(focal_errors(res, truth) < FOCAL_TOL[name]), (res.camera.K, truth.K)
    assert np.allclose(res.camera.K[:2, 2], truth.K[:2, 2], atol=0.004 * truth.width)
    # 0.25 px per axis -> RMS of the 2D residual ~ 0.25 * sqrt(2) = 0.354 px
    assert 0.30 < res.rms_px < 0.40
    if name == "thermal":
        assert res.rms_px <= 0.5
        assert abs(res.camera.dist_coeffs[0] - truth.dist_coeffs[0]) < 0.03
    # The fitted lens agrees with the true one to well under a pixel wherever the board went
    # (the frame's outermost edge included), and to half a pixel inside the outer ring of cells.
    assert max_model_difference_px(res.camera, truth, res.coverage.cells) < 1.0
    assert max_model_difference_px(res.camera, truth, interior(res.coverage.cells)) < 0.5
    assert not res.rejected_views and len(res.rejected_corners) == 0
    assert res.coverage.fraction == 1.0 and not res.coverage.missing_corners
    assert not any("corner" in w for w in res.warnings)
    # The per-view numbers line up with the views and are what the CameraModel carries.
    assert len(res.per_view_rms_px) == len(res.board_poses) == len(res.view_paths) == len(views)
    assert res.camera.extra["per_view_rms_px"] == pytest.approx(list(res.per_view_rms_px), abs=1e-5)
    overall = math.sqrt(sum(np.sum(r ** 2) for r in res.residuals_px) / sum(len(r) for r in res.residuals_px))
    assert res.rms_px == pytest.approx(overall)
    # 1-sigma focal uncertainty is small and consistent with the actual error
    assert 0 < res.std["fx"] < 0.002 * truth.K[0, 0]
    assert abs(res.camera.K[0, 0] - truth.K[0, 0]) < 5 * res.std["fx"]


@pytest.mark.parametrize("model", ["pinhole-radtan", "pinhole-rational", "fisheye"])
def test_every_model_fits_the_strongly_distorted_thermal_camera(rig, views_by_camera, model):
    truth = rig.thermal
    res = calibrate_camera(views_by_camera["thermal"], rig.board, model=model, image_size=truth.image_size)
    assert res.camera.model == model
    assert len(res.camera.dist_coeffs) == {"pinhole-radtan": 5, "pinhole-rational": 8, "fisheye": 4}[model]
    assert np.all(focal_errors(res, truth) < FOCAL_TOL["thermal"])
    assert res.rms_px <= 0.5
    assert res.std_method.startswith("cv2.calibrateCameraExtended" if model != "fisheye" else "Gauss-Newton")
    assert all(np.isfinite(res.std[k]) and res.std[k] > 0 for k in ("fx", "fy", "cx", "cy"))
    assert np.all(np.isfinite(res.std["dist_coeffs"])) and len(res.std["dist_coeffs"]) == len(res.camera.dist_coeffs)


def test_board_poses_are_the_true_ones(rig, thermal_radtan, views_by_camera):
    views, true_poses = make_views(rig.thermal, rig.board, n=24, seed=1, noise_px=0.25, with_poses=True)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(views, views_by_camera["thermal"], strict=True))
    assert len(thermal_radtan.board_poses) == len(true_poses)
    for (R, t), idx in zip(thermal_radtan.board_poses, thermal_radtan.view_indices, strict=True):
        R0, t0 = true_poses[idx]
        angle = np.degrees(np.linalg.norm(cv2.Rodrigues(R @ R0.T)[0]))
        assert angle < 0.6  # a principal-point error of ~1 px tilts the frame by ~0.1 deg
        assert np.linalg.norm(t - t0) < 0.01 * np.linalg.norm(t0)


def test_strong_distortion_where_opencv_alone_fails(rig):
    """k1 = -0.5: OpenCV's planar initialisation converges to a wrong focal length; ours does not."""
    d = rig.thermal.dist_coeffs.copy()
    d[0] = -0.5
    cam = CameraModel(rig.thermal.image_size, rig.thermal.K, d)
    views = make_views(cam, rig.board, n=20, seed=2, noise_px=0.3, max_tilt_deg=50.0)
    obj = [rig.board.keypoint_positions(k).reshape(-1, 1, 3) for k, _ in views]
    img = [uv.reshape(-1, 1, 2) for _, uv in views]
    rms_cv, K_cv, *_ = cv2.calibrateCamera(obj, img, cam.image_size, None, None)
    res = calibrate_camera(views, rig.board, image_size=cam.image_size)
    assert res.rms_px <= rms_cv + 1e-9
    assert np.all(focal_errors(res, cam) < FOCAL_TOL["thermal"])
    assert res.rms_px < 0.5


def test_rational_camera_matches_opencv(rig):
    truth = CameraModel((640, 512), [[560.0, 0, 318.2], [0, 561.0, 262.7], [0, 0, 1]],
                        [0.2, -0.05, 5e-4, -3e-4, 0.0, 0.55, 0.05, 0.0], model="pinhole-rational")
    views = make_views(truth, rig.board, n=24, seed=3, noise_px=0.25)
    obj = [rig.board.keypoint_positions(k).reshape(-1, 1, 3) for k, _ in views]
    img = [uv.reshape(-1, 1, 2) for _, uv in views]
    rms_cv, K_cv, D_cv, *_ = cv2.calibrateCamera(obj, img, truth.image_size, None, None,
                                                  flags=cv2.CALIB_RATIONAL_MODEL)
    res = calibrate_camera(views, rig.board, model="pinhole-rational", image_size=truth.image_size)
    assert res.rms_px <= rms_cv + 1e-6
    assert res.rms_px == pytest.approx(rms_cv, abs=0.01)
    assert np.all(focal_errors(res, truth) < 0.004)
    # Eight coefficients fit the data but extrapolate wildly at the frame's very edge; inside they agree.
    assert max_model_difference_px(res.camera, truth, interior(res.coverage.cells)) < 0.5


def test_fisheye_camera_matches_opencv(rig):
    truth = CameraModel((640, 512), [[300.0, 0, 321.3], [0, 300.4, 254.6], [0, 0, 1]],
                        [0.05, -0.01, 0.002, -0.001], model="fisheye")
    views = make_views(truth, rig.board, n=24, seed=4, noise_px=0.25, distance=(0.8, 1.8))
    obj = [rig.board.keypoint_positions(k).reshape(-1, 1, 3) for k, _ in views]
    img = [uv.reshape(-1, 1, 2) for _, uv in views]
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    rms_cv, K_cv, D_cv, *_ = cv2.fisheye.calibrate(obj, img, truth.image_size, np.eye(3), np.zeros(4), flags=flags,
                                                   criteria=(3, 100, 1e-12))
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=truth.image_size)
    assert res.rms_px == pytest.approx(rms_cv, abs=1e-4)
    assert np.allclose(res.camera.K, K_cv, rtol=1e-4, atol=1e-3)
    assert np.all(focal_errors(res, truth) < 0.004)
    assert max_model_difference_px(res.camera, truth, res.coverage.cells) < 1.0
    assert max_model_difference_px(res.camera, truth, interior(res.coverage.cells)) < 0.5
    assert abs(res.camera.K[0, 0] - truth.K[0, 0]) < 5 * res.std["fx"]


# ------------------------------------------------------------------------------ uncertainty
def test_jacobian_std_equals_opencv_for_pinhole(rig, thermal_radtan):
    res = thermal_radtan
    obj = [rig.board.keypoint_positions(k) for k in res.keys]
    rvecs = [cv2.Rodrigues(R)[0] for R, _ in res.board_poses]
    tvecs = [t for _, t in res.board_poses]
    img = [res.camera.project(o @ R.T + t) + r
           for o, (R, t), r in zip(obj, res.board_poses, res.residuals_px, strict=True)]
    std = parameter_std_from_jacobian("pinhole-radtan", obj, img, res.camera.K, res.camera.dist_coeffs, rvecs, tvecs)
    ocv = np.array([res.std["fx"], res.std["fy"], res.std["cx"], res.std["cy"], *res.std["dist_coeffs"]])
    assert np.allclose(std, ocv, rtol=1e-3)


def test_fisheye_std_uses_the_right_jacobian_columns(rig):
    """The analytic fisheye std equals one from a finite-difference Jacobian of cv2.fisheye.projectPoints."""
    cam = CameraModel((640, 512), [[300.0, 0, 320], [0, 301.0, 256], [0, 0, 1]], [0.05, -0.01, 0.002, -0.001],
                      model="fisheye")
    views = make_views(cam, rig.board, n=6, seed=5, noise_px=0.3, distance=(0.8, 1.5))
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=cam.image_size, reject_outliers=False)
    K, D = res.camera.K, res.camera.dist_coeffs
    obj = [rig.board.keypoint_positions(k) for k in res.keys]
    rv = [cv2.Rodrigues(R)[0].reshape(3) for R, _ in res.board_poses]
    tv = [t for _, t in res.board_poses]
    img = [res.camera.project(o @ R.T + t) + r
           for o, (R, t), r in zip(obj, res.board_poses, res.residuals_px, strict=True)]

    def project_all(p):
        Kp = np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1]])
        out = []
        for i, o in enumerate(obj):
            e = p[8 + 6 * i:14 + 6 * i]
            uv, _ = cv2.fisheye.projectPoints(o.reshape(-1, 1, 3), e[:3].reshape(3, 1), e[3:].reshape(3, 1), Kp, p[4:8])
            out.append(uv.reshape(-1))
        return np.concatenate(out)

    p0 = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], D, *[np.r_[r, t] for r, t in zip(rv, tv, strict=True)]])
    J = np.zeros((len(project_all(p0)), len(p0)))
    for j in range(len(p0)):
        h = 1e-6 * max(abs(p0[j]), 1e-3)
        dp = np.zeros_like(p0)
        dp[j] = h
        J[:, j] = (project_all(p0 + dp) - project_all(p0 - dp)) / (2 * h)
    r = np.concatenate([i.reshape(-1) for i in img]) - project_all(p0)
    sigma2 = r @ r / (len(r) - len(p0))
    numeric = np.sqrt(np.diag(np.linalg.inv(J.T @ J) * sigma2)[:8])
    analytic = parameter_std_from_jacobian("fisheye", obj, img, K, D, rv, tv)
    assert np.allclose(analytic, numeric, rtol=0.02)
    assert np.allclose(analytic, [res.std[k] for k in ("fx", "fy", "cx", "cy")] + list(res.std["dist_coeffs"]))


def test_reported_sigmas_match_the_actual_errors():
    """Across repeated synthetic calibrations the focal errors scatter like the reported sigmas."""
    from rgbt.board import Board
    from rgbt.synthetic import make_rig

    board = Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12, 22))
    cam = make_rig(1, thermal_size=(320, 256), board=board).thermal
    z = []
    for seed in range(8):
        res = calibrate_camera(make_views(cam, board, n=12, seed=seed, noise_px=0.25), board,
                               image_size=cam.image_size)
        z += [(res.camera.K[0, 0] - cam.K[0, 0]) / res.std["fx"], (res.camera.K[1, 1] - cam.K[1, 1]) / res.std["fy"]]
    rms_z = float(np.sqrt(np.mean(np.square(z))))
    assert 0.35 < rms_z < 1.8, z  # sigmas off by a factor of 2-3 either way would fail


# ------------------------------------------------------------------------------ outliers
def test_corrupted_view_is_rejected(rig, views_by_camera):
    truth = rig.thermal
    views = list(views_by_camera["thermal"])
    rng = np.random.default_rng(7)
    keys, uv = views[5]
    # Swap which tag is which (a mis-decoded board) in one view.
    tags = np.unique(keys // 5)
    perm = dict(zip(tags, rng.permutation(tags), strict=True))
    bad_keys = np.array([perm[k // 5] * 5 + k % 5 for k in keys])
    views.insert(3, (bad_keys, uv, "corrupted.png"))
    res = calibrate_camera(views, rig.board, image_size=truth.image_size)
    rejected = res.rejected_views
    assert [r.path for r in rejected] == ["corrupted.png"]
    assert rejected[0].status == "rejected" and rejected[0].index == 3
    assert rejected[0].rms_px > 5.0  # under the final model, pose refitted
    assert "off by more than" in rejected[0].reason or "far above the median" in rejected[0].reason
    assert res.camera.views_used == len(views) - 1
    assert np.all(focal_errors(res, truth) < FOCAL_TOL["thermal"])
    assert "corrupted.png" in res.summary()
    assert res.camera.extra["rejected_views"][0]["path"] == "corrupted.png"


def test_noisy_view_is_rejected_by_its_rms(rig, views_by_camera):
    views = list(views_by_camera["thermal"])
    rng = np.random.default_rng(8)
    keys, uv = views[2]
    views[2] = (keys, uv + rng.normal(0, 1.5, uv.shape), "blurred.png")
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["blurred.png"]
    assert 1.5 < res.rejected_views[0].rms_px < 2.6  # ~1.5 * sqrt(2) under the final model
    assert res.rms_px < 0.4


def test_single_bad_corners_are_rejected(rig, views_by_camera):
    views = [(k, uv.copy()) for k, uv in views_by_camera["thermal"]]
    planted = {}
    for vi, (dx, dy) in zip((0, 4, 9), ((6.0, 0.0), (0.0, -5.0), (4.0, 4.0)), strict=True):
        keys, uv = views[vi]
        uv[3] += (dx, dy)
        planted[vi] = int(keys[3])
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    assert not res.rejected_views
    found = {(c.view_index, c.key) for c in res.rejected_corners}
    assert set(planted.items()) <= found
    assert len(found) <= len(planted) + 2  # a few genuine tails at most
    assert all(c.residual_px > 2.0 for c in res.rejected_corners if (c.view_index, c.key) in planted.items())
    for vi in planted:
        assert res.views[vi].n_corners_rejected >= 1
    assert res.rms_px < 0.4
    res_keep = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size, reject_outliers=False)
    assert res_keep.rms_px > res.rms_px + 0.03


def test_chessboard_keys_work_too(rig):
    """The solver only sees keys: a chessboard (key = corner index) calibrates like a tag board."""
    from rgbt.board import Board

    board = Board(rows=7, cols=10, type="chessboard", square_size_m=0.06)
    n = 70
    cam = rig.thermal
    rng = np.random.default_rng(12)
    views = []
    for R, t in board_poses(cam, board, 24, rng):
        keys = np.arange(n)
        X = board.keypoint_positions(keys) @ R.T + t
        uv = cam.project(X)
        back = cam.undistort_points(uv, to_normalized=True)
        inside = ((uv >= 4).all(axis=1) & (uv[:, 0] <= cam.width - 5) & (uv[:, 1] <= cam.height - 5)
                  & (np.linalg.norm(back - X[:, :2] / X[:, 2:3], axis=1) < 1e-6))
        if inside.sum() >= 8:
            views.append((keys[inside], uv[inside] + rng.normal(0, 0.2, (int(inside.sum()), 2))))
    keys, uv = views[0]
    first_row = keys < 10
    views.append((np.r_[keys[first_row], 999], np.r_[uv[first_row], [[10.0, 10.0]]], "row.png"))
    res = calibrate_camera(views, board, image_size=cam.image_size)
    # A small board: the focal length is known less well, but within its own error bars.
    assert abs(res.camera.K[0, 0] - cam.K[0, 0]) < 3 * res.std["fx"]
    assert res.std["fx"] < 0.005 * cam.K[0, 0]
    assert np.all(focal_errors(res, cam) < 0.006)
    assert res.rms_px < 0.35
    assert "all points lie on one line" in res.views[-1].reason  # key 999 (not on the board) was ignored


def test_skipped_views_give_reasons(rig, views_by_camera):
    views = list(views_by_camera["thermal"][:8])
    keys, uv = views[0]
    row_tags = [int(i) for i in rig.board.tag_ids[: rig.board.cols]]  # the top row: one line of tags
    sel = np.isin(keys // 5, row_tags)
    views += [(keys[:5], uv[:5], "five.png"), (keys[sel], uv[sel], "row.png"),
              (np.zeros(0, int), np.zeros((0, 2)), "empty.png"), ImageReadError("broken.png: cannot decode image")]
    assert sel.sum() >= 8
    res = calibrate_camera(views, rig.board, image_size=rig.thermal.image_size)
    reasons = {r.label: r.reason for r in res.rejected_views}
    assert "only 5 points" in reasons["five.png"]
    assert "on one line" in reasons["row.png"]
    assert "no tags" in reasons["empty.png"]
    assert "unreadable" in reasons["broken.png"]
    assert res.camera.views_used == 8
    assert all(r.status == "skipped" for r in res.rejected_views)


def test_too_few_views_error_says_why(rig, views_by_camera):
    good = list(views_by_camera["thermal"][:3])
    keys, uv = good[0]
    views = good + [(keys[:6], uv[:6], "a/few.png"), (np.zeros(0, int), np.zeros((0, 2)), "a/blank.png"),
                    ImageReadError("a/bad.png: cannot decode image")]
    with pytest.raises(TooFewViewsError) as e:
        calibrate_camera(views, rig.board, image_size=rig.thermal.image_size, name="thermal camera (a)")
    msg = str(e.value)
    assert msg.startswith("thermal camera (a): only 3 usable views of 6 (need at least 4)")
    assert "few.png" in msg and "too few points" in msg
    assert "blank.png" in msg and "no tags" in msg
    assert "a/bad.png: cannot decode image" in msg and "bad.png" in msg.split("not usable:")[1]
    assert isinstance(e.value, ValueError)


def test_plain_inputs_need_an_image_size(rig, views_by_camera):
    with pytest.raises(IntrinsicsError, match="image_size"):
        calibrate_camera(views_by_camera["thermal"], rig.board)
    with pytest.raises(IntrinsicsError, match="unknown camera model"):
        calibrate_camera(views_by_camera["thermal"], rig.board, model="pinhole", image_size=(640, 512))


class FakeDetections:
    """Just the part of ``rgbt.detect.Detections`` that calibrate_camera reads."""

    def __init__(self, keys, uv, path, image_size, camera="thermal"):
        self._keys, self._uv = keys, uv
        self.path, self.image_size, self.camera, self.reason = path, image_size, camera, ""

    def keypoints(self, include_centres=True):
        return self._keys, self._uv


def test_detection_objects_and_size_mismatch(rig, views_by_camera):
    dets = [FakeDetections(k, uv, f"/data/th/v{i:02d}.png", (640, 512)) for i, (k, uv) in
            enumerate(views_by_camera["thermal"][:10])]
    res = calibrate_camera(dets, rig.board)
    assert res.camera.image_size == (640, 512)
    assert res.name == "thermal camera (/data/th)"
    assert res.view_paths[0] == "/data/th/v00.png"
    dets[4] = FakeDetections(*views_by_camera["thermal"][4], "/data/th/odd.png", (320, 256))
    with pytest.raises(IntrinsicsError, match=r"different sizes.*640x512: v00.png.*320x256: odd.png"):
        calibrate_camera(dets, rig.board)


def test_opencv_fisheye_error_names_the_view(rig, views_by_camera):
    """OpenCV's own message for a view it cannot initialise names the view: we rely on that."""
    from rgbt.intrinsics import _cv_message, _view_named_in

    views = list(views_by_camera["thermal"][:6])
    keys, uv = views[0]
    views.insert(4, (keys, np.tile(uv[:1], (len(uv), 1))))
    obj = [rig.board.keypoint_positions(k).reshape(-1, 1, 3) for k, _ in views]
    img = [u.reshape(-1, 1, 2) for _, u in views]
    with pytest.raises(cv2.error) as e:
        cv2.fisheye.calibrate(obj, img, (640, 512), np.eye(3), np.zeros(4),
                              flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW)
    assert _view_named_in(e.value, len(views)) == 4
    assert "/" not in _cv_message(e.value) and "in function" not in _cv_message(e.value)


@pytest.mark.parametrize("named", [True, False])
def test_fisheye_drops_a_view_the_solver_refuses(rig, views_by_camera, monkeypatch, named):
    """A view the fisheye solver refuses is dropped with its reason and the fit goes on."""
    views = list(views_by_camera["thermal"][:10])
    keys, uv = views_by_camera["thermal"][12]
    views.insert(2, (keys, uv, "refused.png"))
    real = cv2.fisheye.calibrate

    def picky(obj, img, *args, **kw):
        # OpenCV's behaviour for a view it cannot initialise (its message, verbatim but for the index).
        for i, p in enumerate(img):
            if len(p) == len(uv) and np.array_equal(np.asarray(p).reshape(-1, 2), uv):
                where = f"for input array {i}" if named else ""
                raise cv2.error(f"OpenCV(5.1.0) /io/opencv/modules/calib/src/fisheye.cpp:1018: error: (-5:Bad "
                                f"argument) Cannot compute the initial pose {where}: the view is degenerate in "
                                "function 'CalibrateExtrinsics'")
        return real(obj, img, *args, **kw)

    monkeypatch.setattr(cv2.fisheye, "calibrate", picky)
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["refused.png"]
    assert "fisheye solver" in res.rejected_views[0].reason
    if named:
        assert "Cannot compute the initial pose" in res.rejected_views[0].reason
    assert res.camera.views_used == 10
    assert np.all(focal_errors(res, rig.thermal) < 0.01)


# ------------------------------------------------------------------------------ coverage, warnings
def test_coverage_grid_and_corners():
    cov = image_coverage(np.array([[0.0, 0.0], [639.0, 511.0], [320.0, 256.0]]), (640, 512), grid=(8, 6))
    assert cov.cells.shape == (6, 8) and cov.cells.sum() == 3
    assert cov.corners_reached == {"top-left": True, "top-right": False, "bottom-left": False, "bottom-right": True}
    assert cov.fraction == pytest.approx(3 / 48)
    assert cov.max_radius_fraction == pytest.approx(1.0, abs=0.01)


def test_board_kept_in_the_centre_warns_about_corners(rig):
    cam = rig.thermal
    rng = np.random.default_rng(11)
    aims = [(rng.uniform(0.4, 0.6), rng.uniform(0.4, 0.6)) for _ in range(12)]
    views = []
    for p in board_poses(cam, rig.board, 12, rng, distance=(2.2, 2.6), max_tilt_deg=30, aims=aims):
        views.append(observe(cam, rig.board, p, rng, 0.25))
    res = calibrate_camera(views, rig.board, image_size=cam.image_size)
    assert set(res.coverage.missing_corners) == {"top-left", "top-right", "bottom-left", "bottom-right"}
    text = " ".join(res.warnings)
    assert "never reached any corner of the frame" in text and "distortion there is a guess" in text
    assert "% of a 8x6 grid" in text
    assert res.camera.extra["coverage"]["corners_reached"]["top-left"] is False


def test_few_views_warn(rig, views_by_camera):
    res = calibrate_camera(views_by_camera["thermal"][:6], rig.board, image_size=rig.thermal.image_size)
    assert any("only 6 views were used" in w for w in res.warnings)
    assert "warning: only 6 views" in res.summary()


# ------------------------------------------------------------------------------ files
def test_camera_json_round_trip(tmp_path, thermal_radtan):
    path = save_camera(thermal_radtan.camera, tmp_path / "sub" / "camera.json")
    d = json.loads(path.read_text())
    for key in ("image_size", "model", "camera_matrix", "dist_coeffs", "rms_px", "views_used",
                "per_view_rms_px", "std_fx", "std_dist_coeffs", "coverage"):
        assert key in d
    cam = load_camera(path)
    assert cam.image_size == thermal_radtan.camera.image_size and cam.model == "pinhole-radtan"
    assert np.array_equal(cam.K, thermal_radtan.camera.K)
    assert np.array_equal(cam.dist_coeffs, thermal_radtan.camera.dist_coeffs)
    assert cam.rms_px == thermal_radtan.rms_px and cam.views_used == thermal_radtan.camera.views_used
    assert cam.extra["std_fx"] == pytest.approx(thermal_radtan.std["fx"])
    assert cam.extra["coverage"]["fraction"] == pytest.approx(thermal_radtan.coverage.fraction, abs=1e-4)
    X = np.array([[0.1, -0.2, 2.0], [0.3, 0.25, 1.5]])
    assert np.allclose(cam.project(X), thermal_radtan.camera.project(X))


def test_camera_file_errors_name_the_file(tmp_path, thermal_radtan):
    missing = tmp_path / "nope.json"
    with pytest.raises(CalibrationError, match="nope.json"):
        load_camera(missing)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json.*not valid JSON"):
        load_camera(bad)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"image_size": [640, 512], "model": "pinhole-radtan"}))
    with pytest.raises(CalibrationError, match="partial.json.*missing camera_matrix, dist_coeffs"):
        load_camera(partial)
    rig_file = tmp_path / "rig.json"
    rig_file.write_text(json.dumps({"schema": "rgbt.calibration/1", "thermal": thermal_radtan.camera.to_dict(),
                                    "rgb": thermal_radtan.camera.to_dict()}))
    with pytest.raises(CalibrationError, match="rig.json.*say which"):
        load_camera(rig_file)
    assert np.array_equal(load_camera(rig_file, camera="thermal").K, thermal_radtan.camera.K)


# ------------------------------------------------------------------------------ rendered images
@pytest.fixture(scope="module")
def flight_detections(flight_dir):
    """Detections in the rendered synthetic flight (24 board views per camera), once per module."""
    from rgbt.board import load_board
    from rgbt.detect import detect_files

    board = load_board(flight_dir / "board.yaml")
    out = {}
    for name in ("rgb", "thermal"):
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


def _copy_views(src, dst, n):
    import shutil

    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.iterdir())[:n]:
        shutil.copy(p, dst / p.name)
    return dst


def test_cli_calibrates_a_folder_and_skips_a_bad_image(flight_dir, flight_truth, tmp_path, capsys):
    from rgbt.cli import main

    images = _copy_views(flight_dir / "board" / "thermal", tmp_path / "thermal", 8)
    (images / "broken.png").write_bytes(b"not a png")
    out = tmp_path / "out" / "thermal.json"
    rc = main(["calibrate-camera", "--board", str(flight_dir / "board.yaml"), "--images", str(images),
               "--out", str(out), "--camera", "thermal", "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "view_000.png" in text and "view_007.png" in text and "rms px" in text
    assert "broken.png" in text and "unreadable" in text
    assert f"wrote {out}" in text
    cam = load_camera(out)
    truth = CameraModel.from_dict(flight_truth["calibration"]["thermal"])
    assert cam.views_used == 8 and cam.model == "pinhole-radtan"
    assert abs(cam.K[0, 0] / truth.K[0, 0] - 1) < FOCAL_TOL["thermal"]
    assert cam.extra["rejected_views"][0]["path"].endswith("broken.png")
    # 8 views: a plain-words warning that more would be better
    assert "warning: only 8 views" in text


def test_cli_errors_name_the_folder_and_files(flight_dir, tmp_path, capsys):
    from rgbt.cli import main

    board = str(flight_dir / "board.yaml")
    few = _copy_views(flight_dir / "board" / "thermal", tmp_path / "few", 3)
    cv2.imwrite(str(few / "blank.png"), np.full((512, 640), 128, np.uint8))
    rc = main(["calibrate-camera", "--board", board, "--images", str(few), "--out", str(tmp_path / "x.json"),
               "--camera", "thermal", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"thermal camera ({few}): only 3 usable views of 4 (need at least 4)" in err
    assert "blank.png" in err
    assert not (tmp_path / "x.json").exists()

    mixed = _copy_views(flight_dir / "board" / "thermal", tmp_path / "mixed", 4)
    small = cv2.resize(cv2.imread(str(mixed / "view_000.png")), (320, 256))
    cv2.imwrite(str(mixed / "view_small.png"), small)
    rc = main(["calibrate-camera", "--board", board, "--images", str(mixed), "--out", str(tmp_path / "y.json"),
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "different sizes" in err and "640x512: view_000.png" in err and "320x256: view_small.png" in err

    rc = main(["calibrate-camera", "--board", board, "--images", str(tmp_path / "nothing"),
               "--out", str(tmp_path / "z.json")])
    assert rc == 2 and "nothing: not a folder of images" in capsys.readouterr().err
