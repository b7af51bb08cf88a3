"""Pixel maps in torch for the warp: lens distortion (kornia), where a lens model is one-to-one, ``grid_sample``
coordinates, the scale of a reduced input, and a map -> grid step shared by the fixed and per-sample geometries.

Pixel convention: OpenCV's (the centre of the top-left pixel is (0, 0)). Re-exported by :mod:`rgbt.warp`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from kornia.geometry.calibration import distort_points as kornia_distort_points
from kornia.geometry.camera import distort_points_kannala_brandt

from rgbt.calibration import CameraModel
from rgbt.errors import CalibrationError, WarpInputError
from rgbt.planes import Plane

__all__ = ["distort_pixels", "pixels_to_grid", "input_scale"]

_KORNIA_DIST_LENGTHS = (4, 5, 8, 12, 14)


def distort_pixels(points: torch.Tensor, camera: CameraModel) -> torch.Tensor:
    """Undistorted pixels -> distorted pixels of ``camera`` (same camera matrix), like ``CameraModel.distort_points``.

    Args:
        points: ``(*, N, 2)`` undistorted pixel coordinates (OpenCV convention).
        camera: the camera; ``pinhole-*`` models go through kornia's Brown-Conrady ``distort_points``
            (OpenCV's coefficient order k1, k2, p1, p2, k3, k4, k5, k6, ...), ``fisheye`` through kornia's
            Kannala-Brandt model (OpenCV's ``cv2.fisheye``: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)).

    Returns:
        ``(*, N, 2)`` distorted pixels, same dtype and device as ``points``.

    Raises:
        CalibrationError: the camera has more than 14 distortion coefficients.
    """
    if points.shape[-1] != 2:
        raise ValueError(f"points must have shape (*, N, 2), got {tuple(points.shape)}")
    K = torch.as_tensor(camera.K, dtype=points.dtype, device=points.device)
    d = np.asarray(camera.dist_coeffs, dtype=np.float64)
    if camera.model == "fisheye":
        xy = (points - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]])
        params = torch.as_tensor([camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2], *d[:4]],
                                 dtype=points.dtype, device=points.device)
        return distort_points_kannala_brandt(xy, params)
    n = next((k for k in _KORNIA_DIST_LENGTHS if k >= d.size), None)
    if n is None:
        raise CalibrationError(f"{camera.model}: {d.size} distortion coefficients; at most 14 are supported")
    dist = torch.as_tensor(np.pad(d, (0, n - d.size)), dtype=points.dtype, device=points.device)
    return kornia_distort_points(points, K, dist)


def pixels_to_grid(uv: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Pixel coordinates (OpenCV convention) -> ``grid_sample`` coordinates for ``align_corners=True``.

    Args:
        uv: ``(*, 2)`` pixels (u, v) in an image of ``size = (width, height)``.

    Returns:
        ``(*, 2)`` in [-1, 1] where pixel centres 0 and ``width - 1`` map to -1 and +1.
    """
    w, h = size
    scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device)
    return uv * scale - 1.0


def _integer_reduction(input_size: tuple[int, int], full_size: tuple[int, int]) -> int | None:
    """The integer ``s >= 1`` with ``input = ceil(full / s)`` or ``floor(full / s)`` on both axes, else None."""
    (w, h), (W, H) = input_size, full_size
    if not (1 <= w <= W and 1 <= h <= H):
        return None
    for s in range(max(1, W // (w + 1)), W // max(w - 1, 1) + 2):
        if w in (W // s, -(-W // s)) and h in (H // s, -(-H // s)):
            return s
    return None


def _ceil_reduction(input_size: tuple[int, int], full_size: tuple[int, int]) -> int | None:
    """The integer ``s >= 1`` with ``input = ceil(full / s)`` on both axes, else None; of several (tiny images),
    the smallest, which is the one nearest the size ratio (``w / W >= 1 / s`` for each). Sizes are positive."""
    (w, h), (W, H) = input_size, full_size
    s = max(-(-W // w), -(-H // h))  # ceil(W / s) <= w  <=>  s >= W / w
    return s if (-(-W // s), -(-H // s)) == (w, h) else None


def input_scale(input_size: tuple[int, int], full_size: tuple[int, int],
                scale: float | tuple[float, float] | None = None, *,
                reduced_only: bool = False) -> tuple[float, float]:
    """Scale (sx, sy) of an input image relative to the calibrated full-resolution image.

    ``scale`` given explicitly wins. Otherwise a size equal to ``ceil(full / s)`` for an integer ``s``
    (what JPEG DCT scaling produces) gives exactly ``1 / s``, and any other size its plain ratio.

    ``reduced_only=True`` (the thermal camera's inputs, whose pixels are measurements, not a photo to
    resample) accepts only the calibrated size or an exact integer reduction of it: ``ceil`` or ``floor`` of
    ``full / s`` on both axes for ``s = 2, 3, 4, ...``; the scale is then the same as without the flag. An
    enlarged or arbitrarily resampled image (a 30000x24000 file for a 640x512 calibration) is refused.

    Raises:
        WarpInputError: the aspect ratio differs from the calibrated image's (a rotated or cropped input), with
            ``reduced_only`` the size is not the calibrated one nor an exact reduction of it, or either size has
            no pixels on an axis (without an explicit ``scale``). It is a ``ValueError``.
    """
    w, h = input_size
    W, H = full_size
    if scale is not None:
        sx, sy = (scale, scale) if isinstance(scale, (int, float)) else scale
        return float(sx), float(sy)
    if w < 1 or h < 1:
        raise WarpInputError(f"input image is {w}x{h}: an image needs at least one pixel on each axis")
    if W < 1 or H < 1:
        raise WarpInputError(f"the calibrated image is {W}x{H}: it needs at least one pixel on each axis")
    if (w, h) == (W, H):
        return 1.0, 1.0
    s = _ceil_reduction((w, h), (W, H))
    if s is not None:
        return 1.0 / s, 1.0 / s
    sx, sy = w / W, h / H
    if abs(sx / sy - 1.0) > 0.01:
        raise WarpInputError(f"input image is {w}x{h} but the calibration is for {W}x{H}: the aspect ratio "
                         "differs (rotated, cropped or the wrong camera?)")
    if reduced_only and _integer_reduction((w, h), (W, H)) is None:
        examples = ", ".join(f"1/{k}: {-(-W // k)}x{-(-H // k)}" for k in (2, 4, 8))
        raise WarpInputError(f"input image is {w}x{h} but the calibration is for {W}x{H}: neither that size nor "
                             f"an exact reduction of it ({examples}, ...); an enlarged or resampled image cannot "
                             "be registered")
    return sx, sy


def radial_limit(camera: CameraModel, r_needed: float) -> float:
    """Largest undistorted normalized radius up to which the lens model is one-to-one (radially).

    Beyond the first turning point of r -> r_distorted the polynomial folds back and maps far-away
    rays into the image; those output pixels are not seen by the camera.
    """
    d = np.asarray(camera.dist_coeffs, dtype=np.float64)
    r_top = max(r_needed * 1.05, 1e-3)
    if camera.model == "fisheye":
        theta = np.linspace(0.0, min(math.atan(r_top), math.pi / 2 - 1e-9), 20001)
        t2 = theta * theta
        g = theta * (1 + d[0] * t2 + d[1] * t2**2 + d[2] * t2**3 + d[3] * t2**4)
        bad = np.nonzero(np.diff(g) <= 0)[0]
        return math.tan(theta[bad[0]]) if bad.size else math.inf
    k = np.zeros(8)
    k[: min(8, d.size)] = d[:8]
    r = np.linspace(0.0, r_top, 20001)
    r2 = r * r
    num = 1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3
    den = 1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3
    g = r * num / np.where(den > 0, den, np.nan)
    bad = np.nonzero(~(np.diff(g) > 0) | ~(den[1:] > 0))[0]
    return float(r[bad[0]]) if bad.size else math.inf


def grid_from_map(pts: torch.Tensor, ok: torch.Tensor, input_size: tuple[int, int], scale: tuple[float, float],
                   device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """A full-resolution pixel map (Ht, Wt, 2) -> ``grid_sample`` grid (1, Ht, Wt, 2) for an input of
    ``input_size`` at ``scale``, and the output pixels the input covers (Ht, Wt)."""
    sx, sy = scale
    s = torch.tensor([sx, sy], dtype=pts.dtype)
    uv_in = (pts + 0.5) * s - 0.5
    w, h = input_size
    eps = 1e-6
    inside = ((uv_in[..., 0] >= -eps) & (uv_in[..., 0] <= w - 1 + eps)
              & (uv_in[..., 1] >= -eps) & (uv_in[..., 1] <= h - 1 + eps))
    grid = pixels_to_grid(uv_in, (w, h))
    return grid[None].to(device=device, dtype=dtype), (ok & inside).to(device)


def grid_from_map_fast(pts: torch.Tensor, ok: torch.Tensor, input_size: tuple[int, int], scale: tuple[float, float],
                       device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """``grid_from_map`` in one fused multiply-add (``grid = pts * a + b``) for per-sample maps, whose grid is
    built for every sample: the same grid to rounding, and the same inside test (1e-6 input pixels)."""
    sx, sy = scale
    w, h = input_size
    gx, gy = 2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)
    a = torch.tensor([sx * gx, sy * gy], dtype=pts.dtype)
    b = torch.tensor([(0.5 * sx - 0.5) * gx - 1.0, (0.5 * sy - 0.5) * gy - 1.0], dtype=pts.dtype)
    grid = torch.addcmul(b, pts, a)
    gu, gv = grid[..., 0], grid[..., 1]
    # input pixel -1e-6 .. (w - 1) + 1e-6 in grid units; a 1-pixel-wide axis (grid -1 at its only centre) ends there
    lu, lv = 1.0 + 1e-6 * gx, 1.0 + 1e-6 * gy
    hu = lu if w > 1 else -1.0 + 1e-6 * gx
    hv = lv if h > 1 else -1.0 + 1e-6 * gy
    inside = (gu >= -lu) & (gu <= hu) & (gv >= -lv) & (gv <= hv)
    return grid[None].to(device=device, dtype=dtype), (ok & inside).to(device)


def per_item(x: Any, n: int, what: str) -> list[Any]:
    """One value, or a sequence of ``n`` (one per batch element), as a list."""
    if isinstance(x, (list, tuple)) and not (what == "plane" and len(x) == 2 and not isinstance(x[0], Plane)):
        if len(x) != n:
            raise ValueError(f"{len(x)} {what}s for a batch of {n}")
        return list(x)
    if what == "depth" and getattr(x, "ndim", 0) == 3:
        if x.shape[0] != n:
            raise ValueError(f"{x.shape[0]} depth images for a batch of {n}")
        return [x[i] for i in range(n)]
    return [x]
