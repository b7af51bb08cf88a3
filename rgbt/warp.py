"""``RGBTWarp``: register an RGB image onto the thermal camera's undistorted frame in one resampling.

The whole chain is composed into one sampling grid per camera and applied with a single
``grid_sample`` per image::

    RGB channels:     output pixel (undistorted thermal) -> H^-1 -> undistorted RGB -> distorted RGB pixel
    thermal channel:  output pixel (undistorted thermal) -> distorted thermal pixel

Undistort-then-warp resamples twice and needs the full-resolution undistorted RGB in memory; the fused
grid needs neither. Grids are built with kornia (``distort_points``, ``transform_points``, the
Kannala-Brandt model for fisheye lenses) in float64 once per camera, then converted and cached per
input size, scale, device and dtype.

Pixel convention: OpenCV's (the centre of the top-left pixel is (0, 0)) for every pixel coordinate;
``grid_sample`` runs with ``align_corners=True`` so normalized -1 and +1 are the centres of the first
and last pixels. An input decoded at reduced scale ``s`` (JPEG DCT scaling, or an area resize) has its
pixel ``i`` centred on full-resolution pixel ``(i + 0.5) / s - 0.5``; the grid follows that mapping.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry.calibration import distort_points as kornia_distort_points
from kornia.geometry.camera import distort_points_kannala_brandt
from kornia.geometry.linalg import transform_points

from rgbt.calibration import CameraModel, RigCalibration, load_calibration
from rgbt.errors import CalibrationError, WarpInputError

__all__ = ["RGBTWarp", "distort_pixels", "pixels_to_grid", "input_scale"]

_KORNIA_DIST_LENGTHS = (4, 5, 8, 12, 14)
_CAMERAS = ("rgb", "thermal")


# ---------------------------------------------------------------------------------------------- pure functions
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
        WarpInputError: the aspect ratio differs from the calibrated image's (a rotated or cropped input), or
            with ``reduced_only`` the size is not the calibrated one nor an exact reduction of it.
    """
    w, h = input_size
    W, H = full_size
    if scale is not None:
        sx, sy = (scale, scale) if isinstance(scale, (int, float)) else scale
        return float(sx), float(sy)
    if (w, h) == (W, H):
        return 1.0, 1.0
    s = round(W / w) if w > 0 else 0
    if s >= 1 and math.ceil(W / s) == w and math.ceil(H / s) == h:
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


def _radial_limit(camera: CameraModel, r_needed: float) -> float:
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


