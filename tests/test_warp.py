"""RGBTWarp: fused grids against OpenCV, pixel convention, reduced-scale input, gradients, devices."""

from __future__ import annotations

import math
import pickle

import cv2
import numpy as np
import pytest
import torch

from rgbt.calibration import CameraModel, Extrinsics, Homography, RigCalibration, save_calibration
from rgbt.dataset import read_rgb
from rgbt.errors import CalibrationError, WarpInputError
from rgbt.synthetic import make_rig, rotation_matrix
from rgbt.warp import RGBTWarp, distort_pixels, input_scale, pixels_to_grid

DEVICES = ["cpu", *(["cuda"] if torch.cuda.is_available() else [])]
DTYPES = [torch.float32, torch.float64]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=DTYPES, ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


def smooth_image(size: tuple[int, int], channels: int, seed: int, cell_px: int = 40) -> np.ndarray:
    """uint8 (h, w[, c]) low-frequency texture (bilinear sampling at ~1 px scale barely aliases)."""
    w, h = size
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (h // cell_px + 2, w // cell_px + 2, channels)).astype(np.float32)
    img = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return img if channels > 1 else img.reshape(h, w)


def opencv_maps(calib: RigCalibration, distance_m: float | None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Sampling maps built independently with numpy and CameraModel (cv2.projectPoints)."""
    w, h = calib.thermal.image_size
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.stack([uu.ravel(), vv.ravel()], axis=1)
    q = np.c_[out, np.ones(len(out))] @ np.linalg.inv(calib.homography_for(distance_m)).T
    rgb = calib.rgb.distort_points(q[:, :2] / q[:, 2:]).reshape(h, w, 2)
    th = calib.thermal.distort_points(out).reshape(h, w, 2)
    return {"rgb": (rgb[..., 0].astype(np.float32), rgb[..., 1].astype(np.float32)),
            "thermal": (th[..., 0].astype(np.float32), th[..., 1].astype(np.float32))}


def to_tensor(img: np.ndarray, dtype=torch.float32, device="cpu") -> torch.Tensor:
    t = torch.from_numpy(img.astype(np.float64) / 255.0)
    t = t.permute(2, 0, 1) if t.ndim == 3 else t[None]
    return t[None].to(device=device, dtype=dtype)


def fisheye_calibration() -> RigCalibration:
    rgb = CameraModel((480, 360), [[400, 0, 241.3], [0, 401, 178.9], [0, 0, 1]], [-0.08, 0.03, 2e-4, -3e-4, -0.01])
    th = CameraModel((160, 128), [[95, 0, 80.7], [0, 95.3, 63.2], [0, 0, 1]], [0.05, -0.02, 0.004, -0.001],
                     model="fisheye")
    return RigCalibration(rgb=rgb, thermal=th, extrinsics=Extrinsics(rotation_matrix(0.01, -0.008, 0.005),
                                                                     [0.025, 0.002, -0.001]))


# ---------------------------------------------------------------------------------------------- the lens models
@pytest.mark.parametrize("model,dist", [
    ("pinhole-radtan", [-0.31, 0.12, 8e-4, -6e-4, -0.02]),
    ("pinhole-rational", [0.4, -0.2, 1e-3, 5e-4, 0.05, 0.7, -0.1, 0.08]),
    ("pinhole-rational", [-0.2, 0.05, 1e-3, -2e-3, 0.0, 0.1, 0.0, 0.0, 2e-3, -1e-3, 5e-4, 1e-3, 0.01, -0.02]),
    ("fisheye", [0.08, -0.03, 0.01, -0.002]),
])
def test_distort_pixels_matches_opencv(model, dist):
    """kornia's coefficient order and models agree with cv2.projectPoints / cv2.fisheye.projectPoints."""
    cam = CameraModel((640, 512), [[700, 0, 322.4], [0, 702, 259.1], [0, 0, 1]], dist, model=model)
    rng = np.random.default_rng(0)
    uv = rng.uniform([-50, -40], [690, 550], (500, 2))
    ref = cam.distort_points(uv)
    got = distort_pixels(torch.from_numpy(uv), cam).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-8)


def test_pixels_to_grid_is_align_corners():
    g = pixels_to_grid(torch.tensor([[0.0, 0.0], [9.0, 4.0], [4.5, 2.0]]), (10, 5))
    torch.testing.assert_close(g, torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]]))


