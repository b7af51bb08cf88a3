"""Fitting one camera (rgbt.intrinsics.fit through calibrate_camera): every model, strong distortion, fisheye."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from helpers import (
    FOCAL_TOL,
    camera_of,
    focal_errors,
    interior,
    make_views,
    max_model_difference_px,
)

from rgbt.calibration import CameraModel
from rgbt.intrinsics import calibrate_camera
from rgbt.intrinsics.fit import _cv_message, _view_named_in

# Bounds at ~1.5x the values measured on the fixed seeds (24 views, seed 1, 0.25 px noise): relative focal error
# (fx, fy), principal-point error (px), |k1 error|, the fitted lens vs the true one over the covered cells and
# inside their outer ring (px).
RADTAN_BOUNDS = {
    # measured (0.00031, 0.00028), (0.070, 0.386) px, 0.0015, 0.350 px, 0.202 px
    "rgb": {"focal": 0.00047, "pp_px": 0.58, "k1": 0.0023, "lens_px": 0.53, "lens_inner_px": 0.30},
    # measured (0.00092, 0.00154), (1.464, 0.364) px, 0.00044, 0.681 px, 0.379 px
    "thermal": {"focal": 0.0023, "pp_px": 2.2, "k1": 0.00066, "lens_px": 1.0, "lens_inner_px": 0.57},
}


@pytest.mark.parametrize("name", ["rgb", "thermal"])
def test_radtan_recovers_the_synthetic_cameras(rig, views_by_camera, name):
    truth = camera_of(rig, name)
    views = views_by_camera[name]
    res = calibrate_camera(views, rig.board, image_size=truth.image_size)
    bound = RADTAN_BOUNDS[name]
    assert res.camera.views_used == len(views) >= 20
    assert np.all(focal_errors(res, truth) < bound["focal"]), (res.camera.K, truth.K)
    assert np.abs(res.camera.K[:2, 2] - truth.K[:2, 2]).max() < bound["pp_px"]
    # 0.25 px per axis -> RMS of the 2D residual ~ 0.25 * sqrt(2) = 0.354 px (measured 0.349, 0.350)
    assert 0.30 < res.rms_px < 0.40
    assert abs(res.camera.dist_coeffs[0] - truth.dist_coeffs[0]) < bound["k1"]
    # The fitted lens agrees with the true one wherever the board went (the frame's outermost edge included), and
    # more closely inside the outer ring of cells.
    assert max_model_difference_px(res.camera, truth, res.coverage.cells) < bound["lens_px"]
    assert max_model_difference_px(res.camera, truth, interior(res.coverage.cells)) < bound["lens_inner_px"]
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
    # measured fy errors 0.00154 (radtan), 0.00156 (rational), 0.00127 (fisheye); RMS 0.350 for all three
    assert np.all(focal_errors(res, truth) < {"pinhole-radtan": 0.0023, "pinhole-rational": 0.0023,
                                              "fisheye": 0.0019}[model])
    assert 0.30 < res.rms_px < 0.40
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


def test_opencv_fisheye_error_names_the_view(rig, views_by_camera):
    """OpenCV's own message for a view it cannot initialise names the view: we rely on that."""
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