# ---------------------------------------------------------------------------------------------- the module
class RGBTWarp(torch.nn.Module):
    """Warp RGB and thermal images into the thermal camera's undistorted frame: ``(B, 4, Ht, Wt)``.

    Args:
        calibration: a ``RigCalibration`` or the path of a calibration JSON file.
        distance_m: distance of the scene plane for the RGB→thermal homography
            (``calibration.homography_for(distance_m)``); None takes the file's default homography.

    The output has the thermal calibration's size and camera matrix; channels are the RGB input's
    channels followed by the thermal input's. Outputs are differentiable with respect to both inputs
    (the geometry is fixed). Works on any device, float32 and float64.

    Example:
        >>> warp = RGBTWarp("calibration.json", distance_m=30.0)  # doctest: +SKIP
        >>> rgbt, valid = warp(rgb, thermal, return_valid=True)  # (B,4,512,640), (B,1,512,640)  # doctest: +SKIP
    """

    def __init__(self, calibration: str | Path | RigCalibration, distance_m: float | None = None) -> None:
        super().__init__()
        self.calibration = load_calibration(calibration)
        self.distance_m = distance_m
        H = np.asarray(self.calibration.homography_for(distance_m), dtype=np.float64)
        self.homography = H
        H_inv = np.linalg.inv(H)
        self._H_inv = H_inv / H_inv[2, 2] if abs(H_inv[2, 2]) > 1e-12 else H_inv
        self._base: dict[str, tuple[torch.Tensor, torch.Tensor]] | None = None
        self._grids: dict[tuple[Any, ...], tuple[torch.Tensor, torch.Tensor]] = {}

    # --- what the output is -----------------------------------------------------------------------------
    @property
    def output_size(self) -> tuple[int, int]:
        """(width, height) of the output: the thermal calibration's image size."""
        return self.calibration.thermal.image_size

    @property
    def plane_distance_m(self) -> float:
        """Distance of the plane the homography is exact for (``inf`` for the plane at infinity)."""
        if self.distance_m is not None:
            return float(self.distance_m)
        h = self.calibration.homography
        if h is not None and h.distance_m is not None:
            return float(h.distance_m)
        return math.inf

    def camera(self, name: str) -> CameraModel:
        if name not in _CAMERAS:
            raise ValueError(f"camera must be 'rgb' or 'thermal', got {name!r}")
        return self.calibration.rgb if name == "rgb" else self.calibration.thermal

    # --- geometry, float64, full-resolution pixels ---------------------------------------------------------
    def _base_maps(self) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Per camera: full-resolution distorted pixel sampled by each output pixel (Ht, Wt, 2), and
        whether the lens model is one-to-one there (Ht, Wt)."""
        if self._base is None:
            w, h = self.output_size
            vv, uu = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                    indexing="ij")
            out_px = torch.stack([uu, vv], dim=-1).reshape(1, -1, 2)  # undistorted thermal pixels
            H_inv = torch.as_tensor(self._H_inv)[None]
            rgb_undist = transform_points(H_inv, out_px)
            hom = torch.cat([out_px, torch.ones_like(out_px[..., :1])], dim=-1) @ H_inv[0].T
            z = hom[..., 2]
            z_centre = float((H_inv[0] @ torch.tensor([w / 2, h / 2, 1.0], dtype=torch.float64))[2])
            in_front = (z * math.copysign(1.0, z_centre)) > 0
            base = {}
            for name, undist, extra in (("rgb", rgb_undist, in_front), ("thermal", out_px, None)):
                cam = self.camera(name)
                K = torch.as_tensor(cam.K)
                r = torch.linalg.norm((undist - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)
                r_needed = float(r[torch.isfinite(r)].max()) if torch.isfinite(r).any() else 1.0
                ok = r < _radial_limit(cam, r_needed)
                if extra is not None:
                    ok = ok & extra
                dist = distort_pixels(undist, cam)
                ok = ok & torch.isfinite(dist).all(dim=-1)
                base[name] = (dist.reshape(h, w, 2), ok.reshape(h, w))
            self._base = base
        return self._base

    def sample_points(self, camera: str = "rgb") -> torch.Tensor:
        """Full-resolution distorted pixel of ``camera`` that each output pixel samples: (Ht, Wt, 2) float64."""
        self.camera(camera)
        return self._base_maps()[camera][0].clone()

    def source_density(self, camera: str = "rgb") -> float:
        """Fewest full-resolution ``camera`` pixels per output pixel over the output pixels it sees.

        The smallest singular value of the output→source Jacobian, minimised over the frame: decoding
        the source at scale ``1/s`` with ``s <= source_density()`` keeps ≥ 1 source pixel per output pixel.
        """
        self.camera(camera)
        pts, ok = self._base_maps()[camera]
        valid = self._grid(camera, self.camera(camera).image_size, (1.0, 1.0), torch.device("cpu"),
                           torch.float64)[1]
        du_dx, du_dy = torch.gradient(pts[..., 0], dim=(1, 0))
        dv_dx, dv_dy = torch.gradient(pts[..., 1], dim=(1, 0))
        # smallest singular value of [[du_dx, du_dy], [dv_dx, dv_dy]]
        a = du_dx**2 + dv_dx**2
        b = du_dx * du_dy + dv_dx * dv_dy
        c = du_dy**2 + dv_dy**2
        s_min = torch.sqrt(torch.clamp((a + c) / 2 - torch.sqrt(((a - c) / 2) ** 2 + b**2), min=0))
        sel = valid & ok & torch.isfinite(s_min)
        return float(s_min[sel].min()) if sel.any() else 0.0

    def _grid(self, camera: str, input_size: tuple[int, int], scale: tuple[float, float],
              device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """``grid_sample`` grid (1, Ht, Wt, 2) and the output pixels the input covers (Ht, Wt) bool."""
        key = (camera, input_size, scale, str(device), dtype)
        hit = self._grids.get(key)
        if hit is None:
            pts, ok = self._base_maps()[camera]
            sx, sy = scale
            s = torch.tensor([sx, sy], dtype=torch.float64)
            uv_in = (pts + 0.5) * s - 0.5
            w, h = input_size
            eps = 1e-6
            inside = ((uv_in[..., 0] >= -eps) & (uv_in[..., 0] <= w - 1 + eps)
                      & (uv_in[..., 1] >= -eps) & (uv_in[..., 1] <= h - 1 + eps))
            grid = pixels_to_grid(uv_in, (w, h))
            hit = (grid[None].to(device=device, dtype=dtype), (ok & inside).to(device))
            self._grids[key] = hit
        return hit

    # --- applying it ---------------------------------------------------------------------------------------
    def _scale(self, camera: str, size: tuple[int, int], scale: float | tuple[float, float] | None, *,
               images: bool = True):
        # thermal images: the calibrated size or an exact integer reduction of it (input_scale's reduced_only);
        # label images may be drawn at any scale of either camera's frame
        return input_scale(size, self.camera(camera).image_size, scale,
                           reduced_only=images and camera == "thermal")

    def forward(self, rgb: torch.Tensor, thermal: torch.Tensor, *, rgb_scale: float | tuple[float, float] | None = None,
                thermal_scale: float | tuple[float, float] | None = None,
                return_valid: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Warp a batch.

        Args:
            rgb: ``(B, 3, Hr, Wr)`` floating; full resolution or decoded at reduced scale.
            thermal: ``(B, 1, Ht_in, Wt_in)`` floating, same dtype and device as ``rgb``; the calibrated size or
                an exact integer reduction of it (1/2, 1/3, 1/4, ...), else ``WarpInputError``.
            rgb_scale / thermal_scale: the input's scale relative to the calibrated image (e.g. 0.25 for
                a 1/4 JPEG decode); by default inferred from the input size (see ``input_scale``).
            return_valid: also return the ``(B, 1, Ht, Wt)`` bool mask of output pixels both cameras see.

        Returns:
            ``(B, C_rgb + C_thermal, Ht, Wt)`` in the thermal camera's undistorted frame (zeros where an
            input does not reach), and the validity mask when ``return_valid``.

        Raises:
            WarpInputError: an input's size does not fit its calibration (naming both sizes).
        """
        for name, x in (("rgb", rgb), ("thermal", thermal)):
            if x.ndim != 4:
                raise ValueError(f"{name} must have shape (B, C, H, W), got {tuple(x.shape)}")
            if not x.is_floating_point():
                raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")
        if rgb.shape[0] != thermal.shape[0]:
            raise ValueError(f"batch sizes differ: rgb {rgb.shape[0]}, thermal {thermal.shape[0]}")
        if rgb.dtype != thermal.dtype or rgb.device != thermal.device:
            raise ValueError(f"rgb ({rgb.dtype}, {rgb.device}) and thermal ({thermal.dtype}, {thermal.device}) "
                             "must share dtype and device")
        out, valid = [], None
        for name, x, scale in (("rgb", rgb, rgb_scale), ("thermal", thermal, thermal_scale)):
            size = (x.shape[-1], x.shape[-2])
            grid, ok = self._grid(name, size, self._scale(name, size, scale), x.device, x.dtype)
            out.append(F.grid_sample(x, grid.expand(x.shape[0], -1, -1, -1), mode="bilinear",
                                     padding_mode="zeros", align_corners=True))
            valid = ok if valid is None else valid & ok
        image = torch.cat(out, dim=1)
        if not return_valid:
            return image
        assert valid is not None
        return image, valid[None, None].expand(image.shape[0], 1, -1, -1)

    def valid_mask(self, rgb_size: tuple[int, int] | None = None, thermal_size: tuple[int, int] | None = None, *,
                   rgb_scale: float | tuple[float, float] | None = None,
                   thermal_scale: float | tuple[float, float] | None = None,
                   device: torch.device | str | None = None) -> torch.Tensor:
        """Output pixels both cameras see, ``(1, 1, Ht, Wt)`` bool, for inputs of the given (w, h) sizes
        (default: the calibrated full sizes)."""
        dev = torch.device(device) if device is not None else torch.device("cpu")
        valid = None
        for name, size, scale in (("rgb", rgb_size, rgb_scale), ("thermal", thermal_size, thermal_scale)):
            size = tuple(size) if size is not None else self.camera(name).image_size
            ok = self._grid(name, size, self._scale(name, size, scale), dev, torch.float64)[1]
            valid = ok if valid is None else valid & ok
        assert valid is not None
        return valid[None, None]

    def warp_labels(self, labels: torch.Tensor | np.ndarray, camera: str = "thermal", *,
                    scale: float | tuple[float, float] | None = None, fill: int = 255) -> torch.Tensor:
        """Nearest-neighbour warp of an integer label image drawn in ``camera``'s (distorted) image.

        Args:
            labels: ``(H, W)`` or ``(B, H, W)`` integer labels (any integer dtype, numpy or torch).
            camera: the frame the labels were drawn in: ``"thermal"`` or ``"rgb"``.
            scale: the label image's scale relative to the calibrated image (inferred from its size).
            fill: value for output pixels the camera does not see.

        Returns:
            ``(H_t, W_t)`` or ``(B, H_t, W_t)`` int64 in the output frame. Labels are gathered, never
            interpolated, so every value is one that occurs in the input (or ``fill``).
        """
        t = torch.as_tensor(np.ascontiguousarray(labels)) if isinstance(labels, np.ndarray) else labels
        if t.is_floating_point() or t.is_complex():
            raise TypeError(f"labels must be integers, got {t.dtype}")
        if t.ndim not in (2, 3):
            raise ValueError(f"labels must have shape (H, W) or (B, H, W), got {tuple(t.shape)}")
        self.camera(camera)
        h, w = t.shape[-2:]
        sc = self._scale(camera, (w, h), scale, images=False)
        grid, _ = self._grid(camera, (w, h), sc, torch.device("cpu"), torch.float64)
        uv = (grid[0] + 1.0) * torch.tensor([(w - 1) / 2, (h - 1) / 2], dtype=torch.float64)
        # OpenCV convention: pixel i covers [i - 0.5, i + 0.5)
        ix = torch.floor(uv[..., 0] + 0.5)
        iy = torch.floor(uv[..., 1] + 0.5)
        seen = (ix >= 0) & (ix <= w - 1) & (iy >= 0) & (iy <= h - 1) & self._base_maps()[camera][1]
        flat = (iy.clamp(0, h - 1) * w + ix.clamp(0, w - 1)).to(torch.int64).to(t.device)
        seen = seen.to(t.device)
        src = t.reshape(*t.shape[:-2], -1).to(torch.int64)
        out = src[..., flat]
        return torch.where(seen, out, torch.full_like(out, fill))

    # --- pickling: keep workers' copies small and let them rebuild their own caches --------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_base"] = None
        state["_grids"] = {}
        return state

    def extra_repr(self) -> str:
        w, h = self.output_size
        return f"output={w}x{h}, distance_m={self.distance_m}, calibration={self.calibration.geometry_hash()}"
