"""Per-pixel depth: the RGB point that every output pixel (undistorted thermal) sees, with occlusions.

Used by ``RGBTWarp(..., depth=...)``; pure torch, float64.

Depth registered to the RGB camera (RealSense aligned depth, ZED left depth): forward-project, z-buffer,
back-project, check.

1. Every RGB depth pixel becomes a 3-D point ``X = z · ray`` (the ray through its *distorted* pixel, from the
   calibration's lens model: kornia's ``depth_to_3d_v2`` assumes a pinhole and would misplace points on a
   distorted lens, so the rays come from ``CameraModel.undistort_points`` and the product is the same one).
2. The points go into the thermal frame (``X_t = R X + t``) and onto the output grid; each one is splatted
   onto the four output pixels around it with a z-buffer (``scatter_reduce(amin)``): the nearest surface
   wins, so RGB points that the thermal camera cannot see (hidden behind a nearer surface) drop out.
3. Each output pixel's thermal-frame depth is refined along its own ray (a fixed-point step against the
   depth image, bilinear within a surface), then its point is carried back into the RGB camera: that pixel
   of the RGB image is what the output pixel samples.
4. Check: the depth image at that RGB pixel must agree with the point's own RGB depth (``tolerance``,
   relative). Where it does not, the RGB camera sees something nearer there (the thermal camera looks
   behind an edge the RGB camera cannot), or the splat crossed an edge: not valid. Pixels that received no
   splat (no depth, or nothing the RGB camera saw) are not valid either.

Forward splatting once, instead of iterating a per-pixel search along every epipolar line, costs one pass
over the depth image and handles occlusion by construction (the z-buffer); the back-projection in step 3
makes the geometry exact to the depth image's precision (no one-pixel splat quantisation is left).

Depth registered to the thermal camera (a depth sensor calibrated to the thermal core): each output pixel's
depth is read where it lies in the thermal (distorted) image, its point is carried into the RGB camera, and
a z-buffer in the RGB image frame removes the points the RGB camera does not see (a nearer point lands on
the same RGB cell).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rgbt.io.depth import depth_to_metres, read_depth

__all__ = ["depth_tensor", "sample_depth", "splat_min", "points_from_rgb_depth", "points_from_thermal_depth"]


def depth_tensor(depth: str | Path | np.ndarray | torch.Tensor, depth_scale: float | None = None) -> torch.Tensor:
    """A depth file, array or tensor as a float64 CPU tensor of metres, 0 = none (``rgbt.io.depth`` conventions:
    integers are ``depth_scale`` metres each, default millimetres; floats are metres)."""
    if isinstance(depth, (str, Path)):
        return torch.from_numpy(read_depth(depth, depth_scale)).to(torch.float64)
    if isinstance(depth, torch.Tensor):
        d = depth.detach().to("cpu")
        d = d.to(torch.float64) * (depth_scale or (1.0 if d.is_floating_point() else 0.001))
        return torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))
    return torch.from_numpy(depth_to_metres(np.asarray(depth), depth_scale)).to(torch.float64)


def splat_min(uv: torch.Tensor, z: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Z-buffer: the smallest ``z`` splatted onto each pixel of a ``size = (w, h)`` grid, ``inf`` where none.

    Each point ``uv`` (N, 2) (OpenCV pixel convention) reaches the four pixels around it (floor and ceil on
    each axis), so a point cloud at least as dense as the grid leaves no holes.

    Returns:
        ``(h * w,)`` float, row-major.
    """
    w, h = size
    zbuf = torch.full((h * w,), float("inf"), dtype=z.dtype, device=z.device)
    if uv.shape[0] == 0:
        return zbuf
    u0, v0 = torch.floor(uv[:, 0]), torch.floor(uv[:, 1])
    for du in (0.0, 1.0):
        for dv in (0.0, 1.0):
            u, v = u0 + du, v0 + dv
            inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
            idx = (v[inside] * w + u[inside]).to(torch.int64)
            zbuf.scatter_reduce_(0, idx, z[inside], reduce="amin")
    return zbuf