def test_input_scale():
    assert input_scale((2400, 1800), (2400, 1800)) == (1.0, 1.0)
    assert input_scale((301, 226), (2401, 1801)) == (1 / 8, 1 / 8)  # JPEG DCT sizes round up
    assert input_scale((960, 720), (2400, 1800)) == (0.4, 0.4)
    assert input_scale((10, 10), (2400, 1800), 0.25) == (0.25, 0.25)
    with pytest.raises(ValueError, match="aspect ratio"):
        input_scale((1800, 2400), (2400, 1800))
    with pytest.raises(WarpInputError, match="1800x2400 but the calibration is for 2400x1800"):
        input_scale((1800, 2400), (2400, 1800))


def test_more_than_14_distortion_coefficients_is_a_calibration_error():
    cam = CameraModel((64, 48), [[50, 0, 32], [0, 50, 24], [0, 0, 1]], [0.0] * 15, model="pinhole-rational")
    with pytest.raises(CalibrationError, match="15 distortion coefficients; at most 14"):
        distort_pixels(torch.zeros(1, 2, dtype=torch.float64), cam)


# ---------------------------------------------------------------------------------------------- pixel convention
def test_subpixel_convention_and_homography_direction(dtype):
    """H maps RGB -> thermal pixels; output (u, v) samples RGB at H^-1 (u, v), centre of pixel 0 at 0."""
    cam = CameraModel((40, 30), [[50, 0, 19.5], [0, 50, 14.5], [0, 0, 1]], [0, 0, 0, 0, 0])
    H = np.array([[1, 0, 0.25], [0, 1, -0.5], [0, 0, 1.0]])
    calib = RigCalibration(rgb=cam, thermal=cam, homography=Homography(H))
    vv, uu = np.mgrid[0:30, 0:40].astype(np.float64)
    ramp = uu + 100 * vv
    rgb = torch.from_numpy(np.stack([ramp, 2 * ramp, -ramp]))[None].to(dtype)
    th = torch.from_numpy(ramp)[None, None].to(dtype)
    out, valid = RGBTWarp(calib)(rgb, th, return_valid=True)
    expect = (uu - 0.25) + 100 * (vv + 0.5)
    inner = np.s_[2:-2, 2:-2]
    tol = 1e-9 if dtype == torch.float64 else 2e-3
    np.testing.assert_allclose(out[0, 0].double().numpy()[inner], expect[inner], atol=tol)
    np.testing.assert_allclose(out[0, 1].double().numpy()[inner], 2 * expect[inner], atol=2 * tol)
    np.testing.assert_allclose(out[0, 3].double().numpy(), ramp, atol=tol)  # no distortion: identity
    # the row sampled at v + 0.5 = 29.5 and column u - 0.25 < 0 fall outside the RGB image
    assert not valid[0, 0, -1].any() and not valid[0, 0, :, 0].any() and valid[0, 0, :-1, 1:].all()


# ---------------------------------------------------------------------------------------------- against OpenCV
@pytest.fixture(scope="module")
def textures():
    return smooth_image((2400, 1800), 3, 1), smooth_image((640, 512), 1, 2, cell_px=12)


