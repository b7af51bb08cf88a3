"""A synthetic RGB + thermal rig with exact ground truth: the demo data and the tests' reference.

Two distorted pinhole cameras with a known relative pose (``X_thermal = R @ X_rgb + t``) look at an
AprilTag board 1–3 m away at varied tilts and positions (reaching the corners of both frames), and at
far-field facades 20–50 m away carrying large tags. Images are rendered by ray casting every pixel
through the exact inverse of the lens model onto the board plane, so the true pixel of every tag
corner is known to numerical precision (OpenCV's pixel convention).

The thermal camera is made hard on purpose: strong barrel distortion, optical blur, noise, a
non-uniform background, uneven board temperature and the inverted polarity of vinyl tags on a metal
plate (high-emissivity vinyl reads warm/bright, the metal reflects the cold sky and reads dark).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from rgbt.board import Board, pattern_valid_keys
from rgbt.calibration import CameraModel, Extrinsics, Homography, RigCalibration, homography_from_extrinsics
from rgbt.errors import DatasetError
from rgbt.synthetic_raster import (
    block_mean,
    blur,
    bricks,
    keep_recent,
    read_only,
    smooth_noise,
    subsample_rays,
    vignetting,
)
from rgbt.utils import read_json_file

__all__ = [
    "SyntheticRig",
    "SyntheticView",
    "make_rig",
    "generate_dataset",
    "load_ground_truth",
    "rotation_matrix",
]

GROUND_TRUTH_SCHEMA = "rgbt.synthetic-truth/1"
RENDER_BAND_ROWS = 32  # sub-sample rows the shading works on at a time (SyntheticRig._rows)
TEXTURE_CACHE_BYTES = 256 * 2**20  # board textures kept for later renders (least recently used go first)
_TEXTURES: OrderedDict[tuple[str, int], tuple[np.ndarray, float]] = OrderedDict()


def rotation_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation Rz @ Ry @ Rx from angles in radians, (3, 3)."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass
class SyntheticView:
    """One rendered RGB + thermal pair with the true pixels of every fully visible tag.

    ``rgb_points`` / ``thermal_points``: (N, 5, 2) distorted pixels of TL, TR, BR, BL, centre of the
    tags in ``ids`` (tags fully inside the image in *both* cameras are listed in ``ids``; each camera's
    own visible set is in ``rgb_ids`` / ``thermal_ids`` with points in ``rgb_all`` / ``thermal_all``).
    """

    rgb: np.ndarray  # (H, W, 3) uint8
    thermal: np.ndarray  # (h, w) uint8
    ids: np.ndarray
    rgb_points: np.ndarray
    thermal_points: np.ndarray
    distance_m: float
    pose: tuple[np.ndarray, np.ndarray]  # board -> RGB frame
    kind: str = "board"
    board: Board | None = None
    rgb_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    thermal_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    rgb_all: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 2)))
    thermal_all: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 2)))
    # every board type: keypoint keys visible in each camera and their exact distorted pixels (M, 2)
    rgb_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    rgb_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    thermal_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    thermal_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


DEFAULT_BOARD = Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027, name="synthetic-board")


def facade_board(tag_size_m: float = 1.2) -> Board:
    """The large tag grid painted on synthetic facades (ids 100.., so they never mix with the board's)."""
    return Board(rows=5, cols=8, tag_size_m=tag_size_m, tag_spacing_m=tag_size_m / 3, first_id=100,
                 name="synthetic-facade")


class SyntheticRig:
    """Exact cameras and rig pose, plus renderers for board and facade views."""

    def __init__(self, rgb: CameraModel, thermal: CameraModel, R: np.ndarray, t: np.ndarray,
                 board: Board = DEFAULT_BOARD, seed: int = 0, *, blur_px: dict[str, float] | None = None,
                 thermal_ink: str = "hot") -> None:
        """``blur_px``: optical blur sigma per camera (default rgb 0.6, thermal 1.0). ``thermal_ink``: how the
        board's ink (tags, squares, circles) reads in the thermal image: ``"hot"`` (bright, the default: vinyl
        on metal) or ``"cold"`` (dark on a warm board)."""
        if thermal_ink not in ("hot", "cold"):
            raise ValueError(f"thermal_ink must be 'hot' or 'cold', got {thermal_ink!r}")
        self.rgb, self.thermal = rgb, thermal
        self.blur_px = {"rgb": 0.6, "thermal": 1.0, **(blur_px or {})}
        self.thermal_ink = thermal_ink
        self.R, self.t = np.asarray(R, float), np.asarray(t, float).reshape(3)
        self.board = board
        self.seed = seed
        # Sub-samples per pixel side: thermal tags can be ~2 px per cell at grazing angles, where a
        # single bilinear texture lookup per pixel would alias; the block mean is exact area sampling.
        self.supersample = {"rgb": 1, "thermal": 3}

    # -------------------------------------------------------------------------------- truth
    def calibration(self, distance_m: float | None = None) -> RigCalibration:
        """The exact calibration (what a perfect ``rgbt calibrate`` would write)."""
        H = homography_from_extrinsics(self.rgb.K, self.thermal.K, self.R, self.t, distance_m)
        return RigCalibration(
            rgb=self.rgb, thermal=self.thermal, extrinsics=Extrinsics(self.R, self.t),
            homography=Homography(H, distance_m), board=self.board.to_dict(),
            versions={"source": "rgbt.synthetic ground truth"},
        )

    def camera(self, name: str) -> CameraModel:
        return self.rgb if name == "rgb" else self.thermal

    def to_camera(self, name: str, R_b: np.ndarray, t_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Board→camera pose for ``name`` from a board→RGB pose."""
        if name == "rgb":
            return R_b, t_b
        return self.R @ R_b, self.R @ t_b + self.t

    # -------------------------------------------------------------------------------- poses
    def board_poses(self, n: int, seed: int = 0, distance_range: tuple[float, float] = (1.2, 2.6),
                    max_tilt_deg: float = 45.0) -> list[tuple[np.ndarray, np.ndarray]]:
        """``n`` board→RGB poses whose board centres are spread over the thermal frame (corners too)."""
        rng = np.random.default_rng(seed)
        w, h = self.thermal.image_size
        # Stratify the aim point over a 3x3 grid of the thermal frame so every corner gets views.
        cells = [(i, j) for i in range(3) for j in range(3)]
        order = rng.permutation(len(cells))
        centre_board = np.array([*np.asarray(self.board.size_m) / 2, 0.0])
        poses = []
        for k in range(n):
            ci, cj = cells[order[k % 9]] if k >= 3 else (1, 1) if k == 0 else cells[order[k % 9]]
            u = (cj + rng.uniform(0.1, 0.9)) / 3 * w
            v = (ci + rng.uniform(0.1, 0.9)) / 3 * h
            d = rng.uniform(*distance_range)
            ray_t = self.thermal.undistort_points(np.array([[u, v]]), to_normalized=True)[0]
            X_t = np.array([ray_t[0], ray_t[1], 1.0]) * d
            C = self.R.T @ (X_t - self.t)  # aim point in the RGB frame
            tilt = math.radians(max_tilt_deg) * math.sqrt(rng.uniform(0, 1))
            phi = rng.uniform(0, 2 * math.pi)
            R_b = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-25, 25)))
            poses.append((R_b, C - R_b @ centre_board))
        return poses

    def filling_poses(self, n: int, seed: int = 0, camera: str = "thermal", fill: tuple[float, float] = (0.55, 0.9),
                      max_tilt_deg: float = 40.0, roll_deg: float = 30.0, border_px: float = 3.0,
                      board: Board | None = None, max_tries: int = 20000) -> list[tuple[np.ndarray, np.ndarray]]:
        """``n`` board→RGB poses with the board close to ``camera``, filling ``fill`` of its frame width.

        Each board is entirely in ``camera``'s view (every circle of a circle grid, the outline of other
        boards, ``border_px`` inside the frame, inside the lens model's valid field), seen from the front at
        a tilt up to ``max_tilt_deg`` and a roll up to ``roll_deg``; aim points spread over the frame.
        """
        board = board or self.board
        cam = self.camera(camera)
        rng = np.random.default_rng(seed)
        w, h = cam.image_size
        edge = _drawn_outline(board)
        centre = (edge.min(0) + edge.max(0)) / 2
        width_m = float(edge[:, 0].max() - edge[:, 0].min())
        poses: list[tuple[np.ndarray, np.ndarray]] = []
        for _ in range(max_tries):
            if len(poses) >= n:
                break
            f = rng.uniform(*fill)
            d = cam.K[0, 0] * width_m / (f * w)
            tilt = math.radians(max_tilt_deg) * math.sqrt(rng.uniform(0, 1))
            phi = rng.uniform(0, 2 * math.pi)
            roll = math.radians(rng.uniform(-roll_deg, roll_deg))
            R_c = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), roll)
            u = w / 2 + rng.uniform(-1, 1) * (1 - f) * w / 2
            v = h / 2 + rng.uniform(-1, 1) * max(0.0, 1 - f * w / h) * h / 2
            ray = cam.undistort_points(np.array([[u, v]]), to_normalized=True)[0]
            t_c = np.array([ray[0], ray[1], 1.0]) * d - R_c @ centre
            if not _in_view(cam, edge @ R_c.T + t_c, R_c, border_px):
                continue
            poses.append((R_c, t_c) if camera == "rgb" else (self.R.T @ R_c, self.R.T @ (t_c - self.t)))
        if len(poses) < n:
            raise ValueError(f"only {len(poses)} of {n} poses keep the board in view at fill {fill}")
        return poses

    # -------------------------------------------------------------------------------- rendering
    def _texture(self, board: Board, px_per_m: float) -> tuple[np.ndarray, float, float]:
        """The board's texture (float32, 1 = plate), its margin (m) and resolution (px/m): the nearest level of a
        sqrt(2) ladder to ``px_per_m``, rendered once per board and level for every rig of the process."""
        level = int(round(2 * math.log2(px_per_m)))
        ppm = 2 ** (level / 2)
        key = (json.dumps(asdict(board), sort_keys=True, default=str), level)  # every field render() reads
        if key in _TEXTURES:
            _TEXTURES.move_to_end(key)
            tex, margin = _TEXTURES[key]
        else:
            tex, margin = board.render(ppm)
            # Pre-filter so bilinear sampling at up to ~1.5 texels per pixel does not alias.
            tex = read_only(cv2.GaussianBlur(tex.astype(np.float32) / 255.0, (0, 0), 0.6))
            keep_recent(_TEXTURES, key, (tex, margin), TEXTURE_CACHE_BYTES)
        return tex, margin, ppm

    def _rows(self, name: str) -> list[slice]:
        """Bands of sub-sample rows of camera ``name`` (whole pixels: multiples of its supersampling) the shading
        works through one at a time: the temporaries of a band stay in the CPU's cache, and a render needs no
        full-size scratch arrays (the values are those of the full-image expressions, element by element)."""
        ss = self.supersample[name]
        h = self.camera(name).image_size[1] * ss
        step = max(1, RENDER_BAND_ROWS // ss) * ss
        return [slice(r, min(r + step, h)) for r in range(0, h, step)]

    def _board_coords(self, name: str, R_c: np.ndarray, t_c: np.ndarray,
                      rows: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Board-plane coordinates (metres) seen by the sub-samples of ``rows`` and ray depth; (rows, W) each."""
        x, y = subsample_rays(self.camera(name), self.supersample[name])
        x, y = x[rows], y[rows]
        r3 = R_c[:, 2]
        # in place, in the order of the plain expressions
        denom = r3[0] * x
        denom += r3[1] * y
        denom += r3[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.divide(r3 @ t_c, denom, out=denom)
        sx, sy = s * x, s * y

        def plane(k: int) -> np.ndarray:  # q_k = R_c[:, k] . (s d - t_c)
            q = R_c[0, k] * sx
            q += R_c[1, k] * sy
            q += R_c[2, k] * s
            q -= R_c[:, k] @ t_c
            return q

        return plane(0), plane(1), s

    def _albedo(self, board: Board, name: str, R_c: np.ndarray,
                t_c: np.ndarray) -> Callable[[slice], tuple[np.ndarray, ...]]:
        """For a band of sub-sample rows: the board albedo (1 = plate, 0 = tag ink), the plate mask and the board
        coordinates of its sub-samples, (rows, W) each."""
        cam = self.camera(name)
        centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
        depth = float(np.linalg.norm(R_c @ centre + t_c))
        footprint = depth / (cam.K[0, 0] * self.supersample[name])  # metres per sub-sample at the centre
        tex, margin, ppm = self._texture(board, 1.5 / footprint)
        w_m, h_m = board.size_m

        def texel(q: np.ndarray) -> np.ndarray:  # ((q + margin) * ppm - 0.5) as float32, one temporary
            m = q + margin
            m *= ppm
            m -= 0.5
            return m.astype(np.float32)

        def band(rows: slice) -> tuple[np.ndarray, ...]:
            qx, qy, s = self._board_coords(name, R_c, t_c, rows)
            mx, my = texel(qx), texel(qy)
            inside = s > 0
            inside &= qx > -margin
            inside &= qx < w_m + margin
            inside &= qy > -margin
            inside &= qy < h_m + margin
            alb = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)
            return alb, inside, qx, qy

        return band

    def _true_points(self, board: Board, name: str, R_c: np.ndarray, t_c: np.ndarray,
                     border_px: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
        """Ids of tags fully inside the image (and facing the camera) and their true pixels (N, 5, 2)."""
        cam = self.camera(name)
        ids = board.tag_ids
        P = board.tag_points(ids)  # (N, 5, 3)
        Xc = P.reshape(-1, 3) @ R_c.T + t_c
        uv = cam.project(Xc).reshape(-1, 5, 2)
        z = Xc[:, 2].reshape(-1, 5)
        w, h = cam.image_size
        # Points must also be inside the lens model's valid field (undistort(distort(x)) == x).
        xy = (Xc[:, :2] / Xc[:, 2:3])
        back = cam.undistort_points(uv.reshape(-1, 2), to_normalized=True)
        ok_model = (np.linalg.norm(back - xy, axis=1) < 1e-6).reshape(-1, 5).all(axis=1)
        inside = ((uv[..., 0] >= border_px) & (uv[..., 0] <= w - 1 - border_px)
                  & (uv[..., 1] >= border_px) & (uv[..., 1] <= h - 1 - border_px)).all(axis=1)
        normal_cam = R_c[:, 2]
        facing = (Xc.reshape(-1, 5, 3)[:, 4] @ normal_cam) > 0
        keep = inside & (z > 0).all(axis=1) & ok_model & facing
        return ids[keep], uv[keep]

    def true_keypoints(self, board: Board, name: str, R_c: np.ndarray, t_c: np.ndarray,
                       border_px: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
        """Keys (M,) and exact distorted pixels (M, 2) of the board's keypoints that camera ``name`` sees.

        Works for every board type (AprilTag keys ``5 * id + k`` of fully visible tags; chessboard corners,
        circle centres and ChArUco corners by index): a point is kept when it is in front of the camera,
        ``border_px`` inside the image, inside the lens model's valid field and the board faces the camera.
        For circles the pixel is the projection of the circle's *centre* (not the centroid of its image).
        """
        if board.type == "apriltag_grid":
            ids, uv = self._true_points(board, name, R_c, t_c, border_px)
            keys = (5 * ids[:, None] + np.arange(5)[None, :]).reshape(-1)
            return keys, uv.reshape(-1, 2)
        cam = self.camera(name)
        keys = pattern_valid_keys(board)
        Xc = board.keypoint_positions(keys) @ R_c.T + t_c
        uv = cam.project(Xc)
        w, h = cam.image_size
        back = cam.undistort_points(uv, to_normalized=True)
        ok_model = np.linalg.norm(back - Xc[:, :2] / Xc[:, 2:3], axis=1) < 1e-6
        inside = ((uv[:, 0] >= border_px) & (uv[:, 0] <= w - 1 - border_px)
                  & (uv[:, 1] >= border_px) & (uv[:, 1] <= h - 1 - border_px))
        facing = (Xc @ R_c[:, 2]) > 0
        keep = ok_model & inside & facing & (Xc[:, 2] > 0)
        return keys[keep], uv[keep]

    def _render_pair(self, board: Board, R_b: np.ndarray, t_b: np.ndarray, rng: np.random.Generator,
                     kind: str) -> SyntheticView:
        R_t, t_t = self.to_camera("thermal", R_b, t_b)
        rgb = self._shade_rgb(board, R_b, t_b, rng, kind)
        th = self._shade_thermal(board, R_t, t_t, rng, kind)
        if board.type == "apriltag_grid":
            ids_r, pts_r = self._true_points(board, "rgb", R_b, t_b)
            ids_t, pts_t = self._true_points(board, "thermal", R_t, t_t)
        else:
            ids_r = ids_t = np.zeros(0, int)
            pts_r = pts_t = np.zeros((0, 5, 2))
        common, ir, it = np.intersect1d(ids_r, ids_t, return_indices=True)
        keys_r, uv_r = self.true_keypoints(board, "rgb", R_b, t_b)
        keys_t, uv_t = self.true_keypoints(board, "thermal", R_t, t_t)
        centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
        return SyntheticView(
            rgb=rgb, thermal=th, ids=common, rgb_points=pts_r[ir], thermal_points=pts_t[it],
            distance_m=float((R_b @ centre + t_b)[2]), pose=(R_b, t_b), kind=kind, board=board,
            rgb_ids=ids_r, thermal_ids=ids_t, rgb_all=pts_r, thermal_all=pts_t,
            rgb_keys=keys_r, rgb_uv=uv_r, thermal_keys=keys_t, thermal_uv=uv_t,
        )

    def render_board_view(self, pose: tuple[np.ndarray, np.ndarray],
                          rng: np.random.Generator | int = 0, board: Board | None = None) -> SyntheticView:
        """Render the calibration board (or ``board``, of any type) at ``pose`` (board→RGB) in both cameras."""
        rng = np.random.default_rng(rng) if isinstance(rng, int) else rng
        return self._render_pair(board or self.board, pose[0], pose[1], rng, "board")

    def facade_pose(self, distance_m: float, rng: np.random.Generator, board: Board) -> tuple[np.ndarray, np.ndarray]:
        """A facade plane ``z = distance_m`` facing the rig (normal = RGB optical axis), grid shifted at random."""
        w_m, h_m = board.size_m
        half_w = distance_m * self.thermal.image_size[0] / (2 * self.thermal.K[0, 0])
        half_h = distance_m * self.thermal.image_size[1] / (2 * self.thermal.K[1, 1])
        cx = rng.uniform(-max(half_w - w_m / 2, 0) * 0.8, max(half_w - w_m / 2, 0) * 0.8 + 1e-9)
        cy = rng.uniform(-max(half_h - h_m / 2, 0) * 0.8, max(half_h - h_m / 2, 0) * 0.8 + 1e-9)
        R_b = np.eye(3)
        return R_b, np.array([cx - w_m / 2, cy - h_m / 2, distance_m])

    def render_facade_view(self, distance_m: float, rng: np.random.Generator | int = 0,
                           board: Board | None = None) -> SyntheticView:
        """A facade ``distance_m`` away with a large tag grid (``facade_board``) on a brick wall."""
        rng = np.random.default_rng(rng) if isinstance(rng, int) else rng
        board = board or facade_board(tag_size_m=round(distance_m * 0.045, 2))
        R_b, t_b = self.facade_pose(distance_m, rng, board)
        return self._render_pair(board, R_b, t_b, rng, "facade")

    # -------------------------------------------------------------------------------- shading
    def _shade_rgb(self, board: Board, R_c, t_c, rng, kind) -> np.ndarray:
        albedo = self._albedo(board, "rgb", R_c, t_c)
        ss = self.supersample["rgb"]
        w, h = (n * ss for n in self.rgb.image_size)
        if kind == "facade":
            pattern, colour, offset = None, np.array([0.55, 0.32, 0.25]), 0.15  # bricks, band by band
        else:
            pattern, colour, offset = smooth_noise((h, w), rng, 6, 0.25), np.array([0.8, 0.75, 0.7]), 0.35
        plate = np.array([0.80, 0.81, 0.83])
        ink = np.array([0.08, 0.08, 0.09])
        light = 0.85 + 0.3 * smooth_noise((h, w), rng, 2, 1.0)
        # one channel at a time: (bg or board colour) * light, the same float64 operations as on (H, W, 3); the
        # block means of sub-samples (or, without supersampling, the values) rounded to float32 as stored
        img = np.empty((h // ss, w // ss, 3), np.float32)
        for rows in self._rows("rgb"):
            alb, inside, qx, qy = albedo(rows)
            pat = bricks(qx, qy, scale=1.5) if pattern is None else pattern[rows]
            shaded = np.empty((*alb.shape, 3), np.float32 if ss == 1 else np.float64)
            for c in range(3):
                ch = np.where(inside, ink[c] + (plate[c] - ink[c]) * alb, pat * colour[c] + offset)
                ch *= light[rows]
                shaded[..., c] = ch
            img[rows.start // ss:rows.stop // ss] = block_mean(shaded, ss)
        img = blur(img, self.blur_px["rgb"])
        noise = rng.normal(0, 2.0, img.shape)
        noise += img * 255
        return np.clip(noise, 0, 255, out=noise).astype(np.uint8)

    def _shade_thermal(self, board: Board, R_c, t_c, rng, kind) -> np.ndarray:
        albedo = self._albedo(board, "thermal", R_c, t_c)
        ss = self.supersample["thermal"]
        w, h = (n * ss for n in self.thermal.image_size)
        w_m, h_m = board.size_m
        # Uneven board temperature: a smooth bump over the plate (board coordinates), centred at random.
        bump_x, bump_y = rng.uniform(0, w_m), rng.uniform(0, h_m)
        bg_noise = None if kind == "facade" else smooth_noise((h, w), rng, 4, 1.0)
        vignetting_, gradient = vignetting(h, w)  # vignetting and a sensor gradient
        temp = np.empty((h // ss, w // ss))
        for rows in self._rows("thermal"):
            alb, inside, qx, qy = albedo(rows)
            bump = np.exp(-(((qx - bump_x) / w_m) ** 2 + ((qy - bump_y) / h_m) ** 2) * 2.0)
            vinyl = 0.72 + 0.12 * bump  # high emissivity: warm, bright
            metal = 0.22 + 0.10 * bump  # low emissivity, reflects the cold sky: dark
            if bg_noise is None:
                bg = 0.45 + 0.15 * bricks(qx, qy, scale=1.5)
            else:
                bg = 0.50 + 0.12 * bg_noise[rows]
            plate_t, ink_t = (metal, vinyl) if self.thermal_ink == "hot" else (vinyl, metal)
            band = np.where(inside, plate_t + (ink_t - plate_t) * (1.0 - alb), bg)
            band *= vignetting_[rows]
            band += gradient[rows]
            temp[rows.start // ss:rows.stop // ss] = block_mean(band, ss)
        temp = blur(temp.astype(np.float32), self.blur_px["thermal"])
        noise = rng.normal(0, 2.5, temp.shape)
        noise += temp * 255
        return np.clip(noise, 0, 255, out=noise).astype(np.uint8)


def _drawn_outline(board: Board) -> np.ndarray:
    """Board points (K, 3) that must be in view for the whole board to be: every circle's boundary of a circle
    grid (radius as ``rgbt.board`` draws it: ``circle_diameter_m``, else half the nearest-neighbour spacing),
    the sampled outline of other boards."""
    if board.type == "circles":
        nn = board.spacing_m if board.symmetric else board.spacing_m * math.sqrt(2)
        r = float(board.extra.get("circle_diameter_m", 0.5 * nn)) / 2
        th = np.linspace(0, 2 * math.pi, 24, endpoint=False)
        ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1) * r
        X0 = board.keypoint_positions(pattern_valid_keys(board))
        return (X0[:, None] + ring[None]).reshape(-1, 3)
    corners = board.outline_m
    s = np.linspace(0, 1, 16, endpoint=False)[:, None]
    return np.concatenate([corners[i] + s * (corners[(i + 1) % 4] - corners[i]) for i in range(4)])


def _in_view(cam: CameraModel, Xc: np.ndarray, R_c: np.ndarray, border_px: float) -> bool:
    """All camera-frame points (K, 3) in front, ``border_px`` inside the frame, in the model's valid field,
    and the board seen from the front."""
    if np.any(Xc[:, 2] <= 0) or float(Xc.mean(0) @ R_c[:, 2]) <= 0:
        return False
    uv = cam.project(Xc)
    w, h = cam.image_size
    if not np.all((uv >= border_px) & (uv <= np.array([w - 1, h - 1]) - border_px)):
        return False
    back = cam.undistort_points(uv, to_normalized=True)
    return bool(np.all(np.linalg.norm(back - Xc[:, :2] / Xc[:, 2:3], axis=1) < 1e-6))


def _random_camera(rng: np.random.Generator, size: tuple[int, int], focal: tuple[float, float], aspect: float,
                   centre: float, dist: list[tuple[float, float]]) -> CameraModel:
    """A pinhole-radtan camera: focal = width x U(focal), fy/fx within 1 +- aspect, principal point within
    +- centre x size of the image centre, each distortion coefficient uniform in its range."""
    w, h = size
    f = w * rng.uniform(*focal)
    K = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-centre, centre) * w],
                  [0, f * rng.uniform(1 - aspect, 1 + aspect), (h - 1) / 2 + rng.uniform(-centre, centre) * h],
                  [0, 0, 1]])
    return CameraModel(size, K, [rng.uniform(*r) for r in dist])


_RGB_DIST = [(-0.12, -0.05), (0.02, 0.08), (-5e-4, 5e-4), (-5e-4, 5e-4), (-0.02, 0.0)]
_THERMAL_DIST = [(-0.38, -0.30), (0.10, 0.18), (-1e-3, 1e-3), (-1e-3, 1e-3), (-0.03, 0.0)]


def _dist_ranges(default: list[tuple[float, float]], given: Any) -> list[tuple[float, float]]:
    """Distortion ranges: ``given`` replaces the defaults (a number fixes a coefficient, a pair is a range)."""
    if given is None:
        return default
    out = list(default)
    for i, v in enumerate(given):
        if v is not None:
            out[i] = (float(v), float(v)) if np.isscalar(v) else (float(v[0]), float(v[1]))
    return out


def make_rig(seed: int = 0, rgb_size: tuple[int, int] = (2400, 1800), thermal_size: tuple[int, int] = (640, 512),
             baseline_m: float | None = None, board: Board | None = None, *,
             rgb_focal: tuple[float, float] = (0.78, 0.9), thermal_focal: tuple[float, float] = (1.05, 1.2),
             rgb_dist: Any = None, thermal_dist: Any = None, **rig_kwargs: Any) -> SyntheticRig:
    """A random but realistic rig: wide RGB camera with mild distortion, narrower thermal with strong barrel.

    The baseline (2–3 cm by default, mostly along x) and a rotation of up to ~1° per axis are random.
    ``rgb_focal`` / ``thermal_focal``: focal length range as a fraction of the image width.
    ``rgb_dist`` / ``thermal_dist``: (k1, k2, p1, p2, k3), each a number (fixed), a (lo, hi) range or None
    (the default range; thermal k1 -0.38..-0.30, k2 0.10..0.18), e.g. ``thermal_dist=(-0.45, 0.2)`` for
    k1 = -0.45. ``rig_kwargs`` go to :class:`SyntheticRig` (``blur_px``, ``thermal_ink``).
    """
    rng = np.random.default_rng(seed)
    rgb = _random_camera(rng, rgb_size, focal=rgb_focal, aspect=0.002, centre=0.01,
                         dist=_dist_ranges(_RGB_DIST, rgb_dist))
    thermal = _random_camera(rng, thermal_size, focal=thermal_focal, aspect=0.003, centre=0.015,
                             dist=_dist_ranges(_THERMAL_DIST, thermal_dist))
    b = baseline_m if baseline_m is not None else rng.uniform(0.02, 0.03)
    direction = np.array([rng.choice([-1.0, 1.0]), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1)])
    t = direction / np.linalg.norm(direction) * b
    R = rotation_matrix(*np.radians(rng.uniform(-1.0, 1.0, 3)))
    return SyntheticRig(rgb, thermal, R, t,
                        board=board or DEFAULT_BOARD, seed=seed, **rig_kwargs)


def _view_record(view: SyntheticView, rgb_rel: str, th_rel: str) -> dict[str, Any]:
    return {
        "kind": view.kind, "rgb": rgb_rel, "thermal": th_rel, "distance_m": view.distance_m,
        "board_to_rgb": {"R": view.pose[0].tolist(), "t_m": view.pose[1].tolist()},
        "ids": view.ids.tolist(), "rgb_points": view.rgb_points.tolist(),
        "thermal_points": view.thermal_points.tolist(),
        "rgb_ids": view.rgb_ids.tolist(), "rgb_all": view.rgb_all.tolist(),
        "thermal_ids": view.thermal_ids.tolist(), "thermal_all": view.thermal_all.tolist(),
    }


def generate_dataset(out_dir: str | Path, n_board: int = 24, n_facade: int = 6, seed: int = 0,
                     facade_range: tuple[float, float] = (20.0, 40.0), jpeg_quality: int = 95,
                     progress: bool = True, **rig_kwargs: Any) -> Path:
    """Render a synthetic flight into ``out_dir`` and write its ground truth.

    Layout::

        out_dir/board.yaml, facade_board.yaml
        out_dir/board/rgb/view_000.jpg   out_dir/board/thermal/view_000.png
        out_dir/facade/rgb/scene_000.jpg out_dir/facade/thermal/scene_000.png
        out_dir/ground_truth.json        (cameras, extrinsics, per image ids and true pixels)
    """
    out = Path(out_dir)
    rig = make_rig(seed=seed, **rig_kwargs)
    rng = np.random.default_rng(seed + 1000)
    for sub in ("board/rgb", "board/thermal", "facade/rgb", "facade/thermal"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    (out / "board.yaml").write_text(yaml.safe_dump(rig.board.to_dict(), sort_keys=False))
    fboard = facade_board()
    records = []
    jobs = [("board", i) for i in range(n_board)] + [("facade", i) for i in range(n_facade)]
    poses = rig.board_poses(n_board, seed=seed + 1)
    distances = np.linspace(*facade_range, max(n_facade, 1))
    for kind, i in tqdm(jobs, desc="rendering synthetic flight", disable=not progress, unit="pair"):
        if kind == "board":
            view = rig.render_board_view(poses[i], rng)
            stem = f"board/%s/view_{i:03d}"
        else:
            d = float(distances[i])
            view = rig.render_facade_view(d, rng, board=fboard)
            stem = f"facade/%s/scene_{i:03d}"
        rgb_rel, th_rel = stem % "rgb" + ".jpg", stem % "thermal" + ".png"
        cv2.imwrite(str(out / rgb_rel), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        cv2.imwrite(str(out / th_rel), view.thermal)
        records.append(_view_record(view, rgb_rel, th_rel))
    (out / "facade_board.yaml").write_text(yaml.safe_dump(fboard.to_dict(), sort_keys=False))
    truth = {
        "schema": GROUND_TRUTH_SCHEMA, "seed": seed,
        "calibration": rig.calibration().to_dict(),
        "board": rig.board.to_dict(), "facade_board": fboard.to_dict(),
        "images": records,
    }
    (out / "ground_truth.json").write_text(json.dumps(truth))
    return out


def load_ground_truth(path: str | Path) -> dict[str, Any]:
    """Read ``ground_truth.json`` (or the folder holding it); arrays come back as numpy arrays.

    Raises:
        DatasetError: the file is missing or unreadable, not JSON, or not an rgbt synthetic ground-truth file
            (naming it); ``CalibrationError`` for a bad calibration inside it.
    """
    p = Path(path)
    p = p / "ground_truth.json" if p.is_dir() else p
    d = read_json_file(p, "synthetic ground-truth", error=DatasetError)
    if not isinstance(d, dict) or d.get("schema") != GROUND_TRUTH_SCHEMA:
        raise DatasetError(f"{p}: not an rgbt synthetic ground-truth file")
    try:
        for rec in d["images"]:
            for k in ("ids", "rgb_ids", "thermal_ids"):
                rec[k] = np.asarray(rec[k], dtype=int)
            for k in ("rgb_points", "thermal_points", "rgb_all", "thermal_all"):
                rec[k] = np.asarray(rec[k], dtype=float).reshape(-1, 5, 2)
        calibration = d["calibration"]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{p}: malformed synthetic ground truth ({type(e).__name__}: {e})") from None
    d["rig"] = RigCalibration.from_dict(calibration, source=str(p))
    return d
