"""RGBTWarp on small synthetic cameras against truths written out here (the lens by hand,
``helpers.project_by_hand``; homographies, plane hits and lens folds from their formulas; bilinear sampling of
ramps, which is exact): fast enough to run for every mutant scripts/mutation_check.py plants in rgbt/warp.py."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import torch
from helpers import project_by_hand

from rgbt.calibration import CameraModel, Extrinsics, Homography, RigCalibration
from rgbt.errors import CalibrationError, GeometryError, WarpInputError
from rgbt.planes import Plane
from rgbt.synthetic import rotation_matrix
from rgbt.warp import RGBTWarp

pytestmark = pytest.mark.usefixtures("one_torch_thread")

W, H = 64, 48  # the thermal (output) frame
# RGB 96x72 (f 110/114, barrel; its fold at r = 1/sqrt(0.66) = 1.23 lies beyond every ray of the output frame);
# thermal 64x48 (f 50, so the RGB image covers only part of the output)
RGB = CameraModel((96, 72), [[110, 0, 47.3], [0, 114, 35.6], [0, 0, 1]], [-0.22, 0.07, 1e-3, -6e-4, -0.01])
TH = CameraModel((W, H), [[50, 0, 31.7], [0, 51.5, 23.4], [0, 0, 1]], [-0.12, 0.03, -4e-4, 3e-4, 0.0])
R0 = rotation_matrix(0.02, -0.015, 0.01)
T0 = np.array([0.08, 0.01, -0.005])
CAL = RigCalibration(rgb=RGB, thermal=TH, extrinsics=Extrinsics(R0, T0))
# lens-free cameras for the pure homography cases
RGB0 = CameraModel((96, 72), [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], np.zeros(5))
TH0 = CameraModel((W, H), [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]], np.zeros(5))


# --------------------------------------------------------------------------------------------- truths, by hand
def out_pixels(w: int = W, h: int = H) -> np.ndarray:
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([uu.ravel(), vv.ravel()], 1)


def distort(cam: CameraModel, und: np.ndarray) -> np.ndarray:
    """Undistorted pixels (N, 2) -> distorted ones by the lens equations written out (helpers.project_by_hand)."""
    return project_by_hand(cam, np.c_[und, np.ones(len(und))] @ np.linalg.inv(cam.K).T)


def radius(cam: CameraModel, und: np.ndarray) -> np.ndarray:
    K = cam.K
    return np.hypot((und[:, 0] - K[0, 2]) / K[0, 0], (und[:, 1] - K[1, 2]) / K[1, 1])


def apply_h(Hm: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.c_[p, np.ones(len(p))] @ Hm.T
    return q[:, :2] / q[:, 2:], q[:, 2]


def plane_h(cal: RigCalibration, n, d: float) -> np.ndarray:
    """RGB -> thermal homography of the plane n . X_rgb = d: K_t (R + t n^T / d) K_rgb^-1 (d = inf: K_t R K_rgb^-1)."""
    M = cal.extrinsics.R + (np.outer(cal.extrinsics.t_m, n) / d if math.isfinite(d) else 0.0)
    return cal.thermal.K @ M @ np.linalg.inv(cal.rgb.K)


def plane_hits(cal: RigCalibration, n, d: float, w: int = W, h: int = H, p: np.ndarray | None = None) -> np.ndarray:
    """Whether each output pixel's (or each of ``p``'s) thermal ray meets the plane in front of both cameras
    (line-plane intersection in the RGB frame: from the thermal centre C = -R^T t along D = R^T K_t^-1 (u, v, 1))."""
    R, t = cal.extrinsics.R, cal.extrinsics.t_m
    p = out_pixels(w, h) if p is None else p
    D = (np.c_[p, np.ones(len(p))] @ np.linalg.inv(cal.thermal.K).T) @ R  # rows R^T ray
    if not math.isfinite(d):
        return D[:, 2] > 0
    C = -R.T @ t
    nD = D @ np.asarray(n, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (d - np.dot(n, C)) / nD
    return (nD != 0) & (s > 0) & (C[2] + s * D[:, 2] > 0)


def near_image(uc: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Less than a quarter of the image's larger side outside the RGB image's pixel centres (strictly)."""
    m = 0.25 * max(size)
    return (uc[:, 0] > -m) & (uc[:, 0] < size[0] - 1 + m) & (uc[:, 1] > -m) & (uc[:, 1] < size[1] - 1 + m)


