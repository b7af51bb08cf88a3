"""Property-based tests (hypothesis) of rgbt.pixels: pixel <-> grid_sample coordinates, reduced-scale inputs,
the fused grid, lens distortion against OpenCV and the lens models' one-to-one radius.

Each property names, in a comment, the planted bug it catches (checked with scripts/mutation_check.py).
Settings: the ``rgbt`` hypothesis profile of tests/conftest.py (derandomized, no deadline).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from hypothesis import example, given
from hypothesis import strategies as st
from kornia.geometry.conversions import denormalize_pixel_coordinates, normalize_pixel_coordinates

from rgbt.calibration import CameraModel
from rgbt.errors import WarpInputError
from rgbt.pixels import (
    _integer_reduction,
    distort_pixels,
    grid_from_map,
    grid_from_map_fast,
    input_scale,
    pixels_to_grid,
    radial_limit,
)


def _close(a, b, rtol=0.0, atol=1e-12):
    """numpy's assert_allclose on tensors (torch.testing.assert_close costs 0.15 s a call here)."""
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=rtol, atol=atol)


sizes = st.tuples(st.integers(2, 4000), st.integers(2, 4000))


def _uv(size: tuple[int, int], fr: np.ndarray) -> torch.Tensor:
    w, h = size
    return torch.as_tensor(fr * np.array([w - 1, h - 1]), dtype=torch.float64)


@given(sizes, st.lists(st.tuples(st.floats(-0.5, 1.5), st.floats(-0.5, 1.5)), min_size=1, max_size=20))
def test_pixels_to_grid_is_kornias_align_corners_convention(size, fr):
    # Catches: the half-pixel error (``(uv + 0.5) * 2 / w - 1``, the align_corners=False convention), a scale of
    # 2 / w, or width and height swapped; kornia's normalize/denormalize_pixel_coordinates are the reference.
    uv = _uv(size, np.asarray(fr))
    g = pixels_to_grid(uv, size)
    w, h = size
    ref = normalize_pixel_coordinates(uv, h, w)
    _close(g, ref, rtol=0, atol=1e-12)
    _close(denormalize_pixel_coordinates(g, h, w), uv, rtol=0, atol=1e-9)  # round trip
    # centres of the first and last pixel are the grid's -1 and +1
    ends = pixels_to_grid(torch.tensor([[0.0, 0.0], [w - 1.0, h - 1.0]], dtype=torch.float64), size)
    _close(ends, torch.tensor([[-1.0, -1.0], [1.0, 1.0]], dtype=torch.float64))


@given(st.integers(2, 40), st.integers(2, 40), st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=1,
                                                       max_size=10))
def test_grid_sample_reads_the_pixel_it_was_given(w, h, fr):
    # Catches the same conventions end to end: ``grid_sample(align_corners=True)`` of a ramp image (value = u,
    # and = v) at ``pixels_to_grid(uv)`` reads back uv (any half-pixel or scale error shows as an offset).
    uu, vv = torch.meshgrid(torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64), indexing="xy")
    img = torch.stack([uu, vv])[None]  # (1, 2, h, w)
    uv = _uv((w, h), np.asarray(fr))
    out = F.grid_sample(img, pixels_to_grid(uv, (w, h))[None, None], mode="bilinear", align_corners=True)
    _close(out[0, :, 0].T, uv, rtol=0, atol=1e-9)


@given(st.integers(1, 6), st.integers(3, 12), st.integers(3, 12),
       st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=1, max_size=10), st.booleans())
