"""Synthetic scenes with per-sample geometry and exact truth: drone views of flat ground, two-plane depth scenes.

Built on a ``SyntheticRig`` (``rgbt.synthetic.make_rig``: its cameras and rig pose, public attributes only).

- :func:`ground_scene`: a carpet of large AprilTags on flat ground seen from ``altitude_m`` (8-40 m) with a
  gimbal pitch of -30 ... -90 degrees (and any roll / yaw); :func:`write_ground_scene` writes the pair with
  DJI XMP (``drone-dji:RelativeAltitude``, ``GimbalPitchDegree``, ... in DJI's namespace, names and signs) in
  both image files, so :func:`rgbt.io.xmp.read_drone_metadata` and ``RGBTDataset(geometry="metadata")`` read
  the scene's geometry back the way they read a real DJI file.
- :func:`two_plane_scene`: a tagged wall and a nearer tagged panel in front of it (a handheld, vehicle or
  RGB-D + thermal rig), with the depth image registered to the RGB camera (uint16 millimetres, RealSense
  convention) written by :func:`write_two_plane_scene`.

Images are ray cast per sub-sample through the exact inverse lens model onto the planes (nearest plane wins);
the tag texture is analytic (no texture image, so a 100 m carpet costs nothing) and fades to its mean where
one sub-sample covers more than half a tag cell, which keeps far rows free of aliasing. The pose is built here
from first principles (forward / right / down axes), independently of :mod:`rgbt.planes`, so a test comparing
the two catches a sign error in either.

Truth: every tag corner and centre visible and unoccluded in both cameras, with its exact distorted pixel in
each (``rgb_uv``, ``thermal_uv``) and its plane (``plane_index``). :func:`warp_errors` turns any
warp's RGB sampling map into per-point errors in output (undistorted thermal) pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.board.render import tag_cells
from rgbt.io.xmp import dji_xmp_packet, jpeg_with_xmp, png_with_xmp
from rgbt.synthetic import SyntheticRig
from rgbt.synthetic_raster import block_mean, subsample_rays
from rgbt.utils import bilinear

__all__ = [
    "GroundScene",
    "ScenePlane",
    "covisible",
    "gimbal_camera_axes",
    "ground_scene",
    "warp_errors",
    "two_plane_scene",
    "write_ground_scene",
    "write_two_plane_scene",
]

_FAMILY = "tag36h11"
_N_IDS = 587


@dataclass(frozen=True)
class ScenePlane:
    """A textured plane in the RGB camera frame: points ``origin + a e1 + b e2``; normal ``n`` with
    ``n · X = distance_m`` (pointing away from the camera). ``extent = (a0, a1, b0, b1)`` metres or None."""

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    tag_size_m: float
    gap_m: float
    extent: tuple[float, float, float, float] | None = None
    first_id: int = 0
    shade: float = 0.5  # the plane's base brightness (both cameras)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.e1, self.e2)
        n = n / np.linalg.norm(n)
        return n if n @ self.origin > 0 else -n

    @property
    def distance_m(self) -> float:
        return float(self.normal @ self.origin)

    def to_camera(self, R: np.ndarray, t: np.ndarray) -> ScenePlane:
        """The same plane in a frame with ``X' = R X + t``."""
        return ScenePlane(R @ self.origin + t, R @ self.e1, R @ self.e2, self.tag_size_m, self.gap_m, self.extent,
                          self.first_id, self.shade)


@dataclass
class GroundScene:
    """One synthetic pair with its geometry. Images are None when rendered with ``render=False``."""

    planes: list[ScenePlane]
    rgb_uv: np.ndarray  # (N, 2) exact distorted RGB pixels of tag corners/centres seen by both cameras
    thermal_uv: np.ndarray  # (N, 2)
    plane_index: np.ndarray  # (N,)
    rgb: np.ndarray | None = None  # (H, W, 3) uint8
    thermal: np.ndarray | None = None  # (h, w) uint8
    depth_mm: np.ndarray | None = None  # (H, W) uint16, registered to the RGB camera, 0 = none
    thermal_depth_mm: np.ndarray | None = None  # (h, w) uint16, registered to the thermal camera (raw frame)
    xmp: dict[str, Any] = field(default_factory=dict)  # DJI XMP values (ground scenes)
    pose: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- poses