def test_matches_cv2_remap(rig, textures):
    """The fused grid equals cv2.remap through maps built with CameraModel, to <= 1/255 MAD."""
    calib = rig.calibration(distance_m=30)
    rgb, th = textures
    maps = opencv_maps(calib, 30.0)
    ref_rgb = cv2.remap(rgb, *maps["rgb"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT).astype(np.float64)
    ref_th = cv2.remap(th, *maps["thermal"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT).astype(np.float64)
    warp = RGBTWarp(calib, distance_m=30.0)
    out, valid = warp(to_tensor(rgb), to_tensor(th), return_valid=True)
    out = out[0].double().numpy() * 255
    v = valid[0, 0].numpy()
    assert v.mean() > 0.99
    mad_rgb = np.abs(out[:3].transpose(1, 2, 0) - ref_rgb)[v].mean()
    mad_th = np.abs(out[3] - ref_th)[v].mean()
    assert mad_rgb <= 1.0 and mad_th <= 1.0, (mad_rgb, mad_th)
    # the grids themselves agree with the OpenCV maps to numerical precision
    for name in ("rgb", "thermal"):
        pts = warp.sample_points(name).numpy()
        np.testing.assert_allclose(pts[..., 0], maps[name][0], atol=1e-3)
        np.testing.assert_allclose(pts[..., 1], maps[name][1], atol=1e-3)


def test_fisheye_matches_cv2_remap():
    calib = fisheye_calibration()
    rgb, th = smooth_image((480, 360), 3, 3, cell_px=10), smooth_image((160, 128), 1, 4, cell_px=6)
    maps = opencv_maps(calib, None)
    warp = RGBTWarp(calib)
    out, valid = warp(to_tensor(rgb, torch.float64), to_tensor(th, torch.float64), return_valid=True)
    v = valid[0, 0].numpy()
    ref_th = cv2.remap(th, *maps["thermal"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT).astype(np.float64)
    ref_rgb = cv2.remap(rgb, *maps["rgb"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT).astype(np.float64)
    out = out[0].numpy() * 255
    assert v.mean() > 0.4  # the RGB camera is narrower than the fisheye thermal one
    assert np.abs(out[3] - ref_th)[v].mean() <= 1.0
    assert np.abs(out[:3].transpose(1, 2, 0) - ref_rgb)[v].mean() <= 1.0


# ---------------------------------------------------------------------------------------------- batches, dtypes, grads
def test_batch_equals_stacked_singles(device, dtype):
    rig = make_rig(seed=3, rgb_size=(320, 240), thermal_size=(96, 80))
    warp = RGBTWarp(rig.calibration(distance_m=10.0), distance_m=10.0)
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(3, 3, 240, 320, generator=g, dtype=torch.float64).to(device=device, dtype=dtype)
    th = torch.rand(3, 1, 80, 96, generator=g, dtype=torch.float64).to(device=device, dtype=dtype)
    batch, valid = warp(rgb, th, return_valid=True)
    assert batch.shape == (3, 4, 80, 96) and batch.dtype == dtype and batch.device.type == device.type
    assert valid.shape == (3, 1, 80, 96) and valid.dtype == torch.bool
    singles = torch.cat([warp(rgb[i:i + 1], th[i:i + 1]) for i in range(3)])
    torch.testing.assert_close(batch, singles, rtol=0, atol=1e-6 if dtype == torch.float32 else 1e-12)


def test_float32_matches_float64():
    rig = make_rig(seed=4, rgb_size=(320, 240), thermal_size=(96, 80))
    warp = RGBTWarp(rig.calibration())
    rgb = torch.rand(1, 3, 240, 320, dtype=torch.float64)
    th = torch.rand(1, 1, 80, 96, dtype=torch.float64)
    a = warp(rgb, th)
    b = warp(rgb.float(), th.float())
    assert b.dtype == torch.float32
    torch.testing.assert_close(b.double(), a, atol=1e-4, rtol=0)


def test_gradcheck_both_inputs():
    rig = make_rig(seed=5, rgb_size=(16, 12), thermal_size=(8, 6))
    warp = RGBTWarp(rig.calibration())
    rgb = torch.rand(2, 3, 12, 16, dtype=torch.float64, requires_grad=True)
    th = torch.rand(2, 1, 6, 8, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r, t: warp(r, t), (rgb, th), eps=1e-6, atol=1e-5)
    warp(rgb, th).sum().backward()
    assert rgb.grad.abs().sum() > 0 and th.grad.abs().sum() > 0


def test_rejects_bad_inputs():
    warp = RGBTWarp(make_rig(seed=5, rgb_size=(16, 12), thermal_size=(8, 6)).calibration())
    with pytest.raises(TypeError, match="floating"):
        warp(torch.zeros(1, 3, 12, 16, dtype=torch.uint8), torch.zeros(1, 1, 6, 8))
    with pytest.raises(ValueError, match="batch"):
        warp(torch.zeros(2, 3, 12, 16), torch.zeros(1, 1, 6, 8))
    with pytest.raises(ValueError, match="dtype"):
        warp(torch.zeros(1, 3, 12, 16), torch.zeros(1, 1, 6, 8, dtype=torch.float64))


# ---------------------------------------------------------------------------------------------- reduced-scale input
def test_reduced_scale_rgb_matches_full(rig, textures, tmp_path):
    """JPEG DCT-reduced decodes (1/2, 1/4) and an arbitrary area resize give the full-scale output."""
    rgb, th = textures
    path = tmp_path / "rgb.jpg"
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 98])
    warp = RGBTWarp(rig.calibration(distance_m=30), distance_m=30.0)
    thermal = to_tensor(th)
    full_img, _, s = read_rgb(path, 1)
    assert s == 1
    full, valid = warp(to_tensor(full_img), thermal, return_valid=True)
    v = valid[0, 0]
    for red in (2, 4):
        img, size, s = read_rgb(path, red)
        assert s == red and size == (2400, 1800) and img.shape == (1800 // red, 2400 // red, 3)
        out = warp(to_tensor(img), thermal)
        mad = (out - full)[0, :3, v].abs().mean().item()
        assert mad < 1.5 / 255, (red, mad)
        assert torch.equal(out[0, 3], full[0, 3])
    resized = cv2.resize(full_img, (960, 720), interpolation=cv2.INTER_AREA)  # scale 0.4: not a DCT size
    out = warp(to_tensor(resized), thermal)
    assert (out - full)[0, :3, v].abs().mean().item() < 1.5 / 255


# ---------------------------------------------------------------------------------------------- validity, labels
def test_valid_mask_bounds_and_lens_fold():
    """Output pixels outside the RGB view, or beyond the thermal lens model's fold-back radius, are invalid."""
    rgb = CameraModel((200, 150), [[300, 0, 99.5], [0, 300, 74.5], [0, 0, 1]], [0, 0, 0, 0, 0])
    th = CameraModel((160, 120), [[100, 0, 79.5], [0, 100, 59.5], [0, 0, 1]], [-0.6, 0, 0, 0, 0])
    calib = RigCalibration(rgb=rgb, thermal=th, extrinsics=Extrinsics(np.eye(3), [0.0, 0.0, 0.0]))
    warp = RGBTWarp(calib)
    valid = warp.valid_mask()[0, 0].numpy()
    vv, uu = np.mgrid[0:120, 0:160].astype(np.float64)
    x, y = (uu - 79.5) / 100, (vv - 59.5) / 100
    # RGB sees |x| <= 99.5/300, |y| <= 74.5/300 (normalized); thermal model folds at r = 1/sqrt(1.8)
    expect = (np.abs(x) <= 99.5 / 300) & (np.abs(y) <= 74.5 / 300) & (np.hypot(x, y) < 1 / math.sqrt(1.8))
    assert (valid == expect).mean() > 0.995
    th_only = RigCalibration(rgb=th, thermal=th, extrinsics=Extrinsics(np.eye(3), [0.0, 0.0, 0.0]))
    v2 = RGBTWarp(th_only).valid_mask()[0, 0].numpy()
    r = np.hypot(x, y)
    assert not v2[r > 1 / math.sqrt(1.8) + 0.02].any() and v2[r < 1 / math.sqrt(1.8) - 0.02].all()


def test_warp_labels_nearest_matches_cv2(rig):
    calib = rig.calibration(distance_m=30)
    warp = RGBTWarp(calib, distance_m=30.0)
    maps = opencv_maps(calib, 30.0)
    rng = np.random.default_rng(7)
    for name, size in (("thermal", (640, 512)), ("rgb", (2400, 1800))):
        labels = rng.integers(0, 40, (size[1] // 8, size[0] // 8)).astype(np.uint8)
        labels = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
        out = warp.warp_labels(labels, name, fill=255)
        assert out.dtype == torch.int64 and out.shape == (512, 640)
        assert set(np.unique(out.numpy())) <= set(np.unique(labels)) | {255}
        ref = cv2.remap(labels, *maps[name], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        assert (out.numpy() == ref).mean() > 0.995
    half = cv2.resize(labels, (1200, 900), interpolation=cv2.INTER_NEAREST)  # labels drawn at half scale
    assert (warp.warp_labels(half, "rgb") == out).double().mean() > 0.99


def test_source_density_and_distance(rig):
    warp = RGBTWarp(rig.calibration(distance_m=30), distance_m=30.0)
    f_ratio = rig.rgb.K[0, 0] / rig.thermal.K[0, 0]
    d = warp.source_density("rgb")
    assert 0.6 * f_ratio < d <= f_ratio * 1.01
    assert warp.plane_distance_m == 30.0
    assert RGBTWarp(rig.calibration()).plane_distance_m == math.inf
    near = RGBTWarp(rig.calibration(), distance_m=2.0)
    shift = (near.sample_points("rgb") - warp.sample_points("rgb")).norm(dim=-1).mean().item()
    assert shift > 5.0  # parallax: a 2 m plane lands many RGB pixels away from a 30 m one


def test_path_pickle_and_cache(rig, tmp_path):
    path = save_calibration(rig.calibration(distance_m=30), tmp_path / "calibration.json")
    warp = RGBTWarp(path, distance_m=30.0)
    assert warp.output_size == (640, 512)
    warp(torch.rand(1, 3, 450, 600), torch.rand(1, 1, 512, 640))
    assert len(warp._grids) == 2
    blob = pickle.dumps(warp)
    assert len(blob) < 50_000  # caches are not pickled
    clone = pickle.loads(blob)
    x = torch.rand(1, 3, 450, 600), torch.rand(1, 1, 512, 640)
    torch.testing.assert_close(clone(*x), warp(*x))