def sample_depth(depth: torch.Tensor, uv: torch.Tensor, tolerance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth at float pixels ``uv`` (N, 2) of ``depth`` (H, W) metres (0 = none): bilinear where the four
    neighbours all have depth and agree within ``tolerance`` (relative) — one surface — else the nearest pixel.

    Returns:
        ``(values (N,), has_depth (N,) bool)``.
    """
    h, w = depth.shape
    x, y = uv[:, 0], uv[:, 1]
    inside = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5) & torch.isfinite(x) & torch.isfinite(y)
    xc = x.clamp(0, w - 1).nan_to_num(0.0)
    yc = y.clamp(0, h - 1).nan_to_num(0.0)
    x0 = torch.floor(xc).clamp(max=max(w - 2, 0)).long()
    y0 = torch.floor(yc).clamp(max=max(h - 2, 0)).long()
    x1, y1 = (x0 + 1).clamp(max=w - 1), (y0 + 1).clamp(max=h - 1)
    flat = depth.reshape(-1)
    a, b = flat[y0 * w + x0], flat[y0 * w + x1]
    c, d = flat[y1 * w + x0], flat[y1 * w + x1]
    fx, fy = (xc - x0).clamp(0, 1), (yc - y0).clamp(0, 1)
    lin = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy
    quad = torch.stack([a, b, c, d])
    lo, hi = quad.min(dim=0).values, quad.max(dim=0).values
    smooth = (lo > 0) & (hi <= lo * (1 + tolerance))
    near = flat[torch.round(yc).long().clamp(0, h - 1) * w + torch.round(xc).long().clamp(0, w - 1)]
    value = torch.where(smooth, lin, near)
    return value, inside & (value > 0)


def points_from_rgb_depth(depth: torch.Tensor, rays: torch.Tensor, rays_t: torch.Tensor, K_t: torch.Tensor,
                          R: torch.Tensor, t: torch.Tensor, out_size: tuple[int, int],
                          to_depth_px: Callable[[torch.Tensor], torch.Tensor], *, tolerance: float = 0.03,
                          iterations: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """The RGB-frame point each output pixel sees, from a depth image registered to the RGB camera.

    Args:
        depth: ``(Hd, Wd)`` metres along the RGB optical axis, 0 = none.
        rays: ``(Hd, Wd, 3)`` the RGB ray ``(x, y, 1)`` through each depth pixel (lens model applied).
        rays_t: ``(N, 3)`` the thermal ray ``K_t⁻¹ (u, v, 1)`` of every output pixel, ``N = w * h``, row-major.
        K_t, R, t: thermal camera matrix and rig pose (``X_t = R X_rgb + t``).
        out_size: ``(w, h)`` of the output.
        to_depth_px: RGB-frame points ``(N, 3)`` -> their pixels ``(N, 2)`` in the depth image.
        tolerance: relative depth disagreement above which a pixel is occluded (not valid).

    Returns:
        ``(points (N, 3) RGB frame, valid (N,) bool)``.
    """
    has = depth > 0
    P = depth[has][:, None] * rays[has]
    X_t = P @ R.T + t
    z = X_t[:, 2]
    front = z > 1e-9
    X_t, z = X_t[front], z[front]
    uv_h = (X_t / z[:, None]) @ K_t.T
    z_t = splat_min(uv_h[:, :2], z, out_size)
    ok = torch.isfinite(z_t)
    z_t = torch.where(ok, z_t, torch.ones_like(z_t))
    a = rays_t @ R[:, 2]  # X_rgb.z = z_t * a - b along each output ray
    b = t @ R[:, 2]
    for step in range(iterations + 1):
        X = (z_t[:, None] * rays_t - t) @ R  # R^T (X_t - t)
        D, has_d = sample_depth(depth, to_depth_px(X), tolerance)
        agree = has_d & ((X[:, 2] - D).abs() <= tolerance * D)
        if step == iterations:
            return X, ok & agree & (X[:, 2] > 0)
        z_new = (D + b) / a
        z_t = torch.where(ok & agree & (z_new > 0), z_new, z_t)
    raise AssertionError("unreachable")


def points_from_thermal_depth(z_t: torch.Tensor, has: torch.Tensor, rays_t: torch.Tensor, K_rgb: torch.Tensor,
                              R: torch.Tensor, t: torch.Tensor, rgb_size: tuple[int, int], cell_px: float, *,
                              tolerance: float = 0.03) -> tuple[torch.Tensor, torch.Tensor]:
    """The RGB-frame point each output pixel sees, from its depth ``z_t`` (N,) along the thermal optical axis.

    A z-buffer over the undistorted RGB frame in cells of ``cell_px`` RGB pixels (about the spacing of the
    output pixels there) keeps only the nearest point per cell: farther ones are hidden from the RGB camera.

    Returns:
        ``(points (N, 3) RGB frame, valid (N,) bool)``.
    """
    X = (z_t.clamp(min=1e-9)[:, None] * rays_t - t) @ R
    zr = X[:, 2]
    ok = has & (zr > 1e-9)
    uv = (X / zr.clamp(min=1e-9)[:, None]) @ K_rgb.T
    cell = max(float(cell_px), 1.0)
    w, h = rgb_size
    gw, gh = int(w / cell) + 3, int(h / cell) + 3
    g = uv[:, :2] / cell + 1.0
    inside = ok & (g[:, 0] >= 0) & (g[:, 0] <= gw - 1) & (g[:, 1] >= 0) & (g[:, 1] <= gh - 1)
    zbuf = splat_min(g[inside], zr[inside], (gw, gh))
    gi = torch.round(g.nan_to_num(0.0)).long()
    idx = gi[:, 1].clamp(0, gh - 1) * gw + gi[:, 0].clamp(0, gw - 1)
    visible = zr <= zbuf[idx] * (1 + tolerance)
    return X, ok & (~inside | visible)