def _degenerate_view(uv: np.ndarray) -> np.ndarray:
    """Points at two places and one beside them: not on one line, but OpenCV's fisheye solver cannot pose it."""
    bad = np.tile(uv[:2], (len(uv) // 2 + 1, 1))[: len(uv)].copy()
    bad[-1] += [30.0, -40.0]
    return bad


def test_fisheye_drops_a_view_the_solver_refuses(rig, views_by_camera):
    """A view the real fisheye solver refuses (its message names no view from rgbt's start) is dropped with its
    reason and the fit goes on."""
    views = list(views_by_camera["thermal"][:10])
    keys, uv = views_by_camera["thermal"][12]
    views.insert(2, (keys, _degenerate_view(uv), "refused.png"))
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["refused.png"]
    assert "fisheye solver" in res.rejected_views[0].reason and "fits without it" in res.rejected_views[0].reason
    assert res.camera.views_used == 10
    assert np.all(focal_errors(res, rig.thermal) < 0.0009)  # measured (0.00050, 0.00058)


@pytest.mark.parametrize("pos", [0, 10])
def test_fisheye_drops_a_view_of_random_points(rig, views_by_camera, pos):
    """A view of random points makes OpenCV's fisheye solver fail without naming it; the views are tried out
    worst-under-a-pinhole-pre-fit first, and the one whose removal lets the fit succeed is dropped (the least
    spread view used to be blamed again and again: "only 3 usable views of 11")."""
    views = list(views_by_camera["thermal"][:10])
    keys, uv = views_by_camera["thermal"][12]
    views.insert(pos, (keys, np.random.default_rng(0).uniform(0, 640, uv.shape), "random.png"))
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["random.png"] and res.camera.views_used == 10
    why = res.rejected_views[0].reason
    assert "fits without it" in why and "pinhole pre-fit" in why and "in function" not in why
    assert np.all(focal_errors(res, rig.thermal) < 0.0009)  # measured (0.00050, 0.00058), as without the view
    assert res.rms_px < 0.53  # measured 0.351


def test_fisheye_refused_view_rules(rig, views_by_camera, monkeypatch):
    """_find_refused_fisheye_view on its own: the random view stands out under the pinhole pre-fit and is found by
    trying views out; when no removal helps, the worst view under the pre-fit is blamed; without a pre-fit, the
    least spread view (as before)."""
    import rgbt.intrinsics.fit as fit_mod
    from rgbt.errors import IntrinsicsError
    from rgbt.intrinsics.views import _View

    good = views_by_camera["thermal"][:8]
    vs = [_View(i, None, k, uv, rig.board.keypoint_positions(k)) for i, (k, uv) in enumerate(good)]
    bad = _View(99, None, vs[2].keys, np.random.default_rng(1).uniform(0, 640, vs[2].uv.shape), vs[2].obj)
    views = [*vs[:3], bad, *vs[3:]]
    size = rig.thermal.image_size
    pre = fit_mod._prefit_view_rms(views, size)
    assert pre is not None and int(np.argmax(pre[1])) == 3 and pre[1][3] > 20 * np.median(pre[1])
    i, why = fit_mod._find_refused_fisheye_view(views, size, None, None)
    assert i == 3 and "fits without it" in why
    tried = []

    def never(views, *a, **k):
        tried.append(len(views))
        raise cv2.error("no")

    monkeypatch.setattr(fit_mod, "_fisheye_calibrate", never)
    i, why = fit_mod._find_refused_fisheye_view(views, size, None, None)
    assert i == 3 and why.endswith("; dropped") and "pinhole pre-fit" in why and tried == [8] * 8  # 8 tries at most

    def no_start(*a, **k):
        raise IntrinsicsError("no start")

    monkeypatch.setattr(fit_mod, "_initial_guess", no_start)
    spreads = [np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] for v in views]
    i, why = fit_mod._find_refused_fisheye_view(views, size, None, None)
    assert i == int(np.argmin(spreads)) and "least spread" in why


def test_fisheye_drops_the_view_opencv_names(rig, views_by_camera, monkeypatch):
    """When OpenCV's message names the view ("for input array N", as it does from an identity start), that view
    is dropped at once. The error raised is OpenCV's own, produced by the real solver on the degenerate view."""
    keys, uv = views_by_camera["thermal"][12]
    bad = _degenerate_view(uv)
    obj = [rig.board.keypoint_positions(k).reshape(-1, 1, 3) for k, _ in views_by_camera["thermal"][:6]]
    img = [u.reshape(-1, 1, 2) for _, u in views_by_camera["thermal"][:6]]
    with pytest.raises(cv2.error) as real_error:
        cv2.fisheye.calibrate([*obj[:4], rig.board.keypoint_positions(keys).reshape(-1, 1, 3), *obj[4:]],
                              [*img[:4], bad.reshape(-1, 1, 2), *img[4:]], (640, 512), np.eye(3), np.zeros(4),
                              flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW)
    assert "Cannot compute the initial pose for input array 4" in str(real_error.value)
    views = list(views_by_camera["thermal"][:10])
    views.insert(2, (keys, bad, "refused.png"))
    real = cv2.fisheye.calibrate

    def from_identity(obj, img, *args, **kw):  # rgbt starts from a guess; make the solver name the view as above
        for i, p in enumerate(img):
            if np.array_equal(np.asarray(p).reshape(-1, 2), bad):
                raise cv2.error(str(real_error.value).replace("input array 4", f"input array {i}"))
        return real(obj, img, *args, **kw)

    monkeypatch.setattr(cv2.fisheye, "calibrate", from_identity)
    res = calibrate_camera(views, rig.board, model="fisheye", image_size=rig.thermal.image_size)
    assert [r.path for r in res.rejected_views] == ["refused.png"]
    assert "found this view degenerate" in res.rejected_views[0].reason
    assert "Cannot compute the initial pose" in res.rejected_views[0].reason
    assert res.camera.views_used == 10 and np.all(focal_errors(res, rig.thermal) < 0.0009)