def gimbal_camera_axes(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """``R_world<-camera`` (3, 3), NED world, OpenCV camera axes, from DJI's gimbal angles, by construction:
    the optical axis (camera z) points ``pitch`` below/above the horizon towards ``yaw`` (from north); roll
    turns the camera's right axis (x) towards down by ``roll`` about the optical axis."""
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    forward = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
    right0 = np.array([-math.sin(y), math.cos(y), 0.0])
    down0 = np.cross(forward, right0)
    right = math.cos(r) * right0 + math.sin(r) * down0
    down = -math.sin(r) * right0 + math.cos(r) * down0
    return np.stack([right, down, forward], axis=1)


# ---------------------------------------------------------------------------------------------- ray casting
def _cells() -> np.ndarray:
    cells = [tag_cells(_FAMILY, 1, i) for i in range(_N_IDS)]
    return np.stack(cells)  # (587, 8, 8) bool, True = black


_CELLS: list[np.ndarray] = []


def _tag_bits() -> np.ndarray:
    if not _CELLS:
        _CELLS.append(_cells())
    return _CELLS[0]


def _hit(plane: ScenePlane, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray depth (z, inf where missed) and plane coordinates (a, b) for rays (..., 3) with z = 1."""
    n = plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = plane.distance_m / (rays @ n)
    P = lam[..., None] * rays - plane.origin
    a, b = P @ plane.e1, P @ plane.e2
    ok = np.isfinite(lam) & (lam > 0)
    if plane.extent is not None:
        a0, a1, b0, b1 = plane.extent
        ok &= (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)
    return np.where(ok, lam, np.inf), a, b


def _albedo(plane: ScenePlane, a: np.ndarray, b: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Tag carpet: black tag cells on a light ground, fading to the mean where a sample covers > 1/2 cell."""
    pitch = plane.tag_size_m + plane.gap_m
    i, j = np.floor(b / pitch), np.floor(a / pitch)
    la, lb = a - j * pitch, b - i * pitch
    bits = _tag_bits()
    n = bits.shape[1]
    cell = plane.tag_size_m / n
    in_tag = (la < plane.tag_size_m) & (lb < plane.tag_size_m)
    bx = np.clip((la / cell).astype(np.int64), 0, n - 1)
    by = np.clip((lb / cell).astype(np.int64), 0, n - 1)
    ids = (plane.first_id + (i.astype(np.int64) * 37 + j.astype(np.int64) * 11)) % _N_IDS
    black = in_tag & bits[ids, by, bx]
    alb = np.where(black, 0.08, 0.85)
    mean = 0.85 - 0.77 * 0.45 * (plane.tag_size_m / pitch) ** 2
    fade = np.clip(footprint * 2.0 / cell - 1.0, 0.0, 1.0)
    return alb * (1 - fade) + mean * fade


_RAYS: dict[tuple[Any, ...], np.ndarray] = {}


def _rays(cam: Any, ss: int) -> np.ndarray:
    """Rays (x, y, 1) of every sub-sample of ``cam``, (H*ss, W*ss, 3); the last few cameras' are cached."""
    key = (cam.image_size, cam.model, cam.K.tobytes(), np.asarray(cam.dist_coeffs).tobytes(), ss)
    if key not in _RAYS:
        while len(_RAYS) >= 4:
            _RAYS.pop(next(iter(_RAYS)))
        _RAYS[key] = _compute_rays(cam, ss)
    return _RAYS[key]


def _compute_rays(cam: Any, ss: int) -> np.ndarray:
    x, y = subsample_rays(cam, ss)
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _cast(planes: list[ScenePlane], cam: Any, ss: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sub-sample: albedo, Z depth (inf where no plane) and plane index (-1), each (H*ss, W*ss)."""
    rays = _rays(cam, ss)
    depth = np.full(rays.shape[:2], np.inf)
    alb = np.full(rays.shape[:2], 0.5)
    index = np.full(rays.shape[:2], -1)
    f = float(cam.K[0, 0]) * ss
    for k, pl in enumerate(planes):
        lam, a, b = _hit(pl, rays)
        near = lam < depth
        norm = np.linalg.norm(rays, axis=-1)
        footprint = lam * norm / f  # metres per sub-sample across the ray ...
        obliq = np.abs(rays @ pl.normal / norm).clip(0.05, 1.0)  # ... and along the plane
        tex = _albedo(pl, a, b, np.where(near, footprint / obliq, 0.0)) * (0.6 + 0.8 * pl.shade)
        alb = np.where(near, tex, alb)
        depth = np.where(near, lam, depth)
        index = np.where(near, k, index)
    return alb, depth, index


def _render(rig: SyntheticRig, planes: list[ScenePlane], rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """(rgb uint8 (H, W, 3), thermal uint8 (h, w), RGB Z depth in metres (H, W), inf where no plane).

    One ray per RGB pixel (its tags are many pixels wide; far rows fade), 2x2 per thermal pixel."""
    alb, depth, _ = _cast(planes, rig.rgb, 1)
    tint = np.array([0.95, 1.0, 0.9])
    rgb = cv2.GaussianBlur((alb[..., None] * tint).astype(np.float32), (0, 0), 0.6) * 255
    rgb = np.clip(rgb + rng.normal(0, 2.0, rgb.shape), 0, 255).astype(np.uint8)
    th_planes = [p.to_camera(rig.R, rig.t) for p in planes]
    alb_t, _, _ = _cast(th_planes, rig.thermal, 2)
    temp = 0.25 + 0.55 * (1.0 - block_mean(alb_t, 2))  # tags (dark paint) read warm: inverted polarity
    h, w = temp.shape
    yy, xx = np.mgrid[0:h, 0:w]
    temp = temp * (1 - 0.1 * (((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)))
    th = cv2.GaussianBlur(temp.astype(np.float32), (0, 0), 1.0) * 255
    th = np.clip(th + rng.normal(0, 2.5, th.shape), 0, 255).astype(np.uint8)
    return rgb, th, depth


# ---------------------------------------------------------------------------------------------- truth
def _visible(planes: list[ScenePlane], k: int, X: np.ndarray, cam: Any, border: float = 4.0) -> tuple[np.ndarray, ...]:
    """Pixels of points ``X`` (N, 3) on plane ``k`` (camera frame) and whether the camera sees them unoccluded."""
    z = X[:, 2]
    uv = cam.project(X)
    w, h = cam.image_size
    ok = ((z > 0) & (uv[:, 0] >= border) & (uv[:, 0] <= w - 1 - border)
          & (uv[:, 1] >= border) & (uv[:, 1] <= h - 1 - border))
    back = cam.undistort_points(uv, to_normalized=True)
    ok &= np.linalg.norm(back - X[:, :2] / np.where(z > 0, z, 1)[:, None], axis=1) < 1e-6
    rays = X / np.where(z > 0, z, 1)[:, None]
    for j, pl in enumerate(planes):
        if j != k:
            lam, _, _ = _hit(pl, rays)
            ok &= ~(lam < z * (1 - 1e-9))
    return uv, ok


def _truth(rig: SyntheticRig, planes: list[ScenePlane]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    th_planes = [p.to_camera(rig.R, rig.t) for p in planes]
    rays_t = _rays(rig.thermal, 1)[::4, ::4]
    out_r, out_t, out_k = [], [], []
    for k, (pl, pl_t) in enumerate(zip(planes, th_planes, strict=True)):
        lam, a, b = _hit(pl_t, rays_t)
        seen = np.isfinite(lam)
        if not seen.any():
            continue
        pitch = pl.tag_size_m + pl.gap_m
        cells = np.unique(np.stack([np.floor(a[seen] / pitch), np.floor(b[seen] / pitch)], 1), axis=0)
        T = pl.tag_size_m
        offs = np.array([[0, 0], [T, 0], [T, T], [0, T], [T / 2, T / 2]])
        ab = (cells[:, None, :] * pitch + offs[None]).reshape(-1, 2)
        X = pl.origin + ab[:, :1] * pl.e1 + ab[:, 1:] * pl.e2
        if pl.extent is not None:
            a0, a1, b0, b1 = pl.extent
            X = X[(ab[:, 0] >= a0) & (ab[:, 0] <= a1) & (ab[:, 1] >= b0) & (ab[:, 1] <= b1)]
        uv_r, ok_r = _visible(planes, k, X, rig.rgb)
        uv_t, ok_t = _visible(th_planes, k, X @ rig.R.T + rig.t, rig.thermal)
        keep = ok_r & ok_t
        out_r.append(uv_r[keep])
        out_t.append(uv_t[keep])
        out_k.append(np.full(int(keep.sum()), k))
    if not out_r:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
    return np.concatenate(out_r), np.concatenate(out_t), np.concatenate(out_k)


def covisible(rig: SyntheticRig, planes: list[ScenePlane]) -> np.ndarray:
    """Output pixels (undistorted thermal frame, (h, w) bool) whose surface point the RGB camera sees too:
    a plane hit, in front of both cameras, inside the RGB image and not hidden there by a nearer plane."""
    w, h = rig.thermal.image_size
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(rig.thermal.K).T
    th_planes = [p.to_camera(rig.R, rig.t) for p in planes]
    depth = np.full((h, w), np.inf)
    for pl in th_planes:
        depth = np.minimum(depth, _hit(pl, rays)[0])
    seen = np.isfinite(depth)
    X = ((np.where(seen, depth, 1.0)[..., None] * rays - rig.t) @ rig.R).reshape(-1, 3)
    z = X[:, 2]
    ok = seen.reshape(-1) & (z > 0)
    r_rays = X / np.where(ok, z, 1.0)[:, None]
    nearest = np.full(len(X), np.inf)
    for pl in planes:
        nearest = np.minimum(nearest, _hit(pl, r_rays)[0])
    ok &= z <= nearest * (1 + 1e-6)
    uv = rig.rgb.project(np.where(ok[:, None], X, [0.0, 0.0, 1.0]))
    W, H = rig.rgb.image_size
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    return ok.reshape(h, w)


def warp_errors(rig: SyntheticRig, scene: GroundScene, rgb_map: np.ndarray,
                        valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per truth point: where the RGB content lands in the output minus where the thermal content is.

    Args:
        rgb_map: ``(Ht, Wt, 2)`` the full-resolution distorted RGB pixel each output pixel samples
            (``RGBTWarp.rgb_sample_points``), ``valid`` ``(Ht, Wt)`` where it is seen.

    Returns:
        ``(errors (M, 2) output pixels, index (M,) of the truth points used)``: points whose four surrounding
        output pixels are all valid. The RGB-pixel error is carried into output pixels through the local
        Jacobian of the point's true plane map.
    """
    q = rig.thermal.undistort_points(scene.thermal_uv)
    w, h = rig.thermal.image_size
    x0, y0 = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 < w - 1) & (y0 < h - 1)
    x0c, y0c = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    ok = inside & valid[y0c, x0c] & valid[y0c + 1, x0c] & valid[y0c, x0c + 1] & valid[y0c + 1, x0c + 1]
    idx = np.nonzero(ok)[0]
    q = q[idx]
    pred = np.stack([bilinear(rgb_map[..., c], q[:, 0], q[:, 1]) for c in (0, 1)], axis=1)
    th_planes = [p.to_camera(rig.R, rig.t) for p in scene.planes]
    K_inv = np.linalg.inv(rig.thermal.K)

    def true_map(qq: np.ndarray, k: np.ndarray) -> np.ndarray:
        rays = np.concatenate([qq, np.ones((len(qq), 1))], 1) @ K_inv.T
        out = np.zeros((len(qq), 2))
        for j, pl in enumerate(th_planes):
            sel = k == j
            lam = pl.distance_m / (rays[sel] @ pl.normal)
            out[sel] = rig.rgb.project((lam[:, None] * rays[sel] - rig.t) @ rig.R)
        return out

    k = scene.plane_index[idx]
    e = 0.5
    J = np.stack([(true_map(q + [e, 0], k) - true_map(q - [e, 0], k)) / (2 * e),
                  (true_map(q + [0, e], k) - true_map(q - [0, e], k)) / (2 * e)], axis=2)  # (M, 2, 2)
    err = np.linalg.solve(J, (scene.rgb_uv[idx] - pred)[..., None])[..., 0]
    return err, idx


# ---------------------------------------------------------------------------------------------- scenes
def ground_scene(rig: SyntheticRig, altitude_m: float, pitch_deg: float, roll_deg: float = 0.0,
                 yaw_deg: float = 0.0, *, seed: int = 0, tag_size_m: float | None = None, lrf: bool = False,
                 render: bool = True) -> GroundScene:
    """Flat ground covered by tags, seen from ``altitude_m`` above it with DJI gimbal angles (degrees).

    ``tag_size_m`` defaults to ``0.12 * altitude_m`` (large tags: ~10-25 thermal pixels). ``scene.xmp`` holds the
    DJI XMP values to write (``lrf=True`` adds a laser range to the point under the optical axis).
    """
    rng = np.random.default_rng(seed)
    R_wc = gimbal_camera_axes(yaw_deg, pitch_deg, roll_deg)
    T = tag_size_m or round(0.12 * altitude_m, 2)
    shift = rng.uniform(0, T * 1.4, 2)
    origin = R_wc.T @ np.array([shift[0], shift[1], altitude_m])
    plane = ScenePlane(origin, R_wc.T @ np.array([1.0, 0, 0]), R_wc.T @ np.array([0, 1.0, 0]), T, 0.4 * T,
                       shade=0.5)
    rgb_uv, th_uv, k = _truth(rig, [plane])
    xmp = {"AbsoluteAltitude": 100.0 + altitude_m, "RelativeAltitude": altitude_m,
           "GimbalRollDegree": roll_deg, "GimbalYawDegree": yaw_deg, "GimbalPitchDegree": pitch_deg,
           "FlightRollDegree": float(rng.uniform(-3, 3)), "FlightYawDegree": yaw_deg + float(rng.uniform(-5, 5)),
           "FlightPitchDegree": float(rng.uniform(-3, 3))}
    if lrf:
        lam = plane.distance_m / plane.normal[2]
        xmp.update(LRFStatus="Normal", LRFTargetDistance=lam)
    scene = GroundScene([plane], rgb_uv, th_uv, k, xmp=xmp,
                        pose={"altitude_m": altitude_m, "pitch_deg": pitch_deg, "roll_deg": roll_deg,
                              "yaw_deg": yaw_deg})
    if render:
        scene.rgb, scene.thermal, _ = _render(rig, [plane], rng)
    return scene


def two_plane_scene(rig: SyntheticRig, near_m: float = 2.5, far_m: float = 15.0, *, seed: int = 0,
                    render: bool = True) -> GroundScene:
    """A tagged wall ``far_m`` away (tilted 20 degrees) and a tagged panel ``near_m`` away covering the middle of
    the view, with depth images (uint16 mm) registered to the RGB and to the thermal camera (always made; the
    images only with ``render``)."""
    rng = np.random.default_rng(seed)
    tilt = math.radians(20.0)
    e1 = np.array([math.cos(tilt), 0.0, math.sin(tilt)])
    wall = ScenePlane(np.array([0.0, 0.0, far_m]), e1, np.array([0.0, 1.0, 0.0]),
                      round(far_m * 0.09, 2), round(far_m * 0.03, 2), shade=0.3)
    side = rng.choice([-1.0, 1.0])
    half_w = near_m * rig.thermal.image_size[0] / rig.thermal.K[0, 0] / 2
    pe1 = np.array([math.cos(0.3), 0.0, -math.sin(0.3) * side])
    panel = ScenePlane(np.array([-0.5 * half_w, -near_m, near_m]), pe1, np.array([0.0, 1.0, 0.0]),
                       round(near_m * 0.09, 3), round(near_m * 0.03, 3), extent=(0.0, half_w, 0.0, 3 * near_m),
                       first_id=300, shade=0.7)
    planes = [wall, panel]
    rgb_uv, th_uv, k = _truth(rig, planes)
    scene = GroundScene(planes, rgb_uv, th_uv, k, pose={"near_m": near_m, "far_m": far_m})
    if render:
        scene.rgb, scene.thermal, depth = _render(rig, planes, rng)
    else:
        depth = _cast(planes, rig.rgb, 1)[1]
    scene.depth_mm = _millimetres(depth)
    scene.thermal_depth_mm = _millimetres(_cast([p.to_camera(rig.R, rig.t) for p in planes], rig.thermal, 1)[1])
    return scene


def _millimetres(depth_m: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(depth_m), np.round(depth_m * 1000), 0).clip(0, 65535).astype(np.uint16)


# ---------------------------------------------------------------------------------------------- files
def _encode(ext: str, img: np.ndarray, quality: int = 95) -> bytes:
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(ext, arr, [cv2.IMWRITE_JPEG_QUALITY, quality] if ext == ".jpg" else [])
    if not ok:
        raise OSError(f"cannot encode {ext}")
    return buf.tobytes()


def write_ground_scene(scene: GroundScene, rgb_path: str | Path, thermal_path: str | Path, *,
                       xmp_in: tuple[str, ...] = ("rgb", "thermal"), model: str = "SYNTHETIC-RGBT") -> None:
    """Write the pair (RGB JPEG, thermal PNG or JPEG by suffix) with DJI XMP in the files named by ``xmp_in``."""
    if scene.rgb is None or scene.thermal is None:
        raise ValueError("the scene was made with render=False")
    packet = dji_xmp_packet(scene.xmp, model=model)
    for name, img, path in (("rgb", scene.rgb, Path(rgb_path)), ("thermal", scene.thermal, Path(thermal_path))):
        ext = ".png" if path.suffix.lower() == ".png" else ".jpg"
        data = _encode(ext, img)
        if name in xmp_in:
            data = png_with_xmp(data, packet) if ext == ".png" else jpeg_with_xmp(data, packet)
        path.write_bytes(data)


def write_two_plane_scene(scene: GroundScene, rgb_path: str | Path, thermal_path: str | Path,
                          depth_path: str | Path) -> None:
    """Write the RGB JPEG, thermal PNG and the RGB-registered depth as a uint16 millimetre PNG."""
    if scene.rgb is None or scene.thermal is None or scene.depth_mm is None:
        raise ValueError("the scene was made with render=False")
    Path(rgb_path).write_bytes(_encode(".jpg", scene.rgb))
    Path(thermal_path).write_bytes(_encode(".png", scene.thermal))
    Path(depth_path).write_bytes(_encode(".png", scene.depth_mm))