def coarse_truth(cal: RigCalibration, plane: Plane, r_fold: float, w: int = W, h: int = H
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The documented per-sample map: the homography exact at every output pixel, the lens displacement exact on
    the pixels every 8 (a grid covering the output) and bilinear between, but exact distortion for pixels with a
    weight on a grid point beyond the lens fold, not in front of both cameras, or more than a quarter of the
    image's size outside the RGB image. Returns (pts (h, w, 2), whether such a grid point touches (h, w))."""
    cam = cal.rgb
    H_inv = np.linalg.inv(plane_h(cal, np.array(plane.normal), plane.distance_m))
    und, _ = apply_h(H_inv, out_pixels(w, h))
    hc, wc = math.ceil((h - 1) / 8) + 1, math.ceil((w - 1) / 8) + 1
    gy, gx = np.mgrid[0:hc, 0:wc] * 8.0
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    undc, _ = apply_h(H_inv, grid)
    bad = ((radius(cam, undc) >= r_fold) | ~plane_hits(cal, np.array(plane.normal), plane.distance_m, p=grid)
           | ~near_image(undc, cam.image_size)).reshape(hc, wc)
    disp = np.where(bad.reshape(-1, 1), 0.0, distort(cam, undc) - undc).reshape(hc, wc, 2)
    p = out_pixels(w, h)
    i, j = (p[:, 0] // 8).astype(int), (p[:, 1] // 8).astype(int)
    fu, fv = (p[:, 0] % 8 / 8)[:, None], (p[:, 1] % 8 / 8)[:, None]
    i1, j1 = np.minimum(i + 1, wc - 1), np.minimum(j + 1, hc - 1)
    d = ((1 - fu) * (1 - fv) * disp[j, i] + fu * (1 - fv) * disp[j, i1] + (1 - fu) * fv * disp[j1, i]
         + fu * fv * disp[j1, i1])
    near = ((bad[j, i] & (fu[:, 0] < 1) & (fv[:, 0] < 1)) | (bad[j, i1] & (fu[:, 0] > 0) & (fv[:, 0] < 1))
            | (bad[j1, i] & (fu[:, 0] < 1) & (fv[:, 0] > 0)) | (bad[j1, i1] & (fu[:, 0] > 0) & (fv[:, 0] > 0)))
    pts = np.where(near[:, None], distort(cam, und), und + d)
    return pts.reshape(h, w, 2), near.reshape(h, w)


def inside(pts: np.ndarray, size: tuple[int, int], margin: float = 1e-6) -> np.ndarray:
    """Within the pixel centres (bilinear sampling; ``margin=0.5``: within the pixels) of an image of ``size``."""
    return ((pts[..., 0] >= -margin) & (pts[..., 0] <= size[0] - 1 + margin)
            & (pts[..., 1] >= -margin) & (pts[..., 1] <= size[1] - 1 + margin))


def ramp(size: tuple[int, int], coef: tuple[float, float, float], scale: float = 1.0) -> np.ndarray:
    """An image a + b x + c y of full-resolution pixel coordinates, drawn at ``scale`` (pixel i centred on
    (i + 0.5) / scale - 0.5): bilinear sampling of it is exact."""
    w, h = size
    x = (np.arange(w) + 0.5) / scale - 0.5
    y = (np.arange(h) + 0.5) / scale - 0.5
    return coef[0] + coef[1] * x[None, :] + coef[2] * y[:, None]


def ramp_at(pts: np.ndarray, coef) -> np.ndarray:
    return coef[0] + coef[1] * pts[..., 0] + coef[2] * pts[..., 1]


@pytest.fixture(scope="module")
def warp() -> RGBTWarp:
    return RGBTWarp(CAL, distance_m=2.0)


# --------------------------------------------------------------------------------------------- the fixed geometry
def test_fixed_maps_forward_and_valid_mask_by_hand(warp):
    Hm = plane_h(CAL, (0, 0, 1), 2.0)
    rgb_pts = distort(RGB, apply_h(np.linalg.inv(Hm), out_pixels())[0]).reshape(H, W, 2)
    th_pts = distort(TH, out_pixels()).reshape(H, W, 2)
    np.testing.assert_allclose(warp.sample_points("rgb").numpy(), rgb_pts, rtol=0, atol=1e-9)
    np.testing.assert_allclose(warp.sample_points("thermal").numpy(), th_pts, rtol=0, atol=1e-9)
    truth = inside(rgb_pts, RGB.image_size) & inside(th_pts, TH.image_size)
    assert 0.3 < truth.mean() < 0.95  # the RGB camera sees only part of the output
    assert np.array_equal(warp.valid_mask()[0, 0].numpy(), truth)
    # forward on ramps (exact under bilinear sampling): three RGB channels, then thermal
    coefs = [(0.1, 0.01, 0.002), (0.5, -0.003, 0.004), (-0.2, 0.002, -0.005)]
    ct = (0.3, 0.004, 0.007)
    rgb = torch.from_numpy(np.stack([ramp(RGB.image_size, c) for c in coefs]))[None]
    th = torch.from_numpy(ramp(TH.image_size, ct))[None, None]
    out, valid = warp(torch.cat([rgb, rgb * 2]), torch.cat([th, th * 2]), return_valid=True)
    assert out.shape == (2, 4, H, W) and valid.shape == (2, 1, H, W) and valid.dtype == torch.bool
    assert torch.equal(valid[0, 0], torch.from_numpy(truth)) and torch.equal(valid[1], valid[0])
    expect = np.stack([*(ramp_at(rgb_pts, c) for c in coefs), ramp_at(th_pts, ct)])
    np.testing.assert_allclose(out[0].numpy()[:, truth], expect[:, truth], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[1].numpy()[:, truth], 2 * expect[:, truth], rtol=0, atol=1e-9)
    # the thermal channel is valid where only the thermal camera sees: it is sampled there too
    th_only = inside(th_pts, TH.image_size) & ~truth
    assert th_only.sum() > 50
    np.testing.assert_allclose(out[0, 3].numpy()[th_only], expect[3][th_only], rtol=0, atol=1e-9)
    image = warp(rgb, th)  # without return_valid: the image alone
    assert isinstance(image, torch.Tensor) and torch.equal(image, out[:1])


def test_reduced_scale_inputs_sample_the_same_points(warp):
    """RGB at 5/8 (not an integer reduction) and at 1/2, thermal at 1/2; a ramp drawn at that scale samples
    the same full-resolution points."""
    Hm = plane_h(CAL, (0, 0, 1), 2.0)
    rgb_pts = distort(RGB, apply_h(np.linalg.inv(Hm), out_pixels())[0]).reshape(H, W, 2)
    th_pts = distort(TH, out_pixels()).reshape(H, W, 2)
    c, ct = (0.1, 0.01, 0.002), (0.3, 0.004, 0.007)
    for (rw, rh), s in (((60, 45), 0.625), ((48, 36), 0.5)):
        rgb = torch.from_numpy(np.stack([ramp((rw, rh), c, s)] * 3))[None]
        th = torch.from_numpy(ramp((32, 24), ct, 0.5))[None, None]
        out, valid = warp(rgb, th, return_valid=True)
        # inside the reduced image: pixel centres (p + 0.5) s - 0.5 within [0, w - 1]
        seen = inside((rgb_pts + 0.5) * s - 0.5, (rw, rh)) & inside((th_pts + 0.5) * 0.5 - 0.5, (32, 24))
        assert np.array_equal(valid[0, 0].numpy(), seen)
        np.testing.assert_allclose(out[0, 0].numpy()[seen], ramp_at(rgb_pts, c)[seen], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out[0, 3].numpy()[seen], ramp_at(th_pts, ct)[seen], rtol=0, atol=1e-9)
        v = warp.valid_mask((rw, rh), (32, 24))
        assert v.shape == (1, 1, H, W) and np.array_equal(v[0, 0].numpy(), seen)
    # explicit scales win over the sizes; a thermal image that is no exact reduction is refused
    v = warp.valid_mask((60, 45), thermal_size=(W, H), rgb_scale=0.625, thermal_scale=1.0, device="cpu")
    assert np.array_equal(v[0, 0].numpy(), inside((rgb_pts + 0.5) * 0.625 - 0.5, (60, 45))
                          & inside(th_pts, TH.image_size))
    with pytest.raises(WarpInputError, match="exact reduction"):
        warp(torch.zeros(1, 3, 72, 96, dtype=torch.float64), torch.zeros(1, 1, 40, 53, dtype=torch.float64))
    with pytest.raises(WarpInputError, match="exact reduction"):
        warp.valid_mask(thermal_size=(53, 40))


def test_float32_and_input_checks(warp):
    c = (0.1, 0.01, 0.002)
    rgb = torch.from_numpy(np.stack([ramp(RGB.image_size, c)] * 3))[None]
    th = torch.from_numpy(ramp(TH.image_size, c))[None, None]
    a = warp(rgb, th)
    b = warp(rgb.float(), th.float())
    assert b.dtype == torch.float32 and float((b.double() - a).abs().max()) < 1e-5
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        warp(rgb[0], th)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        warp(rgb, th[0])
    with pytest.raises(TypeError, match="floating"):
        warp(rgb, th.to(torch.int32))
    with pytest.raises(ValueError, match="batch sizes differ"):
        warp(torch.cat([rgb, rgb]), th)
    with pytest.raises(ValueError, match="share dtype"):
        warp(rgb, th.float())


def test_lens_folds_are_not_seen():
    """Output pixels beyond a lens model's first turning point (k1 only: r = 1 / sqrt(-3 k1)) are not valid,
    on the thermal side (its own rays) and on the RGB side (the rays H^-1 gives it)."""
    th = CameraModel((W, H), [[50, 0, 31.5], [0, 52, 23.5], [0, 0, 1]], [-0.9, 0, 0, 0, 0])  # fold r = 0.6086
    rgb = CameraModel((96, 72), [[30, 0, 47.5], [0, 31, 35.5], [0, 0, 1]], [-1.2, 0, 0, 0, 0])  # fold 0.527
    Hm = np.array([[1.0, 0.02, 1.5], [-0.01, 1.0, -0.7], [0, 0, 1]])
    warp = RGBTWarp(RigCalibration(rgb=rgb, thermal=th, homography=Homography(Hm)))
    p = out_pixels()
    und_rgb = apply_h(np.linalg.inv(Hm), p)[0]
    r_t, r_r = radius(th, p).reshape(H, W), radius(rgb, und_rgb).reshape(H, W)
    f_t, f_r = 1 / math.sqrt(2.7), 1 / math.sqrt(3.6)
    band = (np.abs(r_t - f_t) < 3e-4) | (np.abs(r_r - f_r) < 3e-4)  # the limit is found on a 20001-sample grid
    rgb_pts = distort(rgb, und_rgb).reshape(H, W, 2)
    th_pts = distort(th, p).reshape(H, W, 2)
    truth = (r_t < f_t) & (r_r < f_r) & inside(rgb_pts, rgb.image_size) & inside(th_pts, th.image_size)
    assert (inside(th_pts, th.image_size) & (r_t >= f_t)).sum() > 100  # folded rays would land in the image
    assert (inside(rgb_pts, rgb.image_size) & (r_r >= f_r) & (r_t < f_t)).sum() > 100
    got = warp.valid_mask()[0, 0].numpy()
    assert np.array_equal(got[~band], truth[~band])
    assert warp.source_density("thermal") > 0


@pytest.mark.parametrize("zrow, xrow, yrow", [
    ([-1 / 16, 0, 1], [-1, 0, 32], [0, -1, 30]), ([-1 / 24, 0, 1], [-1, 0, 32], [0, -1, 30]),
    ([-1 / 32, 0, 1], [-1, 0, 40], [0, 1, -24]), ([0, -1 / 16, 1], [-1, 0, 40], [0, -1, 24]),
    ([0, -1 / 32, 1], [1, 0, -32], [0, -1, 30])])
def test_behind_the_rgb_camera_is_not_seen(zrow, xrow, yrow):
    """H^-1 with a horizon (z = 0) across the output: the side of the frame's centre is in front; points behind
    the RGB camera project into its image too (sign flipped) but are not valid, nor is the horizon itself."""
    Hi = np.array([xrow, yrow, zrow], np.float64)
    warp = RGBTWarp(RigCalibration(rgb=RGB0, thermal=TH0, homography=Homography(np.linalg.inv(Hi))))
    p = out_pixels()
    z = p @ np.array(zrow[:2]) + zrow[2]
    num = np.c_[p, np.ones(len(p))] @ Hi[:2].T
    und = np.where((z != 0)[:, None], num / np.where(z != 0, z, 1.0)[:, None], num)
    z_centre = zrow[0] * W / 2 + zrow[1] * H / 2 + zrow[2]
    front = (z * math.copysign(1.0, z_centre) > 0).reshape(H, W)
    seen = inside(und.reshape(H, W, 2), RGB0.image_size)
    assert (seen & front).sum() > 200 and (seen & ~front).sum() > 200
    assert np.array_equal(warp.valid_mask()[0, 0].numpy(), seen & front)


def test_a_homography_with_a_small_inverse_corner_is_normalised():
    """H^-1[2, 2] = 1e-4 (a strong perspective): H^-1 is scaled to H^-1[2, 2] = 1 before use (kornia divides by
    z + 1e-8, which would be a 1 % error at z ~ 1e-6)."""
    Hm = np.array([[1.0, 0.0, -100.0], [0.0, 1.0, 0.0], [100.0, 0.0, 1.0]])
    warp = RGBTWarp(RigCalibration(rgb=RGB0, thermal=TH0, homography=Homography(Hm)))
    assert abs(np.linalg.inv(Hm)[2, 2]) < 1e-3
    und, _ = apply_h(np.linalg.inv(Hm), out_pixels())
    np.testing.assert_allclose(warp.sample_points("rgb").numpy().reshape(-1, 2), und, rtol=1e-7, atol=1e-9)


def _density_truth(pts: np.ndarray, sel: np.ndarray) -> float:
    """Smallest singular value of the map's Jacobian (numpy's central differences) over ``sel``."""
    J = np.stack([np.stack(np.gradient(pts[..., 0], axis=(1, 0)), -1),
                  np.stack(np.gradient(pts[..., 1], axis=(1, 0)), -1)], -2)  # (H, W, 2, 2)
    return float(np.linalg.svd(J, compute_uv=False)[..., -1][sel].min())


def test_source_density_by_hand():
    # the RGB image covers the left part of the output, where a perspective H^-1 is densest
    Hi = np.array([[2.5, 0.2, 10.0], [-0.15, 1.6, 5.0], [0.006, 0.002, 1.0]])
    warp = RGBTWarp(RigCalibration(rgb=RGB0, thermal=TH, homography=Homography(np.linalg.inv(Hi))))
    pts = apply_h(Hi, out_pixels())[0].reshape(H, W, 2)
    sel = inside(pts, RGB0.image_size)
    assert 0.2 < sel.mean() < 0.9
    d = warp.source_density("rgb")
    assert d == pytest.approx(_density_truth(pts, sel), rel=1e-9)
    assert d < 0.98 * _density_truth(pts, np.ones_like(sel)) or d > 1.02 * _density_truth(pts, np.ones_like(sel))
    th_pts = distort(TH, out_pixels()).reshape(H, W, 2)
    d_t = warp.source_density("thermal")
    assert d_t == pytest.approx(_density_truth(th_pts, inside(th_pts, TH.image_size)), rel=1e-9) and d_t < 1
    far = RGBTWarp(RigCalibration(rgb=RGB0, thermal=TH0, homography=Homography(np.array([[1, 0, 5000.0],
                                                                                         [0, 1, 0], [0, 0, 1]]))))
    assert far.source_density("rgb") == 0.0  # the RGB camera sees none of the output
    with pytest.raises(ValueError, match="camera must be"):
        warp.source_density("depth")


def test_properties_repr_and_pickle(warp, tmp_path):
    assert warp.output_size == (W, H) and warp.plane_distance_m == 2.0
    assert warp.camera("rgb") is CAL.rgb and warp.camera("thermal") is CAL.thermal
    with pytest.raises(ValueError, match="camera must be"):
        warp.camera("ir")
    assert RGBTWarp(CAL).plane_distance_m == math.inf  # extrinsics, no homography: the plane at infinity
    only_h = RigCalibration(rgb=RGB, thermal=TH, homography=Homography(plane_h(CAL, (0, 0, 1), 7.0), 7.0))
    assert RGBTWarp(only_h).plane_distance_m == 7.0
    no_d = RigCalibration(rgb=RGB, thermal=TH, homography=Homography(plane_h(CAL, (0, 0, 1), 7.0)))
    assert RGBTWarp(no_d).plane_distance_m == math.inf
    assert "output=64x48" in repr(warp) and "distance_m=2.0" in repr(warp)
    warp.valid_mask()
    warp.rgb_sample_points(plane=Plane((0, 0.2, 0.98), 3.0))
    clone = pickle.loads(pickle.dumps(warp))
    assert clone._base is None and clone._grids == {} and clone._plane_maps == {} and clone._rays == {}
    assert torch.equal(clone.valid_mask(), warp.valid_mask())
    assert torch.equal(clone.rgb_sample_points(plane=Plane((0, 0.2, 0.98), 3.0))[0],
                       warp.rgb_sample_points(plane=Plane((0, 0.2, 0.98), 3.0))[0])
    with pytest.raises(ValueError, match="depth_camera"):
        RGBTWarp(CAL, depth_camera="ir")


# --------------------------------------------------------------------------------------------- labels
def test_warp_labels_nearest_by_hand():
    """Nearest-neighbour gather, OpenCV convention (pixel i covers [i - 0.5, i + 0.5)), fill outside; every
    output pixel checked against unique per-pixel labels, in both frames and at another scale."""
    th = CameraModel((W, H), [[50, 0, 31.7], [0, 51, 23.4], [0, 0, 1]], [0.25, 0.05, 0, 0, 0])  # pincushion
    Hm = np.array([[1.0, 0.01, 9.3], [0.02, 0.98, 5.6], [0, 0, 1]])  # RGB 40x30 inside a shifted footprint
    rgb = CameraModel((40, 30), [[40, 0, 19.6], [0, 41, 14.3], [0, 0, 1]], [-0.05, 0, 0, 0, 0])
    warp = RGBTWarp(RigCalibration(rgb=rgb, thermal=th, homography=Homography(Hm)))
    th_pts = distort(th, out_pixels()).reshape(H, W, 2)
    rgb_pts = distort(rgb, apply_h(np.linalg.inv(Hm), out_pixels())[0]).reshape(H, W, 2)
    for camera, pts, (w, h), s in (("thermal", th_pts, (W, H), 1.0), ("rgb", rgb_pts, (40, 30), 1.0),
                                   ("thermal", th_pts, (80, 60), 1.25), ("rgb", rgb_pts, (20, 15), 0.5)):
        labels = np.arange(w * h, dtype=np.int64).reshape(h, w) * 3 + 1
        uv = (pts + 0.5) * s - 0.5
        ix, iy = np.floor(uv[..., 0] + 0.5), np.floor(uv[..., 1] + 0.5)
        seen = (ix >= 0) & (ix <= w - 1) & (iy >= 0) & (iy <= h - 1)
        assert (~seen).sum() > 50 and (ix[seen] == 0).any() and (iy[seen] == 0).any()
        assert (ix[seen] == w - 1).any() and (iy[seen] == h - 1).any()
        expect = np.where(seen, labels[iy.clip(0, h - 1).astype(int), ix.clip(0, w - 1).astype(int)], 7)
        out = warp.warp_labels(labels.astype(np.int32), camera, fill=7)
        assert out.dtype == torch.int64 and out.shape == (H, W)
        assert np.array_equal(out.numpy(), expect), camera
        batch = warp.warp_labels(torch.from_numpy(np.stack([labels, labels + 1])), camera, fill=7,
                                 plane=None, scale=s)
        assert batch.shape == (2, H, W) and np.array_equal(batch[1].numpy(), np.where(seen, expect + 1, 7))
    with pytest.raises(TypeError, match="integers"):
        warp.warp_labels(np.zeros((H, W), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W\) or \(B, H, W\)"):
        warp.warp_labels(np.zeros((1, 1, H, W), np.uint8))
    with pytest.raises(ValueError, match=r"\(H, W\) or \(B, H, W\)"):
        warp.warp_labels(np.zeros(W, np.uint8))
    with pytest.raises(ValueError, match="camera must be"):
        warp.warp_labels(np.zeros((H, W), np.uint8), "ir")


def test_warp_labels_where_the_lens_folds():
    th = CameraModel((W, H), [[50, 0, 31.5], [0, 52, 23.5], [0, 0, 1]], [-0.9, 0, 0, 0, 0])  # fold r = 0.6086
    warp = RGBTWarp(RigCalibration(rgb=RGB0, thermal=th, homography=Homography(np.eye(3))))
    r = radius(th, out_pixels()).reshape(H, W)
    out = warp.warp_labels(np.ones((H, W), np.uint8), "thermal", fill=9).numpy()
    sure = np.abs(r - 1 / math.sqrt(2.7)) > 3e-4
    assert np.array_equal(out[sure], np.where(r < 1 / math.sqrt(2.7), 1, 9)[sure]) and (out == 9).sum() > 100


# --------------------------------------------------------------------------------------------- planes
PLANES = [Plane((0, 0, 1), 2.0), Plane((0, 0.6, 0.8), 1.5), Plane((0.3, -0.2, 0.93), 3.0), Plane((0, 0, 1), math.inf)]


@pytest.mark.parametrize("plane", PLANES, ids=["fronto", "ground", "oblique", "infinity"])
def test_plane_maps_by_hand(warp, plane):
    pts, ok = warp.rgb_sample_points(plane=plane)
    assert pts.dtype == torch.float32 and pts.shape == (H, W, 2) and ok.shape == (H, W)
    Hm = plane_h(CAL, np.array(plane.normal), plane.distance_m)
    truth, _ = coarse_truth(CAL, plane, 1 / math.sqrt(0.66))
    assert bool(ok.all())
    np.testing.assert_allclose(pts.double().numpy(), truth, rtol=0, atol=2e-4)  # float32: measured 6e-5
    exact = distort(RGB, apply_h(np.linalg.inv(Hm), out_pixels())[0]).reshape(H, W, 2)
    err = np.abs(pts.double().numpy() - exact).max()
    assert 0.02 < err < 0.4, err  # the interpolated lens displacement: measured 0.253 px on this strong lens
    # and the warp through it: forward, valid_mask and one plane per batch element
    c = (0.1, 0.01, 0.002)
    rgb = torch.from_numpy(np.stack([ramp(RGB.image_size, c)] * 3)).float()[None]
    th = torch.from_numpy(ramp(TH.image_size, c)).float()[None, None]
    seen = inside(truth, RGB.image_size) & inside(distort(TH, out_pixels()).reshape(H, W, 2), TH.image_size)
    assert np.array_equal(warp.valid_mask(plane=plane)[0, 0].numpy(), seen)
    assert np.array_equal(warp.valid_mask(plane=[plane])[0, 0].numpy(), seen)
    out, valid = warp(torch.cat([rgb, rgb]), torch.cat([th, th]), return_valid=True, plane=[plane, PLANES[0]])
    assert np.array_equal(valid[0, 0].numpy(), seen)
    np.testing.assert_allclose(out[0, 0].numpy()[seen], ramp_at(truth, c)[seen], rtol=0, atol=1e-4)
    np.testing.assert_allclose(out[0, 3].numpy()[seen],
                               ramp_at(distort(TH, out_pixels()).reshape(H, W, 2), c)[seen], rtol=0, atol=1e-5)
    one = warp(rgb, th, plane=PLANES[0])
    assert float((out[1] - one[0]).abs().max()) < 1e-6


def test_plane_front_and_behind_both_cameras():
    """A wall x_rgb = 0.3 m beside a rig whose thermal camera sits 0.5 m behind the RGB one: thermal rays to the
    left never meet it, those far right meet it behind the RGB camera, the ones between are seen."""
    R = rotation_matrix(0.01, 0.02, -0.01)
    cal = RigCalibration(rgb=RGB0, thermal=TH0, extrinsics=Extrinsics(R, -R @ np.array([0.1, 0.0, -0.5])))
    warp = RGBTWarp(cal)
    n = np.array([1.0, 0.0, 0.0])
    pts, ok = warp.rgb_sample_points(plane=Plane(tuple(n), 0.3))
    hits = plane_hits(cal, n, 0.3).reshape(H, W)
    D = (np.c_[out_pixels(), np.ones(W * H)] @ np.linalg.inv(TH0.K).T) @ R
    behind_rgb = ((D @ n) > 0).reshape(H, W) & ~hits
    assert hits.sum() > 200 and behind_rgb.sum() > 100 and (~hits & ~behind_rgb).sum() > 200
    assert np.array_equal(ok.numpy(), hits)
    Hm = plane_h(cal, n, 0.3)
    und = apply_h(np.linalg.inv(Hm), out_pixels())[0].reshape(H, W, 2)
    np.testing.assert_allclose(pts.double().numpy()[hits], und[hits], rtol=1e-5, atol=1e-3)
    # the plane at infinity: what the thermal rays see in front of the RGB camera, for a rig turned 75 degrees
    turned = RigCalibration(rgb=RGB0, thermal=TH0, extrinsics=Extrinsics(rotation_matrix(0, 1.3, 0), [0.1, 0, 0]))
    _, ok_inf = RGBTWarp(turned).rgb_sample_points(plane=Plane((0, 0, 1), math.inf))
    front = plane_hits(turned, (0, 0, 1), math.inf).reshape(H, W)
    assert 0.1 < front.mean() < 0.9 and np.array_equal(ok_inf.numpy(), front)
    # a ground plane's horizon row (v = c_y: exactly parallel rays, den = 0) never meets it, the rows below do
    # (a grid row too: it is not interpolated from, the rows next to it get the exact distortion)
    lens = CameraModel((96, 72), [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], [-0.1, 0, 0, 0, 0])
    flat = RigCalibration(rgb=lens, thermal=CameraModel((W, H), [[32, 0, 32], [0, 32, 24], [0, 0, 1]], np.zeros(5)),
                          extrinsics=Extrinsics(np.eye(3), [0.1, 0, 0]))
    ground = Plane((0, 1, 0), 1.0)
    pts_g, ok_g = RGBTWarp(flat).rgb_sample_points(plane=ground)
    assert np.array_equal(ok_g.numpy(), np.repeat((np.arange(H) > 24)[:, None], W, 1))
    truth, near = coarse_truth(flat, ground, 1 / math.sqrt(0.3))
    assert near[25:32].all()
    np.testing.assert_allclose(pts_g.double().numpy()[ok_g.numpy()], truth[ok_g.numpy()], rtol=0, atol=2e-4)
    ones = RigCalibration(rgb=RGB0, thermal=TH0, extrinsics=Extrinsics(np.eye(3), [0.1, 0, 0]))
    assert bool(RGBTWarp(ones).rgb_sample_points(plane=Plane((0, 0, 1), math.inf))[1].all())


def test_plane_map_where_the_rgb_lens_folds():
    """An RGB lens folding inside the output's footprint: grid points beyond the fold are not interpolated
    from; the pixels around them get the exact distortion, and those beyond the fold are not seen."""
    rgb = CameraModel((96, 72), [[48, 0, 47.5], [0, 49, 35.5], [0, 0, 1]], [-0.9, 0, 0, 0, 0])  # fold 0.6086
    cal = RigCalibration(rgb=rgb, thermal=TH0, extrinsics=Extrinsics(R0, T0))
    warp = RGBTWarp(cal)
    plane = Plane((0, 0.3, 0.95), 2.5)
    pts, ok = warp.rgb_sample_points(plane=plane)
    Hm = plane_h(cal, np.array(plane.normal), plane.distance_m)
    f = 1 / math.sqrt(2.7)
    truth, near = coarse_truth(cal, plane, f)
    r = radius(rgb, apply_h(np.linalg.inv(Hm), out_pixels())[0]).reshape(H, W)
    gy, gx = np.mgrid[0:7, 0:9] * 8.0
    r_grid = radius(rgb, apply_h(np.linalg.inv(Hm), np.stack([gx.ravel(), gy.ravel()], 1))[0])
    assert np.abs(r_grid - f).min() > 1e-3  # no grid point on the fold
    band = np.abs(r - f) < 3e-4
    assert (r > f).sum() > 200 and near.sum() > 300 and (near & (r < f)).sum() > 50
    assert np.array_equal(ok.numpy()[~band], (r < f)[~band])
    sel = ok.numpy()
    np.testing.assert_allclose(pts.double().numpy()[sel], truth[sel], rtol=0, atol=2e-4)


@pytest.mark.parametrize("size, fold, f", [
    ((64, 20), 1.2, 25.0), ((21, 63), 1.2, 25.0), ((24, 40), 1.2, 25.0), ((40, 24), 1.2, 25.0),
    ((65, 50), 1.2, 25.0), ((66, 49), 1.2, 25.0), ((64, 20), 0.95, 33.6), ((128, 96), 1.200276, 50.0)])
def test_plane_map_sizes_and_the_lens_fold_search(size, fold, f):
    """Outputs under 3 coarse cells (24 px) on an axis are distorted exactly, others on the coarse grid (sizes
    of 8k + 1 and 8k + 2 pixels too); an RGB fold at r = 1.2 (radii to 1.6) or 0.95 (radii to 0.99): the limit is
    searched on the RGB lens up to 1.05 times the next power of two of 8 r, on 20001 samples (one step: 1.05e-4
    here), so only pixels within 1.5 steps of the fold may go either way. The last case puts the fold
    0.45 of a step of a 16 times longer search past a sample, where such a search would stop short of it."""
    w, h = size
    rgb = CameraModel((96, 72), [[30, 0, 47.5], [0, 30, 35.5], [0, 0, 1]], [-1 / (3 * fold**2), 0, 0, 0, 0])
    th = CameraModel((w, h), [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], np.zeros(5))
    cal = RigCalibration(rgb=rgb, thermal=th, extrinsics=Extrinsics(np.eye(3), [0.05, 0, 0]))
    warp = RGBTWarp(cal)
    plane = Plane((0, 0, 1), 4.0)
    pts, ok = warp.rgb_sample_points(plane=plane)
    Hm = plane_h(cal, np.array(plane.normal), plane.distance_m)
    und = apply_h(np.linalg.inv(Hm), out_pixels(w, h))[0]
    r = radius(rgb, und).reshape(h, w)
    band = np.abs(r - fold) < 1.6e-4
    assert np.array_equal(ok.numpy()[~band], (r < fold)[~band])
    sel = ok.numpy()
    if w < 24 or h < 24:
        truth = distort(rgb, und).reshape(h, w, 2)
    else:
        truth, _ = coarse_truth(cal, plane, fold, w, h)
        assert np.abs(truth - distort(rgb, und).reshape(h, w, 2))[sel].max() > 0.01  # interpolated, not exact
    np.testing.assert_allclose(pts.double().numpy()[sel], truth[sel], rtol=0, atol=2e-4)
    seen = sel & inside(truth, rgb.image_size)
    assert np.array_equal(warp.valid_mask(plane=plane)[0, 0].numpy(), seen)
    if fold == 1.2:
        assert (r > 1.2).sum() > 30 or r.max() < 1.0
    elif fold == 0.95:
        assert 0.96 < r.max() <= 1.0 and (r > 0.96).sum() > 10
    else:
        assert ((r > 1.19952) & (r < fold - 1.6e-4)).sum() > 2


def test_plane_cache_keeps_the_four_latest(warp):
    planes = [Plane((0, 0.1 * i, 1), 2.0 + i) for i in range(6)]
    first = [warp.rgb_sample_points(plane=p)[0] for p in planes]
    assert len(warp._plane_maps) == 4 and list(warp._plane_maps) == [p.key() for p in planes[2:]]
    warp.rgb_sample_points(plane=planes[2])  # a hit moves to the end
    assert list(warp._plane_maps)[-1] == planes[2].key()
    again = [warp.rgb_sample_points(plane=p)[0] for p in planes]
    assert all(torch.equal(a, b) for a, b in zip(first, again, strict=True))


def test_defaults_and_the_order_of_geometries():
    """Per call: depth, then plane (the call's, else the warp's default), then the default depth, else fixed."""
    depth = np.full((72, 96), 3.0, np.float32)
    p = Plane((0, 0.2, 0.98), 2.5)
    fixed = RGBTWarp(CAL, distance_m=2.0)
    both = RGBTWarp(CAL, distance_m=2.0, plane=p, depth=depth)
    only_d = RGBTWarp(CAL, distance_m=2.0, depth=depth)
    by_plane = fixed.rgb_sample_points(plane=p)
    by_depth = fixed.rgb_sample_points(depth=depth)
    assert torch.equal(both.rgb_sample_points()[0], by_plane[0])
    assert torch.equal(only_d.rgb_sample_points()[0], by_depth[0])
    assert torch.equal(only_d.rgb_sample_points(plane=p)[0], by_plane[0])
    assert torch.equal(both.rgb_sample_points(depth=depth)[0], by_depth[0])
    assert torch.equal(fixed.rgb_sample_points()[0], fixed.sample_points("rgb"))
    assert torch.equal(fixed.rgb_sample_points()[1], fixed._base_maps()["rgb"][1])
    assert torch.equal(fixed.rgb_sample_points(plane=[p])[0], by_plane[0])
    labels = np.arange(96 * 72).reshape(72, 96)
    assert torch.equal(fixed.warp_labels(labels, "rgb", plane=[p]), fixed.warp_labels(labels, "rgb", plane=p))
    assert not torch.equal(fixed.warp_labels(labels, "rgb", plane=p), fixed.warp_labels(labels, "rgb"))
    with pytest.raises(CalibrationError, match="no extrinsics"):
        RGBTWarp(RigCalibration(rgb=RGB, thermal=TH, homography=Homography(np.eye(3)))).rgb_sample_points(plane=p)


# --------------------------------------------------------------------------------------------- depth
def plane_depth(cam: CameraModel, n, d: float, size: tuple[int, int], scale: float = 1.0) -> np.ndarray:
    """Depth (z, metres) of the plane n . X = d at each pixel of ``cam`` drawn at ``scale`` (rays through the
    distorted pixel centres by cv2.undistortPoints)."""
    w, h = size
    uu, vv = np.meshgrid((np.arange(w) + 0.5) / scale - 0.5, (np.arange(h) + 0.5) / scale - 0.5)
    xy = cam.undistort_points(np.stack([uu.ravel(), vv.ravel()], 1), to_normalized=True)
    return (d / (np.c_[xy, np.ones(len(xy))] @ np.asarray(n, np.float64))).reshape(h, w).astype(np.float32)


def test_depth_of_a_plane_registered_to_the_rgb_camera(warp):
    n, d = np.array([0.0, -0.35, 0.94]), 2.0
    n = n / np.linalg.norm(n)
    Hm = plane_h(CAL, n, d)
    und = apply_h(np.linalg.inv(Hm), out_pixels())[0]
    exact = distort(RGB, und).reshape(H, W, 2)
    seen_rgb = inside(exact, RGB.image_size, 0.5)  # depth is read at the nearest pixel up to its edge
    for size, s, tol in (((96, 72), 1.0, 0.0075), ((48, 36), 0.5, 0.018)):  # measured 0.0050, 0.0120 px
        depth = plane_depth(RGB, n, d, size, s)
        pts, ok = warp.rgb_sample_points(depth=torch.from_numpy(depth))
        assert ok.dtype == torch.bool and pts.shape == (H, W, 2)
        sel = ok.numpy()
        # all that the RGB image sees, but for 2 pixels at half scale (depth pixels centred on (i + 0.5) / s - 0.5)
        assert (sel & ~seen_rgb).sum() == 0 and (seen_rgb & ~sel).sum() <= (0 if s == 1 else 3)
        err = np.abs(pts.double().numpy() - exact)[sel].max()
        assert err < tol, (s, err)  # a tilted plane's depth, bilinear between pixels, one refinement step
    # no depth in the left third: nothing there is valid; a depth image must be 2-D of the camera's aspect
    depth = plane_depth(RGB, n, d, (96, 72))
    depth[:, :32] = 0
    pts, ok = warp.rgb_sample_points(depth=depth)
    assert ok.any() and float(pts[..., 0][ok].min()) > 31
    with pytest.raises(GeometryError, match="shape"):
        warp.rgb_sample_points(depth=torch.ones(96))
    with pytest.raises(GeometryError, match="depth image"):
        warp.rgb_sample_points(depth=np.ones((40, 96), np.float32))


def test_depth_registered_to_the_thermal_camera():
    warp = RGBTWarp(CAL, distance_m=2.0, depth_camera="thermal")
    for size, s, tol in (((W, H), 1.0, 1e-4), ((32, 24), 0.5, 3.5e-4)):  # measured 6.1e-5, 2.3e-4 px
        # a plane at 2.5 m along the thermal axis, tilted: z_t = 2.5 + 0.3 y_t (normalized y of the thermal ray)
        uu, vv = np.meshgrid((np.arange(size[0]) + 0.5) / s - 0.5, (np.arange(size[1]) + 0.5) / s - 0.5)
        ray = TH.undistort_points(np.stack([uu.ravel(), vv.ravel()], 1), to_normalized=True)
        depth = (2.5 / (1 - 0.3 * ray[:, 1])).reshape(size[1], size[0]).astype(np.float32)
        pts, ok = warp.rgb_sample_points(depth=depth)
        rays = np.c_[out_pixels(), np.ones(W * H)] @ np.linalg.inv(TH.K).T
        X_t = rays * (2.5 / (1 - 0.3 * rays[:, 1]))[:, None]
        X = (X_t - T0) @ R0
        exact = project_by_hand(RGB, X).reshape(H, W, 2)
        th_seen = inside(distort(TH, out_pixels()).reshape(H, W, 2), TH.image_size)
        sel = ok.numpy()
        assert sel.sum() > 0.9 * th_seen.sum() and (sel & ~th_seen).sum() == 0
        err = np.abs(pts.double().numpy() - exact)[sel].max()
        assert err < tol, (s, err)
    depth[:, :8] = 0  # no depth left of thermal column 16 (at half scale): those output pixels are not valid
    _, ok = warp.rgb_sample_points(depth=depth)
    u_t = distort(TH, out_pixels())[:, 0].reshape(H, W)
    assert not ok.numpy()[u_t < 15].any() and ok.numpy()[(u_t > 17) & th_seen].mean() > 0.9
    # the same with an RGB lens without a fold (the rays without depth would land far off its image)
    lens_free = RigCalibration(rgb=RGB0, thermal=TH, extrinsics=Extrinsics(R0, T0))
    _, ok = RGBTWarp(lens_free, depth_camera="thermal").rgb_sample_points(depth=depth)
    assert not ok.numpy()[u_t < 15].any() and ok.numpy()[(u_t > 17) & th_seen].mean() > 0.9


def test_plane_map_where_the_plane_passes_the_rgb_camera():
    """A wall 0.3 m beside a rig whose thermal camera sits 0.5 m behind the RGB one: near the line where the wall
    meets the RGB camera's centre plane, H^-1 sends neighbouring grid points far outside the RGB image (or to
    the other side of it, from behind), where the lens displacement is large; interpolating from them put pixels
    inside the RGB image up to 6.2 px off (a bug): those pixels get the exact distortion."""
    rgb = CameraModel((96, 72), [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], [-0.03, 0, 0, 0, 0])  # fold r = 3.33
    R = rotation_matrix(0.01, 0.02, -0.01)
    cal = RigCalibration(rgb=rgb, thermal=TH0, extrinsics=Extrinsics(R, -R @ np.array([0.1, 0.0, -0.5])))
    warp = RGBTWarp(cal)
    plane = Plane((1.0, 0.0, 0.0), 0.3)
    pts, ok = warp.rgb_sample_points(plane=plane)
    truth, near = coarse_truth(cal, plane, 1 / math.sqrt(0.09))
    und = apply_h(np.linalg.inv(plane_h(cal, np.array(plane.normal), 0.3)), out_pixels())[0]
    exact = distort(rgb, und).reshape(H, W, 2)
    sel = ok.numpy()
    np.testing.assert_allclose(pts.double().numpy()[sel], truth[sel], rtol=0, atol=2e-4)
    seen = warp.valid_mask(plane=plane)[0, 0].numpy()
    assert seen.sum() > 300 and (seen & near).sum() > 50
    err = np.abs(pts.double().numpy() - exact)[seen].max()
    assert err < 0.07, err  # measured 0.046 px (before the fix 6.2)
    # a weak lens (fold at r = 12.9, beyond 1.25 times every grid point's radius): the pixels just in front of
    # the RGB camera's centre plane still go past it (radii to 28, between grid points behind and in front)
    rgb = CameraModel((96, 72), [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], [-0.002, 0, 0, 0, 0])
    cal = RigCalibration(rgb=rgb, thermal=TH0, extrinsics=Extrinsics(R, -R @ np.array([0.1, 0.0, -0.5])))
    _, ok = RGBTWarp(cal).rgb_sample_points(plane=plane)
    r = radius(rgb, und).reshape(H, W)
    hits = plane_hits(cal, np.array(plane.normal), 0.3).reshape(H, W)
    assert (hits & (r > 12.91)).sum() > 30 and np.array_equal(ok.numpy(), hits & (r < 1 / math.sqrt(0.006)))


@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_plane_map_grid_points_behind_the_rgb_camera_are_not_interpolated_from(scale):
    """The thermal camera 4 m behind the RGB one and a wall x = 0.3 - 0.2 z (and the same scene 3 times larger):
    rays right of the frame's centre meet it behind the RGB camera, and some of those points project into its
    image (mirrored); grid points there are not interpolated from (the RGB depth changes sign within a cell:
    H^-1 passes through infinity)."""
    rgb = CameraModel((96, 72), [[80, 0, 47.5], [0, 80, 35.5], [0, 0, 1]], [-0.1, 0, 0, 0, 0])
    cal = RigCalibration(rgb=rgb, thermal=TH0, extrinsics=Extrinsics(np.eye(3), [0, 0, 4.0 * scale]))
    n = np.array([1.0, 0, 0.2]) / np.linalg.norm([1.0, 0, 0.2])
    plane = Plane(tuple(n), 0.3 * scale * n[0])
    pts, ok = RGBTWarp(cal).rgb_sample_points(plane=plane)
    truth, near = coarse_truth(cal, plane, 1 / math.sqrt(0.3))
    sel = ok.numpy()
    assert sel.sum() > 500 and (sel & near).sum() > 50
    np.testing.assert_allclose(pts.double().numpy()[sel], truth[sel], rtol=0, atol=2e-4)
    hc, wc = 7, 9
    gy, gx = np.mgrid[0:hc, 0:wc] * 8.0
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    behind_but_seen = ~plane_hits(cal, n, plane.distance_m, p=grid) & near_image(
        apply_h(np.linalg.inv(plane_h(cal, n, plane.distance_m)), grid)[0], rgb.image_size)
    assert behind_but_seen.sum() >= 3


@pytest.mark.parametrize("c_rgb, grid_px, uc", [((55.0, 46.5), (64, 48), (119.0, 94.5)),
                                                 ((54.5, 47.0), (64, 48), (118.5, 95.0)),
                                                 ((40.0, 24.0), (0, 0), (-24.0, -24.0))])
def test_plane_map_grid_points_far_outside_the_rgb_image_are_not_interpolated_from(c_rgb, grid_px, uc):
    """H^-1 = 2 (p - c_t) + c_rgb exactly (no baseline, dyadic cameras): a grid corner lands on or within half a
    pixel of the bounds a quarter of the image's size (24 px) past the first and last pixel centres (-24, 119
    and 95); points beyond them are not interpolated from."""
    rgb = CameraModel((96, 72), [[64, 0, c_rgb[0]], [0, 64, c_rgb[1]], [0, 0, 1]], [-0.12, 0, 0, 0, 0])
    th = CameraModel((W, H), [[32, 0, 32], [0, 32, 24], [0, 0, 1]], np.zeros(5))
    cal = RigCalibration(rgb=rgb, thermal=th, extrinsics=Extrinsics(np.eye(3), [0, 0, 0]))
    plane = Plane((0, 0, 1), 3.0)
    pts, ok = RGBTWarp(cal).rgb_sample_points(plane=plane)
    H_inv = np.linalg.inv(plane_h(cal, (0, 0, 1), 3.0))
    assert np.array_equal(apply_h(H_inv, np.array([grid_px], np.float64))[0][0], uc)
    truth, near = coarse_truth(cal, plane, 1 / math.sqrt(0.36))
    block = near[-7:, -7:] if grid_px[0] else near[:7, :7]
    assert bool(ok.all()) and block.all()
    np.testing.assert_allclose(pts.double().numpy(), truth, rtol=0, atol=2e-4)
