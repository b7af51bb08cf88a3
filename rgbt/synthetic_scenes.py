"""Ready-to-train synthetic scenes: far facades with label masks in the thermal frame (what ``rgbt demo`` writes).

Each scene is a facade rendered by ``SyntheticRig.render_facade_view`` (the large tag board on a panelled
wall, 20–40 m away), made into a small building: sky above a roof line and rows of windows, painted into
*both* cameras' images from the facade plane's exact pose. Every label comes from the same geometry:
each raw (distorted) thermal pixel's ray is cast through the exact thermal lens onto the facade plane,
so the masks are exact in the thermal frame (what ``RGBTDataset(mask_frame="thermal")`` expects).

Classes (``SCENE_CLASSES``): 0 sky, 1 wall, 2 window, 3 tag board (the tag plate the renderer draws).
Nothing here changes ``rgbt.synthetic``: its renderer is used through its public methods only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from rgbt.board import Board
from rgbt.synthetic import SyntheticRig, facade_board, make_rig
from rgbt.synthetic_raster import block_mean, subsample_rays

__all__ = [
    "CLASS_COLOURS",
    "SCENE_CLASSES",
    "SceneLayout",
    "SceneRenderer",
    "TrainingScene",
    "class_table",
    "generate_training_scenes",
    "plane_coordinates",
]

SCENE_CLASSES = ("sky", "wall", "window", "tag board")
SKY, WALL, WINDOW, TAG_BOARD = range(4)
# RGB colours of the classes in previews and the HTML report (uint8)
CLASS_COLOURS = ((110, 170, 235), (200, 120, 90), (40, 60, 120), (240, 220, 60))
_SCENES_SCHEMA = "rgbt.synthetic-scenes/1"
# thermal sub-samples per pixel side when painting (the renderer's own area sampling of the thermal image)
_THERMAL_SS = 3


def plane_coordinates(rays: np.ndarray, R_c: np.ndarray, t_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each ray meets the plane ``z = 0`` of a board frame posed at ``(R_c, t_c)`` (board → camera).

    Args:
        rays: (..., 2) normalized undistorted ray directions ``(x, y)`` (the ray is ``s (x, y, 1)``).
        R_c, t_c: (3, 3), (3,) the board → camera pose.

    Returns:
        ``qx``, ``qy`` (...,) board-plane coordinates in metres and ``hit`` (...,) bool: the plane is in front.
    """
    x, y = rays[..., 0], rays[..., 1]
    n = R_c[:, 2]
    denom = n[0] * x + n[1] * y + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t_c) / denom
    hit = np.isfinite(s) & (s > 0)
    qx = R_c[0, 0] * (s * x) + R_c[1, 0] * (s * y) + R_c[2, 0] * s - R_c[:, 0] @ t_c
    qy = R_c[0, 1] * (s * x) + R_c[1, 1] * (s * y) + R_c[2, 1] * s - R_c[:, 1] @ t_c
    return qx, qy, hit


@dataclass(frozen=True)
class SceneLayout:
    """A building on the facade plane (board-frame metres, y down): the tag plate, a roof line, windows.

    ``plate``: (x0, y0, x1, y1) of the tag plate (the board's pattern plus the renderer's margin);
    ``roof_y``: the sky is above it (``qy < roof_y``); ``windows``: (K, 4) rectangles (x0, y0, x1, y1).
    """

    plate: tuple[float, float, float, float]
    roof_y: float
    windows: np.ndarray

    @classmethod
    def random(cls, board: Board, margin_m: float, rng: np.random.Generator, extent_m: float = 60.0) -> SceneLayout:
        """A roof 1–3.5 m above the plate and a window grid that keeps 0.5 m clear of the plate."""
        w_m, h_m = board.size_m
        plate = (-margin_m, -margin_m, w_m + margin_m, h_m + margin_m)
        roof_y = plate[1] - float(rng.uniform(1.0, 3.5))
        win_w, win_h = float(rng.uniform(1.0, 1.6)), float(rng.uniform(1.4, 2.0))
        pitch_x, pitch_y = win_w + float(rng.uniform(1.2, 2.2)), win_h + float(rng.uniform(1.2, 1.8))
        x_start = plate[0] - extent_m + float(rng.uniform(0, pitch_x))
        xs = x_start + pitch_x * np.arange(int(2 * extent_m / pitch_x) + 1)
        ys = roof_y + float(rng.uniform(0.6, 1.2)) + pitch_y * np.arange(int(extent_m / pitch_y) + 1)
        wins = np.array([(x, y, x + win_w, y + win_h) for y in ys for x in xs], dtype=np.float64)
        clear = 0.5
        overlap = ((wins[:, 0] < plate[2] + clear) & (wins[:, 2] > plate[0] - clear)
                   & (wins[:, 1] < plate[3] + clear) & (wins[:, 3] > plate[1] - clear))
        return cls(plate=plate, roof_y=roof_y, windows=wins[~overlap])

    def labels(self, qx: np.ndarray, qy: np.ndarray, hit: np.ndarray | None = None) -> np.ndarray:
        """Class of each plane point (``SCENE_CLASSES``), uint8 of the points' shape; rays that miss: sky."""
        out = np.full(qx.shape, WALL, dtype=np.uint8)
        # windows: a window grid is regular in x within a row, so test each row's rectangles at once
        for y0 in np.unique(self.windows[:, 1]):
            row = self.windows[self.windows[:, 1] == y0]
            in_rows = (qy >= y0) & (qy < row[0, 3])
            if not in_rows.any():
                continue
            xq = qx[in_rows]
            i = np.searchsorted(row[:, 0], xq, side="right") - 1
            inside = (i >= 0) & (xq < row[np.clip(i, 0, len(row) - 1), 2])
            sub = out[in_rows]
            sub[inside] = WINDOW
            out[in_rows] = sub
        x0, y0, x1, y1 = self.plate
        out[(qx > x0) & (qx < x1) & (qy > y0) & (qy < y1)] = TAG_BOARD
        out[qy < self.roof_y] = SKY
        if hit is not None:
            out[~hit] = SKY
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"plate": list(self.plate), "roof_y": self.roof_y, "windows": self.windows.tolist()}


