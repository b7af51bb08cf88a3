"""Exact cases of rgbt.pixels the property tests leave out (error paths, 12/14-coefficient lenses, the rational
model's denominator): written to kill mutants scripts/mutation_check.py plants in rgbt/pixels.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rgbt.calibration import CameraModel
from rgbt.errors import CalibrationError, WarpInputError
from rgbt.pixels import _integer_reduction, distort_pixels, input_scale, pixels_to_grid, radial_limit

K = np.array([[500.0, 0, 319.5], [0, 510.0, 255.5], [0, 0, 1]])


@pytest.mark.parametrize("d", [[0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.002, 0.003, 0.001],
                               [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.002, 0.003, 0.001,
                                0.0, 0.0]])
def test_distort_pixels_thin_prism_matches_opencv(d):
    cam = CameraModel((640, 512), K, np.asarray(d), model="pinhole-rational")
    und = np.array([[10.0, 20.0], [319.5, 255.5], [600.0, 480.0], [100.0, 400.0]])
    got = distort_pixels(torch.as_tensor(und), cam).numpy()
    np.testing.assert_allclose(got, cam.distort_points(und), rtol=0, atol=1e-6)
    f32 = distort_pixels(torch.as_tensor(und, dtype=torch.float32), cam)
    assert f32.dtype == torch.float32 and f32.shape == (4, 2)


def test_distort_pixels_refusals():
    cam = CameraModel((640, 512), K, np.zeros(5))
    with pytest.raises(ValueError, match=r"\(\*, N, 2\)"):
        distort_pixels(torch.zeros(4, 3), cam)
    big = CameraModel((640, 512), K, np.full(15, 1e-3), model="pinhole-rational")
    with pytest.raises(CalibrationError, match="15 distortion coefficients; at most 14"):
        distort_pixels(torch.zeros(4, 2), big)
    # a batch (*, N, 2) keeps its shape
    assert distort_pixels(torch.zeros(3, 4, 2, dtype=torch.float64), cam).shape == (3, 4, 2)


def test_radial_limit_rational_denominator():
    # den = 1 + k4 r^2 reaches 0 at r = sqrt(-1 / k4) = 2 before the numerator turns: the limit is there
    # (k1 = 0.1 so that den = 1 + 0.25 r^2, the sign error, would give a map that never turns)
    cam = CameraModel((640, 512), K, np.array([0.1, 0, 0, 0, 0, -0.25, 0, 0]), model="pinhole-rational")
    assert radial_limit(cam, 3.0) == pytest.approx(2.0, abs=3.0 * 1.05 / 20000 * 2)
    assert radial_limit(cam, 1.0) == math.inf
    # the search reaches 5 % past the radius needed (a limit 2 % beyond it is found), and at least 1e-3
    assert radial_limit(cam, 2.0 / 1.02) == pytest.approx(2.0, abs=1e-3)
    tiny = CameraModel((640, 512), K, np.array([-1 / (3 * 0.0015**2), 0, 0, 0, 0]))  # turns at r = 1.5e-3
    assert radial_limit(tiny, 0.0) == math.inf and radial_limit(tiny, 0.00145) == pytest.approx(0.0015, rel=1e-3)
    # k5 and k6 on their own: den = 1 + k5 r^4 -> 0 at r = (-1 / k5)^(1/4); 1 + k6 r^6 likewise
    cam5 = CameraModel((640, 512), K, np.array([0, 0, 0, 0, 0, 0, -1 / 16, 0]), model="pinhole-rational")
    assert radial_limit(cam5, 3.0) == pytest.approx(2.0, abs=3e-4)
    cam6 = CameraModel((640, 512), K, np.array([0, 0, 0, 0, 0, 0, 0, -1 / 64]), model="pinhole-rational")
    assert radial_limit(cam6, 3.0) == pytest.approx(2.0, abs=3e-4)
    # k2 and k3 of the numerator: r (1 + k2 r^4) turns at r = (-1 / (5 k2))^(1/4)
    cam2 = CameraModel((640, 512), K, np.array([0, -0.0125, 0, 0, 0]))
    assert radial_limit(cam2, 3.0) == pytest.approx(2.0, abs=3e-4)
    cam3 = CameraModel((640, 512), K, np.array([0, 0, 0, 0, -1 / 448]))  # r (1 + k3 r^6): (-1 / (7 k3))^(1/6)
    assert radial_limit(cam3, 3.0) == pytest.approx(2.0, abs=3e-4)
    # the fisheye's k2..k4: theta (1 + k2 theta^4) turns at (-1 / (5 k2))^(1/4) = 1 rad
    fe = CameraModel((640, 512), K, np.array([0, -0.2, 0, 0]), model="fisheye")
    assert radial_limit(fe, math.tan(1.3)) == pytest.approx(math.tan(1.0), rel=1e-3)
    fe3 = CameraModel((640, 512), K, np.array([0, 0, -1 / 7, 0]), model="fisheye")
    assert radial_limit(fe3, math.tan(1.3)) == pytest.approx(math.tan(1.0), rel=1e-3)
    fe4 = CameraModel((640, 512), K, np.array([0, 0, 0, -1 / 9]), model="fisheye")
    assert radial_limit(fe4, math.tan(1.3)) == pytest.approx(math.tan(1.0), rel=1e-3)
    # a tiny needed radius still searches up to 1e-3
    assert radial_limit(CameraModel((640, 512), K, np.zeros(5)), 0.0) == math.inf


def test_pixels_to_grid_one_pixel_wide():
    # a 1-pixel-wide image: its one pixel centre is -1 (no division by zero)
    g = pixels_to_grid(torch.tensor([[0.0, 0.0], [0.0, 3.0]], dtype=torch.float64), (1, 4))
    np.testing.assert_allclose(g.numpy(), [[-1.0, -1.0], [-1.0, 1.0]])
    g = pixels_to_grid(torch.tensor([[2.0, 0.0]], dtype=torch.float64), (3, 1))
    np.testing.assert_allclose(g.numpy(), [[1.0, -1.0]])


def test_input_scale_refusals_and_exact_cases():
    assert input_scale((640, 512), (640, 512)) == (1.0, 1.0)
    assert input_scale((320, 256), (640, 512)) == (0.5, 0.5)
    assert input_scale((214, 171), (641, 512), reduced_only=True) == (1 / 3, 1 / 3)  # ceil(641 / 3) = 214
    sx, sy = input_scale((1, 1), (640, 512))
    assert (sx, sy) == (1 / 640, 1 / 512) or (sx, sy) == (1 / 640, 1 / 640)
    with pytest.raises(WarpInputError, match="aspect ratio"):
        input_scale((512, 640), (640, 512))
    with pytest.raises(WarpInputError, match="aspect ratio"):
        input_scale((640, 520), (640, 512))  # 1.5 % taller: refused (the bound is 1 %)
    assert input_scale((640, 516), (640, 512)) == (1.0, 516 / 512)  # 0.8 %: its plain ratio
    with pytest.raises(WarpInputError, match=r"neither that size nor an exact reduction of it \(1/2: 320x256, "
                                             r"1/4: 160x128, 1/8: 80x64, \.\.\.\)"):
        input_scale((300, 240), (640, 512), reduced_only=True)
    assert input_scale((300, 240), (640, 512)) == (300 / 640, 240 / 512)
    assert input_scale((646, 516), (640, 512)) == (646 / 640, 516 / 512)  # enlarged: its ratio, within 1 %
    with pytest.raises(WarpInputError):
        input_scale((1280, 1024), (640, 512), reduced_only=True)  # enlarged
    assert input_scale((5, 5), (640, 512), 2) == (2.0, 2.0) and isinstance(input_scale((5, 5), (640, 512), 2)[0],
                                                                          float)
    assert input_scale((0, 0), (640, 512), 0.5) == (0.5, 0.5)
    assert _integer_reduction((0, 5), (640, 512)) is None and _integer_reduction((0, 1), (640, 512)) is None
    assert _integer_reduction((1, 0), (640, 512)) is None and _integer_reduction((5, 513), (640, 512)) is None
    assert _integer_reduction((641, 512), (640, 512)) is None
    assert _integer_reduction((640, 513), (640, 512)) is None
    assert _integer_reduction((640, 512), (640, 512)) == 1
    assert _integer_reduction((1, 1), (640, 512)) == 321  # the first s with 640 // s = 512 // s = 1
    assert _integer_reduction((213, 170), (641, 512)) == 3  # floor on both axes


def test_input_scale_of_tiny_reductions_and_empty_images():
    # ceil(10 / 3) = 4 on both axes: 1/3 exactly (``round(10 / 4) = 2`` used to miss it and give the ratio 0.4)
    assert input_scale((4, 4), (10, 10)) == (1 / 3, 1 / 3)
    assert input_scale((4, 3), (10, 9), reduced_only=True) == (1 / 3, 1 / 3)
    # ceil(12 / s) = 2 for s = 6..11: the s nearest the size ratio (6), not the first search hit
    assert input_scale((2, 2), (12, 12)) == (1 / 6, 1 / 6)
    assert input_scale((3, 3), (9, 9)) == (1 / 3, 1 / 3) and input_scale((5, 5), (9, 9)) == (0.5, 0.5)
    for bad in ((0, 0), (0, 5), (5, 0), (-1, 4)):
        with pytest.raises(WarpInputError, match=rf"input image is {bad[0]}x{bad[1]}: an image needs at least one"):
            input_scale(bad, (640, 512))
    for full in ((0, 512), (640, 0)):
        with pytest.raises(WarpInputError, match=rf"the calibrated image is {full[0]}x{full[1]}: it needs"):
            input_scale((5, 5), full)
    assert input_scale((1, 1), (1, 1)) == (1.0, 1.0) and input_scale((1, 1), (2, 1)) == (0.5, 0.5)
    assert issubclass(WarpInputError, ValueError)


def test_ceil_reduction_is_an_exact_factor():
    # exhaustive on small sizes: an s with ceil(W / s) = w and ceil(H / s) = h whenever one exists (the one nearest
    # the size ratio), else None
    from rgbt.pixels import _ceil_reduction

    for W, H in ((7, 5), (10, 10), (12, 9), (31, 17), (1, 1), (1, 6)):
        for w in range(1, W + 2):
            for h in range(1, H + 2):
                ok = [s for s in range(1, 2 * (W + H)) if (w, h) == (-(-W // s), -(-H // s))]
                got = _ceil_reduction((w, h), (W, H))
                if not ok:
                    assert got is None, (w, h, W, H)
                    continue
                assert got in ok or got >= max(W, H) and (w, h) == (1, 1), (w, h, W, H, got)
                ratio = 2 / (w / W + h / H)
                assert abs(got - ratio) <= min(abs(k - ratio) for k in ok) + 0.5, (w, h, W, H, got)


def test_integer_reduction_is_the_first_exact_factor():
    # exhaustive on small sizes: the smallest s >= 1 with w in {floor, ceil}(W / s) and h likewise, else None
    for W, H in ((7, 5), (12, 9), (31, 17)):
        for w in range(0, W + 2):
            for h in range(0, H + 2):
                ok = [s for s in range(1, W + 2) if w in (W // s, -(-W // s)) and h in (H // s, -(-H // s))]
                want = ok[0] if ok and 1 <= w <= W and 1 <= h <= H else None
                assert _integer_reduction((w, h), (W, H)) == want, (w, h, W, H)


def test_inside_tolerance_is_a_millionth_of_a_pixel():
    # both grids count an input pixel up to 1e-6 px past the first / last pixel centre as inside, not 2e-6
    from rgbt.pixels import grid_from_map, grid_from_map_fast

    pts = torch.tensor([[[-0.5e-6, 0.0], [-1.5e-6, 0.0], [9.0 + 0.5e-6, 4.0], [9.0 + 1.5e-6, 4.0], [0.0, -1.5e-6],
                         [0.0, 4.0 + 1.5e-6]]], dtype=torch.float64)
    ok = torch.ones(pts.shape[:2], dtype=torch.bool)
    for fn in (grid_from_map, grid_from_map_fast):
        _, inside = fn(pts, ok, (10, 5), (1.0, 1.0), torch.device("cpu"), torch.float64)
        assert inside.tolist() == [[True, False, True, False, False, False]], fn.__name__


def test_fused_grid_of_a_one_pixel_wide_input():
    # a 1-pixel-wide (or -high) input: both grids count only its one pixel centre (+- 1e-6 px) as inside on that
    # axis (the fused test used to count up to 1 px past it: its grid unit there is 2 / max(w - 1, 1) = 2)
    from rgbt.pixels import grid_from_map, grid_from_map_fast

    pts = torch.tensor([[[0.0, 0.0], [0.0, 2.0], [0.3, 4.0], [0.5e-6, 1.0], [1.5e-6, 1.0], [-0.5e-6, 1.0],
                         [-1.5e-6, 1.0], [1.0, 1.0], [1.0 + 0.5e-6, 1.0]]], dtype=torch.float64)
    ok = torch.ones(pts.shape[:2], dtype=torch.bool)
    want = [[True, True, False, True, False, True, False, False, False]]
    for size in ((1, 5), (5, 1)):
        p = pts if size == (1, 5) else pts.flip(-1)
        g1, in1 = grid_from_map(p, ok, size, (1.0, 1.0), torch.device("cpu"), torch.float64)
        g2, in2 = grid_from_map_fast(p, ok, size, (1.0, 1.0), torch.device("cpu"), torch.float64)
        np.testing.assert_allclose(g2.numpy(), g1.numpy(), atol=1e-12)
        assert in1.tolist() == want and in2.tolist() == want, size
        # a 1/2 reduction of a 2-pixel-wide image: full-res u = 0.5 is the reduced pixel's centre
        q = p * 2 + 0.5
        _, in3 = grid_from_map(q, ok, size, (0.5, 0.5), torch.device("cpu"), torch.float64)
        _, in4 = grid_from_map_fast(q, ok, size, (0.5, 0.5), torch.device("cpu"), torch.float64)
        assert in3.tolist() == in4.tolist() == want, size
    # 2 pixels wide: both pixel centres (0 and 1) are inside, 1 + 2e-6 is not
    two = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [1.0 + 2e-6, 1.0]]], dtype=torch.float64)
    for size, q in (((2, 2), two), ((2, 2), two.flip(-1))):
        _, in5 = grid_from_map_fast(q, torch.ones(1, 3, dtype=torch.bool), size, (1.0, 1.0), torch.device("cpu"),
                                    torch.float64)
        assert in5.tolist() == [[True, True, False]]
