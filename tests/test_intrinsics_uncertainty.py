"""Parameter uncertainty (rgbt.intrinsics.uncertainty): OpenCV's for pinhole, the Jacobian's for fisheye."""

from __future__ import annotations

import cv2
import numpy as np
from helpers import make_views

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.intrinsics import calibrate_camera, parameter_std_from_jacobian
from rgbt.synthetic import make_rig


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
    board = Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12, 22))
    cam = make_rig(1, thermal_size=(320, 256), board=board).thermal
    z = []
    for seed in range(8):
        res = calibrate_camera(make_views(cam, board, n=12, seed=seed, noise_px=0.25), board,
                               image_size=cam.image_size)
        z += [(res.camera.K[0, 0] - cam.K[0, 0]) / res.std["fx"], (res.camera.K[1, 1] - cam.K[1, 1]) / res.std["fy"]]
    rms_z = float(np.sqrt(np.mean(np.square(z))))
    assert 0.35 < rms_z < 1.8, z  # sigmas off by a factor of 2-3 either way would fail

