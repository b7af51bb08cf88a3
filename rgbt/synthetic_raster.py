"""Raster primitives of the synthetic renderers: sub-sample rays (cached), block means, blur, smooth noise, a
brick wall.

Shared by :mod:`rgbt.synthetic`, :mod:`rgbt.synthetic_ground` and :mod:`rgbt.synthetic_scenes`. Pixel centres
sit at integer coordinates (OpenCV's convention); sub-sample k of pixel i at ``i + (k + 0.5) / ss - 0.5``.
"""

from __future__ import annotations

import functools
from collections import OrderedDict

import cv2
import numpy as np

from rgbt.calibration import CameraModel

_RAYS: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
RAY_CACHE_BYTES = 512 * 2**20  # the rays kept for later rigs (most recently used first), at most this much


def subsample_rays(cam: CameraModel, ss: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalized undistorted rays ``x, y`` of every sub-sample of ``cam``: two read-only (H*ss, W*ss) float64
    arrays. Kept for later calls (by model, size, K and distortion) up to ``RAY_CACHE_BYTES`` in all, so rigs of
    one seed share them; larger sensors' rays (8000x6000: 768 MB) are computed each time."""
    key = (cam.model, cam.image_size, cam.K.tobytes(), cam.dist_coeffs.tobytes(), ss)
    if key in _RAYS:
        _RAYS.move_to_end(key)
        return _RAYS[key]
    rays = _rays_of(cam, ss)
    size = rays[0].nbytes + rays[1].nbytes
    if size <= RAY_CACHE_BYTES:
        while _RAYS and size + sum(x.nbytes + y.nbytes for x, y in _RAYS.values()) > RAY_CACHE_BYTES:
            _RAYS.popitem(last=False)
        _RAYS[key] = rays
    return rays


def _rays_of(cam: CameraModel, ss: int) -> tuple[np.ndarray, np.ndarray]:
    w, h = cam.image_size
    us = (np.arange(w * ss, dtype=np.float64) + 0.5) / ss - 0.5
    vs = (np.arange(h * ss, dtype=np.float64) + 0.5) / ss - 0.5
    uu, vv = np.meshgrid(us, vs)
    xy = cam.undistort_points(np.stack([uu.ravel(), vv.ravel()], axis=1), to_normalized=True).reshape(h * ss, w * ss, 2)
    return _read_only(np.ascontiguousarray(xy[..., 0])), _read_only(np.ascontiguousarray(xy[..., 1]))


@functools.lru_cache(maxsize=4)
def vignetting(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """A thermal sensor's vignetting factor (1 at the centre, 0.88 in the corners) and additive left-to-right
    gradient (0 to 0.05) on an (h, w) grid: two read-only float64 arrays, cached."""
    yy, xx = np.arange(h)[:, None], np.arange(w)[None, :]  # broadcast: one (h, w) array, not five
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    return _read_only(1.0 - 0.12 * r2), _read_only(np.broadcast_to(0.05 * (xx / w), (h, w)))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def block_mean(img: np.ndarray, ss: int) -> np.ndarray:
    """Average ss x ss blocks: (H*ss, W*ss, ...) -> (H, W, ...) (exact area sampling of the sub-samples)."""
    if ss == 1:
        return img
    h, w = img.shape[0] // ss, img.shape[1] // ss
    return img.reshape(h, ss, w, ss, *img.shape[2:]).mean(axis=(1, 3))


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian optical blur of ``sigma`` px (none for 0)."""
    return cv2.GaussianBlur(img, (0, 0), sigma) if sigma > 0 else img


def smooth_noise(shape: tuple[int, int], rng: np.random.Generator, cells: int, amp: float) -> np.ndarray:
    """Low-frequency noise in [-amp, amp], (H, W) float32 (bicubic upsampling of a coarse random grid)."""
    h, w = shape
    coarse = rng.uniform(-1, 1, (cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC) * amp


def bricks(qx: np.ndarray, qy: np.ndarray, scale: float) -> np.ndarray:
    """A cladding-panel wall in [0, 1] from plane coordinates (metres), (H, W) each: smooth panels, soft joints."""
    bh = scale * 0.5
    qv = qy / bh
    row = np.floor(qv)
    u = qx / scale
    u += 0.5 * (row % 2)
    cell = np.floor(u)
    fu, fv = u - cell, np.subtract(qv, row, out=qv)

    def joint(f: np.ndarray, width: float) -> np.ndarray:  # exp(-(min(f, 1 - f) / width) ** 2), in place
        g = np.minimum(f, 1 - f)
        g /= width
        g **= 2
        np.negative(g, out=g)
        return np.exp(g, out=g)

    # Soft joints (no sub-pixel lines that would alias at 20-50 m); the plain expressions' operations, in place.
    j = joint(fu, 0.04)
    j += joint(fv, 0.06)
    cell *= 12.9898
    cell += row * 78.233
    shade = np.sin(cell, out=cell)
    shade **= 2
    shade *= 0.3
    shade += 0.7
    j *= 0.5
    shade -= j
    return np.clip(shade, 0.0, 1.0, out=shade)