def test_reduced_input_reads_the_full_resolution_pixel(s, wr, hr, fr, fast):
    # A 1/s input made by averaging s x s blocks (what a DCT-reduced JPEG decode approximates) of a linear ramp
    # holds at reduced pixel j the ramp's value at full-res s j + (s - 1) / 2. Sampled through grid_from_map
    # (and the fused grid_from_map_fast) at full-res pixel u, it reads back u exactly. Catches: ``(pts - 0.5)``,
    # ``- 0.5`` -> ``+ 0.5``, ``* s`` -> ``/ s`` in the reduced-scale mapping, the same in the fused a, b.
    W, H = wr * s, hr * s
    uu, vv = torch.meshgrid(torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy")
    full = torch.stack([uu, vv])[None]
    small = F.avg_pool2d(full, s)  # (1, 2, hr, wr)
    # full-res points whose reduced position lies inside the reduced image's pixel centres
    lo, hi = (s - 1) / 2, np.array([W, H]) - 1 - (s - 1) / 2
    pts = torch.as_tensor(lo + np.asarray(fr) * (hi - lo), dtype=torch.float64)
    fn = grid_from_map_fast if fast else grid_from_map
    grid, inside = fn(pts[None], torch.ones(1, len(pts), dtype=torch.bool), (wr, hr), (1 / s, 1 / s),
                      torch.device("cpu"), torch.float64)
    assert bool(inside.all())
    out = F.grid_sample(small, grid, mode="bilinear", align_corners=True)
    _close(out[0, :, 0].T, pts, rtol=0, atol=1e-9)


@given(st.integers(1, 300), st.integers(1, 300), st.floats(0.05, 1.0), st.floats(0.05, 1.0),
       st.lists(st.tuples(st.floats(-0.05, 1.05), st.floats(-0.05, 1.05)), min_size=1, max_size=30))
@example(1, 5, 1.0, 1.0, [(0.5, 0.5), (0.9, 0.5), (1.0, 0.5)])
def test_fused_grid_matches_grid_from_map(w, h, sx, sy, fr):
    # Catches a wrong fused coefficient (a, b) or inside bound in grid_from_map_fast, or a wrong inside test
    # in grid_from_map: the two agree to rounding, and the inside mask is what the input pixels say. Sizes from 1 px:
    # a 1-pixel-wide input has only its one pixel centre inside on that axis.
    W, H = w / sx, h / sy
    pts = torch.as_tensor(np.asarray(fr) * np.array([W, H]) - 0.5, dtype=torch.float64)[None]
    ok = torch.ones(pts.shape[:2], dtype=torch.bool)
    g1, in1 = grid_from_map(pts, ok, (w, h), (sx, sy), torch.device("cpu"), torch.float64)
    g2, in2 = grid_from_map_fast(pts, ok, (w, h), (sx, sy), torch.device("cpu"), torch.float64)
    _close(g1, g2, rtol=0, atol=1e-12)
    uv_in = (pts + 0.5) * torch.tensor([sx, sy], dtype=torch.float64) - 0.5
    margin = torch.minimum(torch.minimum(uv_in[..., 0], w - 1 - uv_in[..., 0]),
                           torch.minimum(uv_in[..., 1], h - 1 - uv_in[..., 1]))
    clear = margin.abs() > 1e-5  # away from the border, where the two rounding-level inside tests may differ
    assert torch.equal(in1[clear], (margin >= 0)[clear])
    assert torch.equal(in2[clear], (margin >= 0)[clear])
    assert not bool(in1[~ok].any())


# Full sizes from 8 px (``round(W / w)`` used to pick the wrong s below about 200 px: W = 10, 1/3 -> w = 4, round(2.5)
# = 2, and the tiny image got its plain ratio 0.4 instead of 1/3; found by this property).
@given(st.integers(8, 40) | st.integers(8, 9000), st.floats(0.5, 2.0), st.integers(1, 8), st.booleans())
@example(10, 1.0, 3, True)
def test_integer_reductions_are_exact(W, aspect, s, ceil):
    # Catches ``round`` -> floor, ``math.ceil`` -> floor, ``1.0 / s`` -> ``s`` or a wrong aspect tolerance in
    # input_scale, and a wrong search range in _integer_reduction: every ceil or floor of full / s is accepted
    # with reduced_only and found as s (or an s giving the same size). Half the full widths are tiny (8..40 px).
    H = max(8, round(W * aspect))
    w, h = (-(-W // s), -(-H // s)) if ceil else (W // s, H // s)
    if min(w, h) < 1 or abs((w / W) / (h / H) - 1) > 0.01:
        return  # not a valid reduction of this aspect (tiny images)
    sx, sy = input_scale((w, h), (W, H), reduced_only=True)
    same = (sx == sy and (w, h) == (-(-W // round(1 / sx)), -(-H // round(1 / sx)))
            and 1 / round(1 / sx) == sx)  # 1/k for a k giving the same ceil size (tiny images: several do)
    if ceil or (w, h) == (-(-W // s), -(-H // s)):
        assert (sx, sy) == (1 / s, 1 / s) or same or (w, h) == (W, H) and (sx, sy) == (1.0, 1.0)
    else:
        assert (sx, sy) == (w / W, h / H) or (sx, sy) == (1 / s, 1 / s) or same
    k = _integer_reduction((w, h), (W, H))
    assert k is not None and w in (W // k, -(-W // k)) and h in (H // k, -(-H // k))
    assert input_scale((w, h), (W, H), 0.25) == (0.25, 0.25)  # an explicit scale wins
    assert input_scale((w, h), (W, H), (0.5, 0.25)) == (0.5, 0.25)


@given(st.integers(100, 4000), st.integers(2, 7), st.integers(1, 9))
def test_resampled_sizes_are_refused_for_thermal(W, s, extra):
    # Catches an _integer_reduction that accepts any size (``return s`` outside the loop, ``w in`` -> ``not in``):
    # a size between two reductions, same aspect, is no reduction and is refused with reduced_only.
    H = W
    w = W // s - extra - 1 if W // s - extra - 1 > W // (s + 1) + 1 else None
    if w is None or w < 2:
        return
    assert _integer_reduction((w, w), (W, H)) is None
    try:
        input_scale((w, w), (W, H), reduced_only=True)
        raise AssertionError("a resampled size was accepted")
    except WarpInputError:
        pass
    assert input_scale((w, w), (W, H)) == (w / W, w / H)  # without the flag: its plain ratio


def _camera(model: str, d: list[float]) -> CameraModel:
    K = np.array([[500.0, 0, 319.5], [0, 510.0, 255.5], [0, 0, 1]])
    return CameraModel((640, 512), K, np.asarray(d), model=model)


coef = st.floats(-0.3, 0.3)


@given(st.sampled_from(["pinhole-radtan", "pinhole-rational", "fisheye"]), st.lists(coef, min_size=8, max_size=8),
       st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=1, max_size=10))
def test_distort_pixels_matches_opencv(model, d, xy):
    # Catches a wrong coefficient order or padding, principal point or focal mix-up in the fisheye branch
    # (``(points - c) / f``), or the wrong kornia model: OpenCV's projectPoints (via CameraModel) is the reference.
    n = {"pinhole-radtan": 5, "pinhole-rational": 8, "fisheye": 4}[model]
    d = [v * 0.1 for v in d[:n]] if model != "fisheye" else [v * 0.1 for v in d[:4]]
    cam = _camera(model, d)
    K = cam.K
    und = np.asarray(xy) * [K[0, 0], K[1, 1]] + K[:2, 2]
    ref = cam.distort_points(und)
    got = distort_pixels(torch.as_tensor(und, dtype=torch.float64), cam).numpy()
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


@given(st.floats(-0.6, -0.05), st.booleans())
def test_radial_limit_is_the_first_turning_point(k1, fisheye):
    # With only k1 < 0, r (1 + k1 r^2) turns at r* = sqrt(-1 / (3 k1)) (fisheye: theta* likewise, limit tan
    # theta*). Catches a sign or power error in the polynomial, ``diff <= 0`` -> ``< 0`` kept but the wrong
    # index, tan dropped, or a wrong search range (limit inf although r* is inside it).
    k1 = min(k1, -0.25) if fisheye else k1  # fisheye: keep theta* = sqrt(-1 / (3 k1)) below 1.2 rad
    cam = _camera("fisheye", [k1, 0, 0, 0]) if fisheye else _camera("pinhole-radtan", [k1, 0, 0, 0, 0])
    r_star = math.sqrt(-1 / (3 * k1))
    expect = math.tan(r_star) if fisheye else r_star
    need = expect * 1.5 if not fisheye else math.tan(min(r_star * 1.3, 1.5))
    got = radial_limit(cam, need)
    step = (need * 1.05) / 20000 if not fisheye else math.atan(need * 1.05) / 20000
    tol = step * (1 + expect**2) * 2 + 1e-9 if fisheye else step * 2
    assert abs(got - expect) <= tol, (got, expect)
    # a radius well inside the limit: no turning point in range
    assert radial_limit(cam, expect * 0.5) == math.inf
    assert radial_limit(_camera("pinhole-radtan", [abs(k1), 0, 0, 0, 0]), 5.0) == math.inf  # k1 > 0: never turns