@dataclass
class TrainingScene:
    """One rendered scene: ``rgb`` (H, W, 3) uint8, ``thermal`` (h, w) uint8, ``mask`` (h, w) uint8 labels in
    the raw thermal frame, the facade ``distance_m``, its board → RGB ``pose`` and the ``layout``."""

    rgb: np.ndarray
    thermal: np.ndarray
    mask: np.ndarray
    distance_m: float
    pose: tuple[np.ndarray, np.ndarray]
    layout: SceneLayout


def _rays(rig: SyntheticRig, name: str, ss: int) -> np.ndarray:
    """Normalized rays of every sub-sample of camera ``name``, (h*ss, w*ss, 2) (OpenCV pixel centres)."""
    return np.stack(subsample_rays(rig.camera(name), ss), axis=-1)


class SceneRenderer:
    """Training scenes of one synthetic rig (the rays of both cameras are computed once and reused)."""

    def __init__(self, rig: SyntheticRig, board: Board | None = None) -> None:
        self.rig = rig
        self.board = board or facade_board()
        self.margin_m = float(self.board.render(1.0)[1])  # the plate margin the renderer draws
        self._rays: dict[tuple[str, int], np.ndarray] = {}

    def rays(self, name: str, ss: int = 1) -> np.ndarray:
        if (name, ss) not in self._rays:
            self._rays[(name, ss)] = _rays(self.rig, name, ss)
        return self._rays[(name, ss)]

    def thermal_labels(self, layout: SceneLayout, pose: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Labels (h, w) uint8 at the centre of every raw thermal pixel, through the exact thermal lens."""
        R_t, t_t = self.rig.to_camera("thermal", *pose)
        return layout.labels(*plane_coordinates(self.rays("thermal"), R_t, t_t))

    def render(self, distance_m: float, rng: np.random.Generator) -> TrainingScene:
        """A facade ``distance_m`` away with its tag board (the renderer's), sky and windows painted in."""
        view = self.rig.render_facade_view(distance_m, rng, board=self.board)
        layout = SceneLayout.random(self.board, self.margin_m, rng)
        R_b, t_b = view.pose
        qx, qy, hit = plane_coordinates(self.rays("rgb"), R_b, t_b)
        rgb = _paint(view.rgb, layout.labels(qx, qy, hit), qy - layout.roof_y, 1, _rgb_colours(rng), blur=0.6,
                     noise=2.0, rng=rng)
        R_t, t_t = self.rig.to_camera("thermal", R_b, t_b)
        qx, qy, hit = plane_coordinates(self.rays("thermal", _THERMAL_SS), R_t, t_t)
        th = _paint(view.thermal[..., None], layout.labels(qx, qy, hit), qy - layout.roof_y, _THERMAL_SS,
                    _thermal_colours(rng), blur=1.0, noise=2.5, rng=rng)[..., 0]
        mask = self.thermal_labels(layout, view.pose)
        return TrainingScene(rgb, th, mask, float(distance_m), view.pose, layout)


def _rgb_colours(rng: np.random.Generator) -> dict[int, np.ndarray]:
    tint = rng.uniform(-0.05, 0.05, 3)
    return {SKY: np.array([0.58, 0.72, 0.92]) + tint, WINDOW: np.array([0.14, 0.19, 0.27]) + tint / 2}


def _thermal_colours(rng: np.random.Generator) -> dict[int, np.ndarray]:
    # the sky reads cold (dark); window glass reflects it and reads cooler than the wall
    return {SKY: np.array([rng.uniform(0.06, 0.12)]), WINDOW: np.array([rng.uniform(0.28, 0.34)])}


def _paint(img: np.ndarray, labels: np.ndarray, below_roof_m: np.ndarray, ss: int, colours: dict[int, np.ndarray],
           blur: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    """Blend the painted classes (sky, windows) into a rendered uint8 image by their area coverage.

    ``labels`` / ``below_roof_m`` are per sub-sample (ss x the image size); the painted layer gets the same
    optical blur and noise as the renderer's image, so its edges look like the rest of the picture.
    """
    c = img.shape[-1]
    paint = np.zeros((*labels.shape, c), dtype=np.float32)
    alpha = np.zeros(labels.shape, dtype=np.float32)
    for cls, colour in colours.items():
        sel = labels == cls
        alpha[sel] = 1.0
        shade = colour[None, :].astype(np.float32)
        if cls == SKY:  # a sky a little brighter towards the horizon
            grad = np.clip(1.0 + 0.01 * below_roof_m[sel], 0.8, 1.05).astype(np.float32)
            paint[sel] = shade * grad[:, None]
        else:
            paint[sel] = shade
    alpha = block_mean(alpha, ss)
    paint = block_mean(paint, ss)
    alpha = cv2.GaussianBlur(alpha, (0, 0), blur)
    paint = cv2.GaussianBlur(paint, (0, 0), blur).reshape(*alpha.shape, c)
    base = img.astype(np.float32) / 255.0
    out = base * (1.0 - alpha[..., None]) + paint
    out = out * 255.0 + rng.normal(0, noise, out.shape) * alpha[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)


def _write_scene(out: Path, stem: str, scene: TrainingScene, jpeg_quality: int) -> None:
    cv2.imwrite(str(out / "rgb" / f"{stem}.jpg"), cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    cv2.imwrite(str(out / "thermal" / f"{stem}.png"), scene.thermal)
    cv2.imwrite(str(out / "masks" / f"{stem}.png"), scene.mask)


def generate_training_scenes(out_dir: str | Path, n_scenes: int = 24, seed: int = 0,
                             distance_range: tuple[float, float] = (20.0, 40.0), rig: SyntheticRig | None = None,
                             jpeg_quality: int = 95, progress: bool = True, **rig_kwargs: Any) -> Path:
    """Render ``n_scenes`` far facades with label masks into ``out_dir``; returns ``out_dir``.

    Layout::

        out_dir/rgb/scene_000.jpg  out_dir/thermal/scene_000.png  out_dir/masks/scene_000.png (labels 0..3)
        out_dir/classes.json       label → name and preview colour
        out_dir/scenes.json        each scene's distance, facade pose (board → RGB) and layout

    Args:
        rig: the synthetic rig (default ``make_rig(seed, **rig_kwargs)``: the rig of
            ``generate_dataset(seed=seed, **rig_kwargs)``).
        distance_range: facade distances, drawn uniformly (metres).
        seed: the scenes draw from their own generator (``seed + 2000``), so adding scenes never changes a
            flight that ``generate_dataset`` renders with the same seed.
    """
    out = Path(out_dir)
    rig = rig or make_rig(seed=seed, **rig_kwargs)
    renderer = SceneRenderer(rig)
    rng = np.random.default_rng(seed + 2000)
    for sub in ("rgb", "thermal", "masks"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    records = []
    for i in tqdm(range(n_scenes), desc="rendering training scenes", disable=not progress, unit="scene"):
        d = float(rng.uniform(*distance_range))
        scene = renderer.render(d, rng)
        stem = f"scene_{i:03d}"
        _write_scene(out, stem, scene, jpeg_quality)
        counts = np.bincount(scene.mask.ravel(), minlength=len(SCENE_CLASSES))
        records.append({"name": stem, "distance_m": d, "board_to_rgb": {"R": scene.pose[0].tolist(),
                                                                         "t_m": scene.pose[1].tolist()},
                        "layout": scene.layout.to_dict(), "label_pixels": counts.tolist()})
    (out / "classes.json").write_text(json.dumps(class_table(), indent=2) + "\n")
    (out / "scenes.json").write_text(json.dumps({"schema": _SCENES_SCHEMA, "seed": seed, "scenes": records}) + "\n")
    return out


def class_table(names: Sequence[str] = SCENE_CLASSES) -> dict[str, Any]:
    """``classes.json``: ``{"classes": [{"label", "name", "colour"}], "ignore_index": 255}``."""
    return {"classes": [{"label": i, "name": n, "colour": list(CLASS_COLOURS[i % len(CLASS_COLOURS)])}
                        for i, n in enumerate(names)], "ignore_index": 255,
            "frame": "raw thermal image (RGBTDataset mask_frame='thermal')"}

