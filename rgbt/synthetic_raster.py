"""Raster primitives of the synthetic renderers: sub-sample rays (undistorted by Newton's method, cached), block
means, blur, smooth noise, a brick wall.

Shared by :mod:`rgbt.synthetic`, :mod:`rgbt.synthetic_ground` and :mod:`rgbt.synthetic_scenes`. Pixel centres
sit at integer coordinates (OpenCV's convention); sub-sample k of pixel i at ``i + (k + 0.5) / ss - 0.5``.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import CameraModel

_RAYS: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
RAY_CACHE_BYTES = 512 * 2**20  # the rays kept for later rigs (most recently used first), at most this much
RAY_BAND_POINTS = 1 << 14  # sub-samples undistorted at once (the temporaries of a band stay in the CPU's cache)


def subsample_rays(cam: CameraModel, ss: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalized undistorted rays ``x, y`` of every sub-sample of ``cam``: two read-only (H*ss, W*ss) float64
    arrays. Kept for later calls (by model, size, K and distortion) up to ``RAY_CACHE_BYTES`` in all, so rigs of
    one seed share them; larger sensors' rays (8000x6000: 768 MB) are computed each time."""
    key = (cam.model, cam.image_size, cam.K.tobytes(), cam.dist_coeffs.tobytes(), ss)
    if key in _RAYS:
        _RAYS.move_to_end(key)
        return _RAYS[key]
    rays = _rays_of(cam, ss)
    keep_recent(_RAYS, key, rays, RAY_CACHE_BYTES)
    return rays


def keep_recent(cache: OrderedDict, key: Any, value: tuple, budget: int) -> None:
    """Keep ``value`` (a tuple; its arrays count) in the LRU ``cache``: the least recently used entries make room
    so that the arrays kept stay within ``budget`` bytes; a value over the budget on its own is not kept."""
    size = _nbytes(value)
    if size > budget:
        return
    while cache and size + sum(_nbytes(v) for v in cache.values()) > budget:
        cache.popitem(last=False)
    cache[key] = value


def _nbytes(value: tuple) -> int:
    return sum(a.nbytes for a in value if isinstance(a, np.ndarray))


def _rays_of(cam: CameraModel, ss: int) -> tuple[np.ndarray, np.ndarray]:
    w, h = cam.image_size
    us = (np.arange(w * ss, dtype=np.float64) + 0.5) / ss - 0.5
    vs = (np.arange(h * ss, dtype=np.float64) + 0.5) / ss - 0.5
    x, y = np.empty((h * ss, w * ss)), np.empty((h * ss, w * ss))
    step = max(1, RAY_BAND_POINTS // len(us))
    for r in range(0, len(vs), step):
        uu, vv = np.meshgrid(us, vs[r:r + step])
        x[r:r + step], y[r:r + step] = _undistort_normalized(cam, uu, vv)
    return read_only(x), read_only(y)


def _undistort_normalized(cam: CameraModel, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized undistorted coordinates of distorted pixels ``u, v`` (any shape, float64).

    Pinhole lenses (radial, tangential, thin prism; no tilt, no skew): Newton's method on the distortion
    equations, to the last bits of a float64 in a few steps, where OpenCV's fixed-point iteration
    (``CameraModel.undistort_points``, stopped at 1e-12 px) takes tens of them on a strongly distorted thermal
    lens. Points where Newton has not converged, or where the lens model folds (a negative radial factor or
    Jacobian, where OpenCV's iteration gives up), and every other lens model go to ``undistort_points``.
    """
    d = np.zeros(14)
    d[:len(cam.dist_coeffs)] = cam.dist_coeffs
    K = cam.K
    if cam.model == "fisheye" or d[12] or d[13] or K[0, 1]:
        xy = cam.undistort_points(np.stack([u.ravel(), v.ravel()], axis=1), to_normalized=True)
        return xy[:, 0].reshape(u.shape), xy[:, 1].reshape(u.shape)
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
    xd, yd = (u - K[0, 2]) * (1.0 / K[0, 0]), (v - K[1, 2]) * (1.0 / K[1, 1])
    x, y = xd.copy(), yd.copy()
    rational, prism = bool(k4 or k5 or k6), bool(s1 or s2 or s3 or s4)  # most lenses have neither: fewer terms
    for _ in range(_NEWTON_STEPS):
        r2 = x * x + y * y
        num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        if rational:
            den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            c, dc = num / den, (dnum * den - num * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (den * den)
        else:
            c, dc = num, dnum
        xy2 = 2 * x * y
        ex = x * c + p1 * xy2 + p2 * (r2 + 2 * x * x) - xd
        ey = y * c + p1 * (r2 + 2 * y * y) + p2 * xy2 - yd
        if prism:
            ex += r2 * (s1 + s2 * r2)
            ey += r2 * (s3 + s4 * r2)
        t = 2 * p1 * x + 2 * p2 * y + xy2 * dc  # the Jacobian [[a, b], [e, f]]; t: the mixed terms' common part
        a = c + 2 * x * x * dc + 2 * p1 * y + 6 * p2 * x
        f = c + 2 * y * y * dc + 6 * p1 * y + 2 * p2 * x
        b, e = t, t
        if prism:
            px, py = 2 * (s1 + 2 * s2 * r2), 2 * (s3 + 2 * s4 * r2)
            a, f, b, e = a + x * px, f + y * py, t + y * px, t + x * py
        det = a * f - b * e
        err = np.abs(ex) + np.abs(ey)
        if err.max() < 1e-15:
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = x - (f * ex - b * ey) / det, y - (a * ey - e * ex) / det
    bad = ~((err < 1e-13) & (c > 0) & (det > 0) & np.isfinite(x) & np.isfinite(y))
    if bad.any():
        xy = cam.undistort_points(np.stack([u[bad], v[bad]], axis=1), to_normalized=True)
        x[bad], y[bad] = xy[:, 0], xy[:, 1]
    return x, y


_NEWTON_STEPS = 12  # quadratic convergence: 4-5 steps from the distorted point on the synthetic rigs' lenses


@functools.lru_cache(maxsize=4)
def vignetting(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """A thermal sensor's vignetting factor (1 at the centre, 0.88 in the corners) and additive left-to-right
    gradient (0 to 0.05) on an (h, w) grid: two read-only float64 arrays, cached."""
    yy, xx = np.arange(h)[:, None], np.arange(w)[None, :]  # broadcast: one (h, w) array, not five
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    return read_only(1.0 - 0.12 * r2), read_only(np.broadcast_to(0.05 * (xx / w), (h, w)))


def read_only(a: np.ndarray) -> np.ndarray:
    """``a``, marked read-only (arrays shared through a cache)."""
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
