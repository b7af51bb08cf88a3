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
from kornia.geometry.linalg import transform_points

from rgbt.calibration import CameraModel, RigCalibration, homography_from_extrinsics, load_calibration
from rgbt.depth import depth_tensor as _depth_tensor
from rgbt.depth import points_from_rgb_depth, points_from_thermal_depth, sample_depth
from rgbt.errors import CalibrationError, GeometryError, WarpInputError
from rgbt.pixels import distort_pixels, input_scale, pixels_to_grid
from rgbt.pixels import grid_from_map as _grid_from_map
from rgbt.pixels import grid_from_map_fast as _grid_from_map_fast
from rgbt.pixels import per_item as _per_item
from rgbt.pixels import radial_limit as _radial_limit
from rgbt.planes import Plane, as_plane

__all__ = ["RGBTWarp", "Plane", "distort_pixels", "pixels_to_grid", "input_scale"]

_CAMERAS = ("rgb", "thermal")
_MAX_CACHED_PLANES = 4
_COARSE = 8  # output pixels between the exact lens-distortion samples of a per-sample plane map
PlaneLike = Plane | tuple[Any, float]


# ---------------------------------------------------------------------------------------------- the module
class RGBTWarp(torch.nn.Module):
    """Warp RGB and thermal images into the thermal camera's undistorted frame: ``(B, 4, Ht, Wt)``.

    Args:
        calibration: a ``RigCalibration`` or the path of a calibration JSON file.
        distance_m: distance of the scene plane for the RGB→thermal homography
            (``calibration.homography_for(distance_m)``); None takes the file's default homography.
        plane: a default scene plane (``rgbt.planes.Plane`` or ``(normal, distance_m)``, RGB frame) instead of
            ``distance_m``'s fronto-parallel one; ``forward(..., plane=)`` sets one per call (needs extrinsics).
        depth: a default depth image (file, ``(Hd, Wd)`` array or tensor: uint16 millimetres or float metres,
            0 = none; ``rgbt.io.depth``) registered to ``depth_camera`` (``"rgb"`` or ``"thermal"``) at any scale
            of that camera's image; ``forward(..., depth=)`` sets one per call. Output pixels without depth, or
            whose point the other camera does not see (depth disagreeing by more than ``depth_tolerance``,
            relative), are not valid. See :mod:`rgbt.depth`. ``depth_scale``: metres per integer count.

    The output has the thermal calibration's size and camera matrix; channels are the RGB input's
    channels followed by the thermal input's. Outputs are differentiable with respect to both inputs
    (the geometry is fixed). Works on any device, float32 and float64. Per-sample geometry (a plane or a
    depth image) rebuilds only the RGB grid; the thermal grid, output rays and lens limits stay cached.

    Example:
        >>> warp = RGBTWarp("calibration.json", distance_m=30.0)  # doctest: +SKIP
        >>> rgbt, valid = warp(rgb, thermal, return_valid=True)  # (B,4,512,640), (B,1,512,640)  # doctest: +SKIP
    """

    def __init__(self, calibration: str | Path | RigCalibration, distance_m: float | None = None, *,
                 plane: PlaneLike | None = None, depth: Any = None, depth_camera: str = "rgb",
                 depth_scale: float | None = None, depth_tolerance: float = 0.03) -> None:
        super().__init__()
        self.calibration = load_calibration(calibration)
        self.distance_m = distance_m
        H = np.asarray(self.calibration.homography_for(distance_m), dtype=np.float64)
        self.homography = H
        H_inv = np.linalg.inv(H)
        self._H_inv = H_inv / H_inv[2, 2] if abs(H_inv[2, 2]) > 1e-12 else H_inv
        self._base: dict[str, tuple[torch.Tensor, torch.Tensor]] | None = None
        self._grids: dict[tuple[Any, ...], tuple[torch.Tensor, torch.Tensor]] = {}
        if depth_camera not in _CAMERAS:
            raise ValueError(f"depth_camera must be 'rgb' or 'thermal', got {depth_camera!r}")
        self.depth_camera = depth_camera
        self.depth_scale = depth_scale
        self.depth_tolerance = float(depth_tolerance)
        self.plane = as_plane(plane) if plane is not None else None
        self.depth = _depth_tensor(depth, depth_scale) if depth is not None else None
        self._per_sample_cache()

    def _per_sample_cache(self) -> None:
        self._plane_maps: dict[tuple[float, ...], tuple[torch.Tensor, torch.Tensor]] = {}
        self._rays: dict[tuple[Any, ...], torch.Tensor] = {}
        self._limits: dict[int, float] = {}
        self._density: float | None = None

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
            hit = _grid_from_map(*self._base_maps()[camera], input_size, scale, device, dtype)
            self._grids[key] = hit
        return hit

    # --- per-sample geometry: a plane, or a depth image ------------------------------------------------------
    def _extrinsics(self, what: str) -> tuple[torch.Tensor, torch.Tensor]:
        ext = self.calibration.extrinsics
        if ext is None:
            raise CalibrationError(f"{self.calibration.source or 'the calibration'} has no extrinsics (R, t): "
                                   f"{what} needs them (only one stored homography)")
        return torch.as_tensor(ext.R, dtype=torch.float64), torch.as_tensor(ext.t_m, dtype=torch.float64)

    def homography_for_plane(self, plane: PlaneLike) -> np.ndarray:
        """``H(n, d) = K_t (R + t nᵀ / d) K_rgb⁻¹`` (``rgbt.calibration.homography_from_extrinsics``), (3, 3)."""
        p = as_plane(plane)
        R, t = self._extrinsics("a per-sample plane")
        return homography_from_extrinsics(self.calibration.rgb.K, self.calibration.thermal.K, R.numpy(), t.numpy(),
                                          p.distance_m, normal=np.asarray(p.normal))

    def _out_rays(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        """Output pixels (N, 3) homogeneous and their thermal rays ``K_t⁻¹ (u, v, 1)`` (N, 3), cached per dtype."""
        hit = self._rays.get(("out", dtype))
        if hit is None:
            w, h = self.output_size
            vv, uu = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                                    indexing="ij")
            q = torch.stack([uu.reshape(-1), vv.reshape(-1), torch.ones(w * h, dtype=torch.float64)], dim=1)
            K_inv = torch.linalg.inv(torch.as_tensor(self.calibration.thermal.K, dtype=torch.float64))
            hit = torch.stack([q, q @ K_inv.T]).to(dtype)
            self._rays[("out", dtype)] = hit
        return hit[0], hit[1]

    def _radial_ok(self, undist: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """``ok`` and finite and inside the RGB lens model's one-to-one radius (``_radial_limit``, cached)."""
        cam = self.calibration.rgb
        K = torch.as_tensor(cam.K, dtype=undist.dtype)
        r = torch.linalg.norm((undist - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)
        fin = ok & torch.isfinite(r)
        return fin & (r < self._limit(float(r[fin].max()) if fin.any() else 1.0))

    def _limit(self, r_needed: float) -> float:
        bucket = math.ceil(math.log2(max(r_needed, 1e-3) * 8))
        if bucket not in self._limits:
            self._limits[bucket] = _radial_limit(self.calibration.rgb, 2.0 ** bucket / 8)
        return self._limits[bucket]

    def _finish_rgb(self, undist: torch.Tensor, ok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Undistorted RGB pixels (N, 2) -> distorted ones (Ht, Wt, 2) and where they are seen (Ht, Wt)."""
        cam = self.calibration.rgb
        ok = self._radial_ok(undist, ok)
        pts = distort_pixels(torch.where(ok[:, None], undist, torch.as_tensor(cam.K[:2, 2], dtype=undist.dtype)), cam)
        ok = ok & torch.isfinite(pts).all(dim=-1)
        w, h = self.output_size
        return pts.reshape(h, w, 2), ok.reshape(h, w)

    def _plane_map(self, plane: Plane) -> tuple[torch.Tensor, torch.Tensor]:
        """The RGB map of a plane, cached for a few planes; float32 (its cost is paid per sample; the homography
        itself in float64).

        The homography is applied at every output pixel; the lens distortion, a smooth displacement, is
        evaluated exactly on a grid every ``_COARSE`` output pixels and interpolated bilinearly (under 0.001
        output px on the synthetic rigs). Pixels next to a grid point that is beyond the lens fold, not in front
        of both cameras, or more than a quarter of the image's size outside the RGB image (where H⁻¹ stretches
        fast, near the plane's line through the RGB camera's centre plane) get the exact distortion."""
        key = plane.key()
        hit = self._plane_maps.pop(key, None)
        if hit is None:
            f32 = torch.float32
            R, t = self._extrinsics("a per-sample plane")
            w, h = self.output_size
            u = torch.arange(w, dtype=f32)[None, :]
            v = torch.arange(h, dtype=f32)[:, None]

            def affine(c: torch.Tensor) -> torch.Tensor:  # c · (u, v, 1) at every output pixel, (Ht * Wt,)
                c = c.to(torch.float64).tolist()
                return (u * c[0] + (v * c[1] + c[2])).reshape(-1)

            H_inv64 = torch.as_tensor(np.linalg.inv(self.homography_for_plane(plane)))
            H_inv = H_inv64.to(f32)
            iz = affine(H_inv64[2]).reciprocal_()
            undist = torch.stack([affine(H_inv64[0]).mul_(iz), affine(H_inv64[1]).mul_(iz)], dim=1)
            finite = torch.isfinite(iz)
            K_inv = torch.linalg.inv(torch.as_tensor(self.calibration.thermal.K, dtype=torch.float64))
            if ("ray_z",) not in self._rays:  # (R^T ray)_z of each thermal ray: the RGB depth per unit ray length
                self._rays[("ray_z",)] = affine(K_inv.T @ R[:, 2])
            ray_z = self._rays[("ray_z",)]
            t_z = float(t @ R[:, 2])
            qc = self._coarse_grid(torch.float64)  # the same test on the coarse grid: only points seen interpolate
            ray_zc = qc @ (K_inv.T @ R[:, 2])
            if math.isfinite(plane.distance_m):  # both cameras must meet the plane in front of them
                n_t = R @ torch.as_tensor(plane.normal, dtype=torch.float64)
                d_t = float(plane.distance_m + n_t @ t)  # > 0: the plane in the thermal frame, n_t . X = d_t
                den = affine(K_inv.T @ n_t)  # hit at lam = d_t / den along each ray: in front when den > 0
                front = (den > 0) & (ray_z * d_t - den * t_z > 0)  # and the RGB depth lam ray_z - t_z > 0
                den_c = qc @ (K_inv.T @ n_t)
                front_c = (den_c > 0) & (ray_zc * d_t - den_c * t_z > 0)
            else:
                front = ray_z > 0
                front_c = ray_zc > 0
            hit = self._distort_coarse(undist, front & finite, H_inv, front_c)
            while len(self._plane_maps) >= _MAX_CACHED_PLANES:
                self._plane_maps.pop(next(iter(self._plane_maps)))
        self._plane_maps[key] = hit
        return hit

    def _coarse_size(self) -> tuple[int, int]:
        """(hc, wc) of the coarse grid: ``(hc - 1) * _COARSE >= h`` and ``(wc - 1) * _COARSE >= w``, since
        ``_upsample`` fills ``_COARSE`` pixels per cell from each grid point on (an output of 8k + 1 pixels needs
        the cell beyond its last pixel)."""
        w, h = self.output_size
        return math.ceil(h / _COARSE) + 1, math.ceil(w / _COARSE) + 1

    def _coarse_grid(self, dtype: torch.dtype) -> torch.Tensor:
        """Output pixels (hc * wc, 3) homogeneous of a grid every ``_COARSE`` pixels from (0, 0), covering the
        output (its last row and column lie beyond it), cached."""
        key = ("coarse", dtype)
        if key not in self._rays:
            hc, wc = self._coarse_size()
            yy, xx = torch.meshgrid(torch.arange(hc, dtype=torch.float64) * _COARSE,
                                    torch.arange(wc, dtype=torch.float64) * _COARSE, indexing="ij")
            qc = torch.stack([xx.reshape(-1), yy.reshape(-1), torch.ones(hc * wc, dtype=torch.float64)], 1)
            self._rays[key] = qc.to(dtype)
        return self._rays[key]

    def _upsample(self, a: torch.Tensor) -> torch.Tensor:
        """Bilinear interpolation of values (hc, wc, k) on the coarse grid to every output pixel, (Ht * Wt, k)."""
        w, h = self.output_size
        hc, wc, k = a.shape
        f = (torch.arange(_COARSE, dtype=a.dtype) / _COARSE)[:, None]
        cols = torch.lerp(a[:, :-1, None], a[:, 1:, None], f).reshape(hc, (wc - 1) * _COARSE, k)[:, :w]
        rows = torch.lerp(cols[:-1, None], cols[1:, None], f[:, :, None]).reshape((hc - 1) * _COARSE, w, k)
        return rows[:h].reshape(-1, k)

    def _distort_coarse(self, undist: torch.Tensor, ok: torch.Tensor, H_inv: torch.Tensor, front_c: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Distorted RGB pixels (Ht, Wt, 2) of undistorted ones (N, 2, finite where ``ok``) and where they are
        seen: the lens displacement on a coarse grid, interpolated (exact next to grid points the lens model
        does not cover, or whose point is not in front of both cameras, ``front_c`` (hc * wc,): across the line
        where the plane meets the RGB camera's centre plane H⁻¹ jumps from one side of the image to the other)."""
        cam = self.calibration.rgb
        w, h = self.output_size
        c = torch.as_tensor(cam.K[:2, 2], dtype=undist.dtype)
        if w < 3 * _COARSE or h < 3 * _COARSE:
            ok = self._radial_ok(undist, ok)
            pts = distort_pixels(torch.where(ok[:, None], undist, c), cam)
            return pts.reshape(h, w, 2), (ok & torch.isfinite(pts).all(dim=-1)).reshape(h, w)
        qc = self._coarse_grid(undist.dtype)
        hc, wc = self._coarse_size()
        hom = qc @ H_inv.T
        uc = hom[:, :2] / hom[:, 2:]
        # not interpolated from: grid points behind a camera, or far outside the RGB image (H⁻¹ stretches fast there)
        wr, hr = cam.image_size
        m = 0.25 * max(wr, hr)
        near_img = (uc[:, 0] > -m) & (uc[:, 0] < wr - 1 + m) & (uc[:, 1] > -m) & (uc[:, 1] < hr - 1 + m)
        okc = self._radial_ok(uc, (hom[:, 2].abs() > 1e-12) & front_c & near_img)
        dc = distort_pixels(torch.where(okc[:, None], uc, c), cam) - uc
        okc = okc & torch.isfinite(dc).all(dim=-1)
        # the radius over the whole output: the coarse one plus what a cell spans, generously
        K = torch.as_tensor(cam.K, dtype=undist.dtype)
        rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)
        all_ok = bool(okc.all())
        if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:
            ok = self._radial_ok(undist, ok)
        dc = torch.where(okc[:, None], dc, torch.zeros_like(dc)).reshape(hc, wc, 2)
        pts = undist + self._upsample(dc)
        if not all_ok:
            near_bad = self._upsample((~okc).to(undist.dtype).reshape(hc, wc, 1))[:, 0] > 1e-6
            exact = ok & near_bad
            if bool(exact.any()):
                pts[exact] = distort_pixels(undist[exact], cam)
                ok = ok & torch.isfinite(pts).all(dim=-1)
        return pts.reshape(h, w, 2), ok.reshape(h, w)

    def _depth_rays(self, size: tuple[int, int], scale: tuple[float, float]) -> torch.Tensor:
        """RGB rays (x, y, 1) through every pixel of a depth image of ``size`` at ``scale``, (Hd, Wd, 3)."""
        key = ("depth", size, scale)
        if key not in self._rays:
            w, h = size
            uu, vv = np.meshgrid((np.arange(w) + 0.5) / scale[0] - 0.5, (np.arange(h) + 0.5) / scale[1] - 0.5)
            xy = self.calibration.rgb.undistort_points(np.stack([uu.ravel(), vv.ravel()], 1), to_normalized=True)
            rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], 1).reshape(h, w, 3)
            self._rays[key] = torch.from_numpy(rays.astype(np.float32))
        return self._rays[key]

    def _depth_map(self, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The RGB map of a depth image (metres, registered to ``depth_camera``); float32 like a plane's."""
        if depth.ndim != 2:
            raise GeometryError(f"a depth image must have shape (H, W), got {tuple(depth.shape)}")
        f32 = torch.float32
        R, t = (x.to(f32) for x in self._extrinsics("per-pixel depth"))
        cam = self.camera(self.depth_camera)
        size = (depth.shape[1], depth.shape[0])
        try:
            sc = input_scale(size, cam.image_size)
        except WarpInputError as e:
            raise GeometryError(f"depth image: {e}") from None
        s = torch.tensor(sc, dtype=f32)
        depth = depth.to(f32)
        K_rgb = torch.as_tensor(self.calibration.rgb.K, dtype=f32)
        _, rays_t = self._out_rays(f32)
        if self.depth_camera == "rgb":
            def to_depth_px(X: torch.Tensor) -> torch.Tensor:
                uv = (X / X[:, 2:].clamp(min=1e-9)) @ K_rgb.T
                return (distort_pixels(uv[:, :2], self.calibration.rgb) + 0.5) * s - 0.5

            K_t = torch.as_tensor(self.calibration.thermal.K, dtype=f32)
            X, ok = points_from_rgb_depth(depth, self._depth_rays(size, sc).to(f32), rays_t, K_t, R, t,
                                          self.output_size, to_depth_px, tolerance=self.depth_tolerance)
        else:
            pts, lens_ok = self._base_maps()["thermal"]
            z, has = sample_depth(depth, ((pts.reshape(-1, 2).to(f32) + 0.5) * s - 0.5), self.depth_tolerance)
            if self._density is None:
                self._density = self.source_density("rgb")
            X, ok = points_from_thermal_depth(z, has & lens_ok.reshape(-1), rays_t, K_rgb, R, t,
                                              self.calibration.rgb.image_size, self._density,
                                              tolerance=self.depth_tolerance)
        undist = (X / X[:, 2:].clamp(min=1e-9)) @ K_rgb.T
        return self._finish_rgb(undist[:, :2], ok)

    def _rgb_maps(self, plane: Any, depth: Any, n: int) -> list[tuple[torch.Tensor, torch.Tensor]] | None:
        """Per-sample RGB maps (one, or one per batch element), or None for the fixed geometry."""
        plane = plane if plane is not None else self.plane
        if depth is not None:
            return [self._depth_map(_depth_tensor(d, self.depth_scale)) for d in _per_item(depth, n, "depth")]
        if self.depth is not None and plane is None:
            return [self._depth_map(self.depth)]
        if plane is None:
            return None
        return [self._plane_map(as_plane(p)) for p in _per_item(plane, n, "plane")]

    def rgb_sample_points(self, *, plane: PlaneLike | None = None, depth: Any = None
                          ) -> tuple[torch.Tensor, torch.Tensor]:
        """Full-resolution distorted RGB pixel each output pixel samples (Ht, Wt, 2) and where it is seen
        (Ht, Wt) bool, for a plane or a depth image (default: this warp's own geometry)."""
        maps = self._rgb_maps(plane, depth, 1)
        if maps is None:
            pts, ok = self._base_maps()["rgb"]
            return pts.clone(), ok.clone()
        return maps[0][0].clone(), maps[0][1].clone()

    # --- applying it ---------------------------------------------------------------------------------------
    def _scale(self, camera: str, size: tuple[int, int], scale: float | tuple[float, float] | None, *,
               images: bool = True):
        # thermal images: the calibrated size or an exact integer reduction of it (input_scale's reduced_only);
        # label images may be drawn at any scale of either camera's frame
        return input_scale(size, self.camera(camera).image_size, scale,
                           reduced_only=images and camera == "thermal")

    def forward(self, rgb: torch.Tensor, thermal: torch.Tensor, *, rgb_scale: float | tuple[float, float] | None = None,
                thermal_scale: float | tuple[float, float] | None = None, return_valid: bool = False,
                plane: Any = None, depth: Any = None) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Warp a batch.

        Args:
            rgb: ``(B, 3, Hr, Wr)`` floating; full resolution or decoded at reduced scale.
            thermal: ``(B, 1, Ht_in, Wt_in)`` floating, same dtype and device as ``rgb``; the calibrated size or
                an exact integer reduction of it (1/2, 1/3, 1/4, ...), else ``WarpInputError``.
            rgb_scale / thermal_scale: the input's scale relative to the calibrated image (e.g. 0.25 for
                a 1/4 JPEG decode); by default inferred from the input size (see ``input_scale``).
            return_valid: also return the ``(B, 1, Ht, Wt)`` bool mask of output pixels both cameras see.
            plane: this call's scene plane (a ``Plane``, ``(normal, distance_m)``, or one per batch element)
                instead of the warp's: the RGB grid of ``H(n, d)`` is built for it (the thermal grid is cached).
            depth: this call's depth image (``(Hd, Wd)`` metres / uint16 millimetres / a file, or one per batch
                element), registered to ``depth_camera``; pixels without depth or occluded are not valid.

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
        maps = self._rgb_maps(plane, depth, rgb.shape[0])
        out, valid = [], None
        for name, x, scale in (("rgb", rgb, rgb_scale), ("thermal", thermal, thermal_scale)):
            size = (x.shape[-1], x.shape[-2])
            sc = self._scale(name, size, scale)
            if name == "rgb" and maps is not None:
                hits = [_grid_from_map_fast(*m, size, sc, x.device, x.dtype) for m in maps]
                grid, ok = torch.cat([g for g, _ in hits]), torch.stack([o for _, o in hits])
            else:
                grid, ok = self._grid(name, size, sc, x.device, x.dtype)
                ok = ok[None]
            out.append(F.grid_sample(x, grid.expand(x.shape[0], -1, -1, -1), mode="bilinear",
                                     padding_mode="zeros", align_corners=True))
            valid = ok if valid is None else valid & ok
        image = torch.cat(out, dim=1)
        if not return_valid:
            return image
        assert valid is not None
        return image, valid[:, None].expand(image.shape[0], 1, -1, -1)

    def valid_mask(self, rgb_size: tuple[int, int] | None = None, thermal_size: tuple[int, int] | None = None, *,
                   rgb_scale: float | tuple[float, float] | None = None,
                   thermal_scale: float | tuple[float, float] | None = None,
                   device: torch.device | str | None = None, plane: Any = None, depth: Any = None) -> torch.Tensor:
        """Output pixels both cameras see, ``(1, 1, Ht, Wt)`` bool, for inputs of the given (w, h) sizes
        (default: the calibrated full sizes) and one plane or depth image (default: the warp's geometry)."""
        dev = torch.device(device) if device is not None else torch.device("cpu")
        maps = self._rgb_maps(plane, depth, 1)
        valid = None
        for name, size, scale in (("rgb", rgb_size, rgb_scale), ("thermal", thermal_size, thermal_scale)):
            size = tuple(size) if size is not None else self.camera(name).image_size
            sc = self._scale(name, size, scale)
            if name == "rgb" and maps is not None:
                ok = _grid_from_map(*maps[0], size, sc, dev, torch.float64)[1]
            else:
                ok = self._grid(name, size, sc, dev, torch.float64)[1]
            valid = ok if valid is None else valid & ok
        assert valid is not None
        return valid[None, None]

    def warp_labels(self, labels: torch.Tensor | np.ndarray, camera: str = "thermal", *,
                    scale: float | tuple[float, float] | None = None, fill: int = 255, plane: Any = None,
                    depth: Any = None) -> torch.Tensor:
        """Nearest-neighbour warp of an integer label image drawn in ``camera``'s (distorted) image.

        Args:
            labels: ``(H, W)`` or ``(B, H, W)`` integer labels (any integer dtype, numpy or torch).
            camera: the frame the labels were drawn in: ``"thermal"`` or ``"rgb"``.
            scale: the label image's scale relative to the calibrated image (inferred from its size).
            fill: value for output pixels the camera does not see.
            plane, depth: the sample's geometry for labels drawn in the RGB frame (as in ``forward``).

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
        maps = self._rgb_maps(plane, depth, 1) if camera == "rgb" else None
        cpu = torch.device("cpu")
        if maps is None:  # the fixed plane: the nearest-pixel index is cached like the grids
            key = ("labels", camera, (w, h), sc)
            hit = self._grids.get(key)
            if hit is None:
                grid, _ = self._grid(camera, (w, h), sc, cpu, torch.float64)
                hit = self._grids[key] = _nearest_index(grid, w, h, self._base_maps()[camera][1])
        else:
            grid, _ = _grid_from_map(*maps[0], (w, h), sc, cpu, torch.float64)
            hit = _nearest_index(grid, w, h, maps[0][1])
        flat, seen = hit[0].to(t.device), hit[1].to(t.device)
        src = t.reshape(*t.shape[:-2], -1).to(torch.int64)
        out = src[..., flat]
        return torch.where(seen, out, torch.full_like(out, fill))

    # --- pickling: keep workers' copies small and let them rebuild their own caches --------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_base"] = None
        state["_grids"] = {}
        state.update(_plane_maps={}, _rays={}, _limits={}, _density=None)
        return state

    def extra_repr(self) -> str:
        w, h = self.output_size
        return f"output={w}x{h}, distance_m={self.distance_m}, calibration={self.calibration.geometry_hash()}"


def _nearest_index(grid: torch.Tensor, w: int, h: int, lens_ok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For a ``(1, Ht, Wt, 2)`` float64 grid over a ``w x h`` input: each output pixel's nearest input pixel as a
    flat index ``(Ht, Wt)`` int64 (clamped) and whether the input sees it ``(Ht, Wt)`` bool."""
    uv = (grid[0] + 1.0) * torch.tensor([(w - 1) / 2, (h - 1) / 2], dtype=torch.float64)
    # OpenCV convention: pixel i covers [i - 0.5, i + 0.5)
    ix = torch.floor(uv[..., 0] + 0.5)
    iy = torch.floor(uv[..., 1] + 0.5)
    seen = (ix >= 0) & (ix <= w - 1) & (iy >= 0) & (iy <= h - 1) & lens_ok
    flat = (iy.clamp(0, h - 1) * w + ix.clamp(0, w - 1)).to(torch.int64)
    return flat, seen
