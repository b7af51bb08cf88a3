"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import math
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from rgbt.board import Board, pattern_keypoint_positions, pattern_symmetries, pattern_valid_keys
from rgbt.calibration import CameraModel, RigCalibration, load_calibration, save_calibration
from rgbt.cli import main as cli_main
from rgbt.dataset import RGBTDataset
from rgbt.intrinsics import CameraCalibrationResult, save_camera
from rgbt.intrinsics.conics import board_circle_radius, projected_centroids
from rgbt.rig import PairPoints, match_keypoints
from rgbt.synthetic import SyntheticRig, facade_board, generate_dataset, load_ground_truth, make_rig, rotation_matrix


# --- io/calibration
def thermal_field(h: int = 96, w: int = 128) -> np.ndarray:
    """A smooth scalar field in [0, 1] with a gradient, a hot blob and a cold blob."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = 0.5 * x / (w - 1) + 0.2 * y / (h - 1)
    f += 0.35 * np.exp(-((x - 0.7 * w) ** 2 + (y - 0.4 * h) ** 2) / (2 * (0.12 * w) ** 2))
    f -= 0.15 * np.exp(-((x - 0.25 * w) ** 2 + (y - 0.7 * h) ** 2) / (2 * (0.1 * w) ** 2))
    return (f - f.min()) / (f.max() - f.min())


def apply_palette(lut: np.ndarray, f: np.ndarray) -> np.ndarray:
    """False-colour uint8 RGB of a scalar field in [0, 1] through a (L, 3) palette curve (nearest entry)."""
    idx = np.clip(np.round(f * (len(lut) - 1)), 0, len(lut) - 1).astype(int)
    return np.clip(np.round(lut[idx]), 0, 255).astype(np.uint8)


def jpeg_bytes(rgb: np.ndarray, quality: int = 92) -> bytes:
    """An (H, W, 3) uint8 RGB image encoded as JPEG."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def rank_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two arrays of the same size."""
    ra = np.argsort(np.argsort(a.ravel())).astype(float)
    rb = np.argsort(np.argsort(b.ravel())).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


# --- export/intrinsics/dataset



REPO = Path(__file__).resolve().parents[1]


def run_root(tmp_path_factory) -> Path:
    """A folder of this test run common to its xdist workers: ``getbasetemp().parent`` in a worker (the workers'
    temporary folders lie side by side in it), the session's own ``getbasetemp()`` without xdist."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def built_once(tmp_path_factory, name: str, build: Callable[[Path], object]) -> Path:
    """A folder ``build(folder)`` fills, built once per test run and shared by every xdist worker of the run.

    The first caller builds it under an exclusive lock on a file in the run's folder (:func:`run_root`); later
    callers wait on the lock and reuse it (a ``.done`` marker written last, so a build
    that failed is started again, not reused). Tests read these folders and never write into them.
    """
    root = run_root(tmp_path_factory)
    out, done = root / f"shared-{name}", root / f"shared-{name}.done"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            build(out)
            done.touch()
    return out


# ---- DataLoader workers in tests: OpenCV (and torch) already ran in the test process, and a forked worker can hang
# on their thread pools' locks (docs/DEVNOTES.md). "forkserver" starts workers from a clean server process that
# never ran them, like "spawn", but the server has imported torch and rgbt once (tests/conftest.py preloads them),
# so a worker starts in milliseconds instead of importing torch again (~2 s of CPU each).
WORKER_START = "forkserver"


# ---- speed: detections shared between tests that detect the same image the same way
_DETECTIONS: dict[tuple, object] = {}


def memo_detect(detect: Callable, store: Path | None = None) -> Callable:
    """``rgbt.detect.detect`` remembered: the same image content (its bytes, shape and dtype, wherever the file
    lies), board and options give a deep copy of the first result, with this call's ``path``.

    Results are kept in this process and, with ``store`` (a folder of this test run, common to its xdist workers),
    pickled there for the other workers of the run (written whole under a temporary name, then renamed; two
    workers that miss at once both detect and write the same result). Detection is deterministic, so a hit returns
    exactly what the call would; a call with ``debug_dir`` (it writes files) is always run. Only tests that ask
    for it (the ``shared_detections`` fixture) use it: the CLI and pipeline tests that calibrate the same rendered
    flights with different options.
    """
    import copy
    import inspect
    import json
    import pickle

    signature = inspect.signature(detect)

    def memo(image: np.ndarray, board: Board, **kwargs):
        if kwargs.get("debug_dir") is not None:
            return detect(image, board, **kwargs)
        arr = np.ascontiguousarray(image)
        bound = signature.bind(image, board, **kwargs)
        bound.apply_defaults()  # an option given at its default value is the same call as one left out
        opts = {k: str(v) for k, v in bound.arguments.items() if k not in ("image", "board", "path")}
        key = (f"{detect.__module__}.{detect.__qualname__}",  # a stand-in some test put there is another function
               hashlib.blake2b(arr.data, digest_size=16).hexdigest(), arr.shape, arr.dtype.str,
               json.dumps(board.to_dict(), sort_keys=True, default=str), tuple(sorted(opts.items())))
        if key not in _DETECTIONS:
            disk = None if store is None else store / (hashlib.blake2b(repr(key).encode(), digest_size=16).hexdigest()
                                                       + ".pkl")
            if disk is not None and disk.exists():
                _DETECTIONS[key] = pickle.loads(disk.read_bytes())
            else:
                _DETECTIONS[key] = detect(image, board, **kwargs)
                if disk is not None:
                    tmp = disk.with_name(f"{disk.name}.{os.getpid()}.tmp")
                    tmp.write_bytes(pickle.dumps(_DETECTIONS[key]))
                    os.replace(tmp, disk)
        out = copy.deepcopy(_DETECTIONS[key])
        out.path = None if kwargs.get("path") is None else str(kwargs["path"])
        return out

    memo.memo_of = detect  # marks a memo: detections_shared does not wrap one twice
    return memo


@contextlib.contextmanager
def detections_shared(store: Path | None) -> Iterator[None]:
    """``rgbt.detect.files.detect`` through :func:`memo_detect` while the block runs, for module and session
    fixtures (the builds of shared flights): they are set up before a test's function-scoped ``shared_detections``
    fixture, so without this their detections would be neither remembered nor taken from the store."""
    import rgbt.detect.files as files

    orig = files.detect
    if not hasattr(orig, "memo_of"):
        files.detect = memo_detect(orig, store=store)
    try:
        yield
    finally:
        files.detect = orig


# ---- export: a small rendered flight, clean and dirty copies
EXPORT_RIG = {"rgb_size": (800, 600), "thermal_size": (160, 128)}


def export_data(tmp_path_factory) -> Path:
    """clean/ (3 pairs + masks), dirty/ (3 pairs, a truncated JPEG with its twin, an RGB without twin).

    Rendered once per test run (``built_once``: the export test files share it; none writes into it).
    """
    return built_once(tmp_path_factory, "export", _fill_export_data)


def _fill_export_data(root: Path) -> None:
    flight = generate_dataset(root / "flight", n_board=0, n_facade=3, seed=0, progress=False, **EXPORT_RIG)
    save_calibration(make_rig(seed=0, **EXPORT_RIG).calibration(distance_m=30.0), root / "calibration.json")
    for kind in ("clean", "dirty"):
        shutil.copytree(flight / "facade/rgb", root / kind / "rgb")
        shutil.copytree(flight / "facade/thermal", root / kind / "thermal")
    jpeg = (root / "dirty/rgb/scene_000.jpg").read_bytes()
    (root / "dirty/rgb/scene_003.jpg").write_bytes(jpeg[:3000])  # truncated mid-scan
    shutil.copy(root / "dirty/thermal/scene_000.png", root / "dirty/thermal/scene_003.png")
    shutil.copy(root / "dirty/rgb/scene_001.jpg", root / "dirty/rgb/scene_004.jpg")  # no thermal twin
    (root / "clean/masks").mkdir()
    yy, xx = np.mgrid[0:128, 0:160]
    for i in range(3):
        cv2.imwrite(str(root / f"clean/masks/scene_{i:03d}.png"), ((yy // 32 + xx // 40 + i) % 5).astype(np.uint8))


def export_source(data: Path, kind: str = "clean", **kw) -> RGBTDataset:
    """The dataset of ``data/kind`` (``export_data``) at 30 m."""
    return RGBTDataset.from_folders(data / kind / "rgb", data / kind / "thermal", calibration=data / "calibration.json",
                                    distance_m=30.0, **kw)


def six_samples(data: Path) -> RGBTDataset:
    """The three clean pairs twice: six samples."""
    base = export_source(data)
    return RGBTDataset(base.samples * 2, data / "calibration.json", distance_m=30.0)


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def shard_shas(out: Path) -> dict[str, str]:
    """sha256 of every tar shard in an export folder, by name."""
    return {p.name: sha256_of(p) for p in sorted(out.glob("shard-*.tar"))}


def hidden_files(out: Path) -> list[Path]:
    """Hidden files left in an export folder (temporaries), the manifest lock aside."""
    return [p for p in out.rglob(".*") if p.name != ".lock"]


class WrappedDataset(torch.utils.data.Dataset):
    """A dataset that passes everything (attributes, length, samples) to the one it wraps: the base of the test
    datasets that misbehave at one index (``_at``)."""

    def __init__(self, ds, at: int):
        self._ds, self._at = ds, at

    def __getattr__(self, name):
        return getattr(self.__dict__["_ds"], name)

    def __len__(self):
        return len(self._ds)

    def __getitem__(self, i):
        return self._ds[i]


class InterruptedDataset(WrappedDataset):
    """The same dataset (same plan), but it raises at one index, or kills its own process there."""

    def __init__(self, ds, at: int, kill: bool = False):
        super().__init__(ds, at)
        self._kill = kill

    def __getitem__(self, i):
        if i == self._at:
            if self._kill:
                os.kill(os.getpid(), 9)
            raise RuntimeError(f"interrupted at sample {i}")
        return self._ds[i]


# ---- intrinsics: synthetic views of a board
FOCAL_TOL = {"rgb": 0.002, "thermal": 0.004}


def aim_points(n: int, rng: np.random.Generator) -> list[tuple[float, float]]:
    """Fractions of the frame to aim the board at: a 3x3 stratification plus the four corners."""
    cells = [(i, j) for i in range(3) for j in range(3)]
    corners = [(0.03, 0.03), (0.97, 0.03), (0.03, 0.97), (0.97, 0.97)]
    out = []
    for k in range(n):
        if k % 4 == 1:
            out.append(corners[(k // 4) % 4])
        else:
            i, j = cells[rng.integers(9)]
            out.append(((j + rng.uniform(0.1, 0.9)) / 3, (i + rng.uniform(0.1, 0.9)) / 3))
    return out


def board_poses(cam: CameraModel, board, n: int, rng: np.random.Generator, distance=(1.2, 2.6),
                max_tilt_deg: float = 45.0, aims=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board->camera poses: board centre on the ray through an aim pixel, 1.2-2.6 m, tilts up to 45 deg."""
    w, h = cam.image_size
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    poses = []
    for fu, fv in aims or aim_points(n, rng):
        ray = cam.undistort_points(np.array([[fu * (w - 1), fv * (h - 1)]]), to_normalized=True)[0]
        X = np.array([ray[0], ray[1], 1.0]) * rng.uniform(*distance)
        tilt = math.radians(max_tilt_deg) * math.sqrt(rng.uniform(0, 1))
        phi = rng.uniform(0, 2 * math.pi)
        R = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-25, 25)))
        poses.append((R, X - R @ centre))
    return poses


def observe(cam: CameraModel, board, pose, rng: np.random.Generator, noise_px: float, border: float = 4.0):
    """Keys and noisy pixels of the tag corners of every tag fully inside the frame (partial boards)."""
    R, t = pose
    keys = (board.tag_ids[:, None] * 5 + np.arange(4)).reshape(-1)
    Xc = board.keypoint_positions(keys) @ R.T + t
    uv = cam.project(Xc)
    w, h = cam.image_size
    inside = ((uv[:, 0] >= border) & (uv[:, 0] <= w - 1 - border) & (uv[:, 1] >= border)
              & (uv[:, 1] <= h - 1 - border) & (Xc[:, 2] > 0))
    # Beyond the lens model's valid field a barrel polynomial folds back: such points are not seen.
    back = cam.undistort_points(uv, to_normalized=True)
    inside &= np.linalg.norm(back - Xc[:, :2] / Xc[:, 2:3], axis=1) < 1e-6
    keep = np.repeat(inside.reshape(-1, 4).all(axis=1), 4)
    return keys[keep], uv[keep] + rng.normal(0.0, noise_px, (int(keep.sum()), 2))


def make_views(cam, board, n=24, seed=0, noise_px=0.25, with_poses=False, **pose_kw):
    """Noisy exact projections of ``n`` board views (those with at least 8 points), optionally with poses."""
    rng = np.random.default_rng(seed)
    poses = board_poses(cam, board, n, rng, **pose_kw)
    views = [observe(cam, board, p, rng, noise_px) for p in poses]
    keep = [i for i, v in enumerate(views) if len(v[0]) >= 8]
    if with_poses:
        return [views[i] for i in keep], [poses[i] for i in keep]
    return [views[i] for i in keep]


def views_by_camera_of(rig) -> dict[str, list]:
    """24 views (seed 1, 0.25 px noise) of the rig's board by each of its cameras."""
    return {name: make_views(camera_of(rig, name), rig.board, n=24, seed=1, noise_px=0.25)
            for name in ("rgb", "thermal")}


def interior(cells: np.ndarray) -> np.ndarray:
    """Covered cells without the outer ring of the grid."""
    inner = np.zeros_like(cells)
    inner[1:-1, 1:-1] = True
    return inner & cells


def camera_of(rig, name: str) -> CameraModel:
    return rig.rgb if name == "rgb" else rig.thermal


def focal_errors(result: CameraCalibrationResult, truth: CameraModel) -> np.ndarray:
    K = result.camera.K
    return np.abs(np.array([K[0, 0] / truth.K[0, 0], K[1, 1] / truth.K[1, 1]]) - 1)


def max_model_difference_px(fit: CameraModel, truth: CameraModel, coverage_cells: np.ndarray) -> float:
    """Largest pixel disagreement of the two models on rays through the covered part of the frame.

    As in mrcal, the two camera frames may differ by a small rotation (a principal-point error is
    mostly absorbed by the board poses), so the best-aligning rotation is fitted first.
    """
    from scipy.optimize import least_squares

    w, h = truth.image_size
    gr, gc = coverage_cells.shape
    uu, vv = np.meshgrid(np.linspace(0, w - 1, 4 * gc), np.linspace(0, h - 1, 4 * gr))
    g = np.stack([uu.ravel(), vv.ravel()], axis=1)
    cell = (np.minimum((g[:, 1] / h * gr).astype(int), gr - 1), np.minimum((g[:, 0] / w * gc).astype(int), gc - 1))
    g = g[coverage_cells[cell]]
    rays = truth.undistort_points(g, to_normalized=True)
    rays = np.c_[rays, np.ones(len(rays))]

    def diff(rvec):
        return (fit.project(rays @ cv2.Rodrigues(rvec)[0].T) - g).ravel()

    best = least_squares(diff, np.zeros(3), x_scale=1e-3)
    return float(np.max(np.linalg.norm(diff(best.x).reshape(-1, 2), axis=1)))


def copy_views(src: Path, dst: Path, n: int) -> Path:
    """Copy the first ``n`` files of ``src`` (by name) into ``dst``."""
    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.iterdir())[:n]:
        shutil.copy(p, dst / p.name)
    return dst


# --- rig/pairing/pipeline

# The paper's 5x7 board with two holes (rig B of the end-to-end tests).
PAPER_BOARD = Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12, 22), name="paper")


def visible(cam: CameraModel, X_cam: np.ndarray, border: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """(N, 5) bool per tag point: in front, inside the image and inside the lens model's valid field."""
    uv = cam.project(X_cam.reshape(-1, 3)).reshape(X_cam.shape[:-1] + (2,))
    back = cam.undistort_points(uv.reshape(-1, 2), to_normalized=True).reshape(uv.shape)
    xy = X_cam[..., :2] / X_cam[..., 2:3]
    w, h = cam.image_size
    return ((X_cam[..., 2] > 0) & (np.linalg.norm(back - xy, axis=-1) < 1e-6)
            & (uv[..., 0] >= border) & (uv[..., 0] <= w - 1 - border)
            & (uv[..., 1] >= border) & (uv[..., 1] <= h - 1 - border)), uv


def project_view(rig: SyntheticRig, board, R_b, t_b, rng, noise_rgb=0.15, noise_thermal=0.1, name="",
                 thermal_R=None, thermal_t=None) -> PairPoints:
    """Exact keypoints of one board pose in both cameras (+ noise) as ``PairPoints``."""
    ids = board.tag_ids
    P = board.tag_points(ids)
    X_r = P @ R_b.T + t_b
    R, t = (rig.R, rig.t) if thermal_R is None else (thermal_R, thermal_t)
    X_t = X_r @ R.T + t
    ok_r, uv_r = visible(rig.rgb, X_r)
    ok_t, uv_t = visible(rig.thermal, X_t)
    keys = 5 * ids[:, None] + np.arange(5)
    kr, ur = keys[ok_r.all(1)].ravel(), uv_r[ok_r.all(1)].reshape(-1, 2)
    kt, ut = keys[ok_t.all(1)].ravel(), uv_t[ok_t.all(1)].reshape(-1, 2)
    ur = ur + rng.normal(0, noise_rgb, ur.shape)
    ut = ut + rng.normal(0, noise_thermal, ut.shape)
    return match_keypoints(kr, ur, kt, ut, rig.rgb, rig.thermal, name=name)


def board_pairs(rig: SyntheticRig, n: int, seed: int, **kw) -> list[PairPoints]:
    """``n`` board views of the rig's own board as exact projections (+ noise), named view_000, ..."""
    rng = np.random.default_rng(seed)
    return [project_view(rig, rig.board, Rb, tb, rng, name=f"view_{i:03d}", **kw)
            for i, (Rb, tb) in enumerate(rig.board_poses(n, seed=seed))]


def facade_pairs(rig: SyntheticRig, n: int, seed: int, noise_rgb: float = 0.15) -> list[PairPoints]:
    """``n`` facade scenes 20-40 m away as exact projections (RGB noise only), named scene_0, ..."""
    rng = np.random.default_rng(seed)
    fb = facade_board()
    out = []
    for i, d in enumerate(np.linspace(20, 40, n)):
        Rb, tb = rig.facade_pose(float(d), rng, fb)
        out.append(project_view(rig, fb, Rb, tb, rng, noise_rgb=noise_rgb, noise_thermal=0.0, name=f"scene_{i}"))
    return out


def rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (degrees) of the rotation between two rotation matrices."""
    return math.degrees(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0]))


def calibrate_flight_argv(out: Path, cal: Path, extra=()) -> list[str]:
    """``rgbt calibrate`` arguments for a rendered flight: board pairs, facades as check scenes, d = 30 m."""
    return ["calibrate", "--board", str(out / "board.yaml"), "--rgb", str(out / "board/rgb"),
            "--thermal", str(out / "board/thermal"), "--out", str(cal), "--distance-m", "30",
            "--check-rgb", str(out / "facade/rgb"), "--check-thermal", str(out / "facade/thermal"),
            "--check-board", str(out / "facade_board.yaml"), "--no-progress", *extra]


def calibrate_flight(out: Path, extra=()) -> RigCalibration:
    """Run ``rgbt calibrate`` on a rendered flight (into ``out/calibration.json``) and load the result."""
    cal = out / "calibration.json"
    rc = cli_main(calibrate_flight_argv(out, cal, extra))
    assert rc == 0
    return load_calibration(cal)


def mini_flight(flight_dir: Path, tmp: Path, n: int = 3) -> tuple[Path, Path]:
    """A copy of the first ``n`` board pairs of a flight, plus the true cameras as one-camera files
    (``tmp/rgb_cam.json``, ``tmp/thermal_cam.json``); returns the RGB and thermal folders."""
    rgb, th = tmp / "rgb", tmp / "thermal"
    rgb.mkdir()
    th.mkdir()
    for i in range(n):
        shutil.copy(flight_dir / f"board/rgb/view_{i:03d}.jpg", rgb)
        shutil.copy(flight_dir / f"board/thermal/view_{i:03d}.png", th)
    truth = load_ground_truth(flight_dir)["rig"]
    save_camera(truth.rgb, tmp / "rgb_cam.json")
    save_camera(truth.thermal, tmp / "thermal_cam.json")
    return rgb, th


# --- detection (boards, tag detection, point targets: tests/test_board_*.py, test_detect_*.py) ---------------



# the AprilTag board of the detection tests; real images (when present) under ../shared/realdata
TAG_BOARD = Board(rows=4, cols=5, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(7,), name="test-board")
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"

# point-target boards of the pattern tests
CHESS = Board(rows=6, cols=9, type="chessboard", square_size_m=0.03)
CODED = Board(rows=9, cols=11, type="chessboard", square_size_m=0.0505, hidden_squares=(3, 4, 4, 4))
CIRCLES = Board(rows=6, cols=9, type="circles", spacing_m=0.03)
ACIRCLES = Board(rows=11, cols=4, type="circles", spacing_m=0.02, symmetric=False)
CHARUCO = Board(rows=6, cols=8, type="charuco", square_size_m=0.03, marker_size_m=0.022, dictionary="DICT_4X4_50")

# Two blow-ups were seen: detect() on a 160x120 crop with min_detect_px=1 tried to allocate 8.6 GB in the
# template fit's GaussianBlur, and detect_file() on a 1024x1024 16-bit TUM-VI frame once used 23 GB. Every
# buffer sized from corner coordinates is now bounded and degenerate hypotheses are dropped before use.
DEGENERATE_QUADS = {
    "nan": np.full((4, 2), np.nan),
    "inf": np.array([[0, 0], [np.inf, 0], [np.inf, np.inf], [0, np.inf]]),
    "huge": np.array([[0, 0], [1e9, 0], [1e9, 1e9], [0, 1e9]]),
    "far": np.array([[0, 0], [40, 0], [40, 40], [0, 40]]) + 1e7,
    "whole_image_x4": np.array([[-1500, -1500], [2500, -1500], [2500, 2500], [-1500, 2500]], float),
    "point": np.full((4, 2), 100.0),
    "collinear": np.array([[100, 100], [200, 100], [300, 100], [400, 100]], float),
    "bow_tie": np.array([[100, 100], [200, 200], [200, 100], [100, 200]], float),
    "sliver": np.array([[100, 100], [900, 100], [900, 101], [100, 101]], float),
    "beyond_horizon": np.array([[100, 100], [200, 100], [1e6, 1e6], [100, 200]], float),
}


def board_homography(board: Board, size: tuple[int, int], f: float, dist_m: float, rx: float = 0.0,
                     ry: float = 0.0, rz: float = 0.0, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Board metres (x, y, 1) → image pixels (OpenCV convention) for a pinhole camera looking at the board."""
    w, h = size
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    R, _ = cv2.Rodrigues(np.deg2rad(np.array([rx, ry, rz], float)))
    c = np.array([*np.asarray(board.size_m) / 2, 0.0])
    t = np.array([0.0, 0.0, dist_m]) - R @ c
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    H = np.array([[1, 0, shift[0]], [0, 1, shift[1]], [0, 0, 1]]) @ H
    return H / H[2, 2]


def render_board_image(board: Board, H: np.ndarray, size: tuple[int, int], *, blur: float = 0.0,
                       noise: float = 0.0, invert: bool = False, lo: float = 0.0, hi: float = 255.0,
                       ramp: float = 0.0, dtype: type = np.uint8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Exact-truth render: the board texture warped at 4x and area-averaged down, then blur and noise.

    Returns the image and the true pixels (N, 5, 2) of TL, TR, BR, BL, centre of every tag.
    """
    w, h = size
    ss = 4
    # texture resolution: finer than the finest image scale over the board
    bw, bh = board.size_m
    probe = np.array([[0, 0], [bw, 0], [bw, bh], [0, bh]], float)
    d = 1e-3
    scale = max(np.linalg.norm(cv2.perspectiveTransform((probe + [d, 0])[None], H)[0]
                               - cv2.perspectiveTransform(probe[None], H)[0], axis=1).max() / d,
                np.linalg.norm(cv2.perspectiveTransform((probe + [0, d])[None], H)[0]
                               - cv2.perspectiveTransform(probe[None], H)[0], axis=1).max() / d)
    ppm = 1.5 * ss * scale
    tex, m = board.render(ppm)
    A = np.array([[1 / ppm, 0, 0.5 / ppm - m], [0, 1 / ppm, 0.5 / ppm - m], [0, 0, 1]])  # texture px -> m
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])  # image px -> 4x px
    big = cv2.warpPerspective(tex, S @ H @ A, (w * ss, h * ss), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if invert:
        img = 1.0 - img
    if ramp:
        yy, xx = np.mgrid[0:h, 0:w]
        img = img + ramp * (xx / w + 0.5 * np.sin(3.0 * yy / h))
    img = lo + (hi - lo) * img
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        img = np.clip(np.round(img), info.min, info.max)
    P = board.tag_points()
    pts = np.concatenate([P[..., :2], np.ones(P.shape[:2] + (1,))], axis=-1) @ H.T
    return img.astype(dtype), pts[..., :2] / pts[..., 2:]


def corner_errors(det, board: Board, truth: np.ndarray) -> np.ndarray:
    """Corner errors (M*4, 2) of the detected tags against the truth (N, 5, 2) ordered like board.tag_ids."""
    k = np.searchsorted(board.tag_ids, det.ids)
    assert np.array_equal(board.tag_ids[k], det.ids)
    return (det.corners - truth[k, :4]).reshape(-1, 2)


def rms_px(e: np.ndarray) -> float:
    """Root mean square length of (..., 2) pixel errors."""
    return float(np.sqrt((e**2).sum(axis=-1).mean()))


def rig_board_views(rig) -> list:
    """Three rendered board views of the project's synthetic rig (RGB 2400x1800, thermal 640x512)."""
    poses = rig.board_poses(9, seed=11)
    rng = np.random.default_rng(7)
    return [rig.render_board_view(poses[i], rng) for i in (0, 4, 7)]


def write_detect_images(out: Path) -> Path:
    """A folder of detection inputs: a 16-bit thermal view of TAG_BOARD, a blank image, a broken PNG, board.yaml."""
    size = (640, 480)
    img, _ = render_board_image(TAG_BOARD, board_homography(TAG_BOARD, size, 700, 1.0, rx=15), size, blur=0.8,
                                invert=True)
    cv2.imwrite(str(out / "thermal_1.png"), (img.astype(np.uint16) * 100 + 3000))  # 16-bit thermal
    cv2.imwrite(str(out / "blank.png"), np.full((480, 640), 90, np.uint8))
    (out / "broken.png").write_bytes(b"\x89PNG not really")
    (out / "board.yaml").write_text(yaml.safe_dump(TAG_BOARD.to_dict()))
    return out


def pattern_homography(src_wh, dst_wh, rot_deg=0.0, persp=0.0, scale=1.0, shift=(0.0, 0.0)) -> np.ndarray:
    """Board image -> camera image: centre, rotate, tilt, scale, move."""
    w, h = src_wh
    W, H = dst_wh
    a = np.deg2rad(rot_deg)
    c = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1.0]])
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [persp / w, 0.3 * persp / h, 1]])
    T = np.array([[scale, 0, W / 2 + shift[0]], [0, scale, H / 2 + shift[1]], [0, 0, 1.0]])
    return T @ R @ c


def pattern_view(board, ppm, H, size=(640, 480), blur=1.0, noise=2.0, invert=False, contrast=1.0, seed=0):
    """Warped rendering of a point-target board and the true pixel of every detectable keypoint (keys ascending)."""
    img, margin = board.render(px_per_m=ppm)
    out = cv2.warpPerspective(img.astype(np.float32), H, size, flags=cv2.INTER_LINEAR, borderValue=200)
    if blur:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    out = 128 + contrast * (out - 128)
    if invert:
        out = 255 - out
    out += np.random.default_rng(seed).normal(0, noise, out.shape)
    keys = pattern_valid_keys(board)
    X = (pattern_keypoint_positions(board, keys)[:, :2] + margin) * ppm - 0.5
    return np.clip(out, 0, 255).astype(np.uint8), keys, cv2.perspectiveTransform(X[None], H)[0]


def label_error(board, res, keys, uv):
    """Median pixel error under each board symmetry (index 0 = identity), for the points found."""
    out = []
    for perm in pattern_symmetries(board):
        inv = np.full(len(perm), -1)
        inv[perm[keys]] = keys
        truth = uv[np.searchsorted(keys, inv[res.keys])]
        out.append(float(np.median(np.linalg.norm(res.points - truth, axis=1))))
    return out


def upright(board, res) -> float:
    """x axis of the board's labels, in the image: its cosine with the image's +x direction."""
    X = pattern_keypoint_positions(board, res.keys)[:, :2]
    H, _ = cv2.findHomography(X, res.points, 0)
    p = cv2.perspectiveTransform(np.array([[[0.0, 0.0], [0.01, 0.0]]]) + X.mean(0), H)[0]
    d = p[1] - p[0]
    return float(d[0] / np.linalg.norm(d))


# ---- shards/dataset work: an export that pauses mid-shard, hand-made tars
class PausedDataset(WrappedDataset):
    """The same dataset (same plan); at one index it writes ``ready`` (its pid) and waits until ``go`` exists."""

    def __init__(self, ds, at: int, ready: Path, go: Path):
        super().__init__(ds, at)
        self._ready, self._go = Path(ready), Path(go)

    def __getitem__(self, i):
        if i == self._at:
            import time

            self._ready.write_text(str(os.getpid()))
            deadline = time.monotonic() + 240
            while not self._go.exists():
                if time.monotonic() > deadline:
                    raise RuntimeError("PausedDataset: nobody said go")
                time.sleep(0.05)
        return self._ds[i]


def start_paused_export(data: Path, out: Path, ready: Path, go: Path, at: int = 4):
    """A subprocess exporting ``six_samples`` (3 per shard) into ``out`` that pauses at sample ``at``.

    Returns the ``Popen`` once it is paused (it holds the export's job lock then).
    """
    import subprocess
    import sys
    import time

    code = f"""
import sys
sys.path.insert(0, {str(REPO)!r}); sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from helpers import PausedDataset, six_samples
from rgbt.export import export_dataset
ds = PausedDataset(six_samples(Path({str(data)!r})), at={at}, ready=Path({str(ready)!r}), go=Path({str(go)!r}))
export_dataset(ds, {str(out)!r}, samples_per_shard=3, progress=False)
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"the paused export did not start: {proc.communicate()[1]}")
        time.sleep(0.05)
    return proc


def make_tar(path: Path, members: dict[str, bytes]) -> Path:
    """A tar file with the given members (name -> bytes), in that order."""
    import io
    import tarfile

    with tarfile.open(path, "w") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


def folder_snapshot(out: Path) -> dict[str, tuple[int, int, str]]:
    """(size, mtime_ns, sha256) of every file under ``out``, hidden ones included, by relative path."""
    return {str(p.relative_to(out)): (p.stat().st_size, p.stat().st_mtime_ns, sha256_of(p))
            for p in sorted(out.rglob("*")) if p.is_file()}


# --- hostile inputs: decompression bombs crafted byte by byte
def png_chunk(kind: bytes, payload: bytes) -> bytes:
    """One PNG chunk: length, type, payload and its CRC."""
    import struct
    import zlib

    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bomb(width: int = 60000, height: int = 60000, rows: int = 4) -> bytes:
    """A tiny 8-bit grey PNG whose IHDR claims ``width x height`` but whose data holds only ``rows`` rows."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * ((1 + width) * rows), 9)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", idat) + png_chunk(b"IEND", b"")


def flat_png(width: int, height: int, block_rows: int = 256) -> bytes:
    """A genuine all-black 8-bit grey PNG of any size, built without holding its pixels (a 30000x30000 one is
    ~0.9 MB and takes a second): blocks of rows are deflated once and repeated (after a full flush a deflate
    block refers to nothing before it), and the Adler-32 of all-zero data is computed in closed form."""
    import struct
    import zlib

    block_rows = max(1, min(block_rows, height))
    row = b"\x00" * (1 + width)  # filter byte 0, then the pixels
    n_blocks, rest = divmod(height, block_rows)
    c = zlib.compressobj(9)
    first = c.compress(row * block_rows) + c.flush(zlib.Z_FULL_FLUSH)
    again = c.compress(row * block_rows) + c.flush(zlib.Z_FULL_FLUSH)
    c2 = zlib.compressobj(9)
    c2.compress(row * block_rows)
    c2.flush(zlib.Z_FULL_FLUSH)
    assert c2.compress(row * block_rows) + c2.flush(zlib.Z_FULL_FLUSH) == again  # deterministic after a flush
    tail = (c.compress(row * rest) if rest else b"") + c.flush(zlib.Z_FINISH)
    n = (1 + width) * height
    adler = ((n % 65521) << 16) | 1  # Adler-32 of n zero bytes: a = 1, b = n mod 65521
    stream = first + again * (n_blocks - 1) + tail[:-4] + struct.pack(">I", adler)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", stream) + png_chunk(b"IEND", b"")


def jpeg_with_size(jpeg: bytes, width: int, height: int) -> bytes:
    """A JPEG with its start-of-frame header patched to claim ``width x height`` (the data stays as it was)."""
    import struct

    i = 2
    while i + 4 <= len(jpeg):
        marker = jpeg[i + 1]
        (length,) = struct.unpack(">H", jpeg[i + 2 : i + 4])
        if marker in (0xC0, 0xC1, 0xC2):
            return jpeg[: i + 5] + struct.pack(">HH", height, width) + jpeg[i + 9 :]
        i += 2 + length
    raise AssertionError("no SOF segment")


# --- demo/report/preview (issue 14): a small calibration with its sidecar, rendered pairs for the overlays
def small_report_rig() -> SyntheticRig:
    """The default rig's geometry at small image sizes (RGB 480x360, thermal 160x128): quick to render."""
    return make_rig(0, rgb_size=(480, 360), thermal_size=(160, 128))


def report_calibration(rig: SyntheticRig, out: Path, n_pairs: int = 12, n_checks: int = 3,
                       render: bool = True) -> Path:
    """``out/calibration.json`` + its sidecar from exact projections (``calibrate_rig``, d = 30 m, check scenes);
    with ``render``, the held-out pairs and the check scenes are rendered into ``out`` and named in the evidence."""
    from rgbt.rig.calibrate import calibrate_rig
    from rgbt.sidecar import save_calibration_split

    pairs, checks = board_pairs(rig, n_pairs, seed=3), facade_pairs(rig, n_checks, seed=4)
    views = [(p.name, *p.rgb_all) for p in pairs]
    tviews = [(p.name, *p.thermal_all) for p in pairs]
    res = calibrate_rig(pairs, rig.rgb, rig.thermal, rig.board, distance_m=30.0, checks=checks, rgb_views=views,
                        thermal_views=tviews)
    calib = res.calibration
    evidence: dict = {"pairs": {}, "checks": {}}
    if render:
        poses = dict(zip([p.name for p in pairs], rig.board_poses(n_pairs, seed=3), strict=True))
        for name in res.heldout_pairs:
            view = rig.render_board_view(poses[name], 0)
            R_b, t_b = poses[name]
            evidence["pairs"][name] = {**_write_pair(out, name, view), "plane_normal": R_b[:, 2].tolist(),
                                       "plane_distance_m": float(R_b[:, 2] @ t_b), "distance_m": float(t_b[2])}
        for i, d in enumerate(np.linspace(20, 40, n_checks)):
            view = rig.render_facade_view(float(d), i)
            evidence["checks"][f"scene_{i}"] = {**_write_pair(out, f"scene_{i}", view), "distance_m": float(d)}
    save_calibration_split(calib, out / "calibration.json", evidence=evidence)
    return out / "calibration.json"


def _write_pair(out: Path, name: str, view) -> dict:
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "thermal").mkdir(parents=True, exist_ok=True)
    rgb, th = out / "rgb" / f"{name}.jpg", out / "thermal" / f"{name}.png"
    cv2.imwrite(str(rgb), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(th), view.thermal)
    return {"rgb": str(rgb), "thermal": str(th)}


# --- circle grids as photographed, unbiased centres (issue 9; tests/test_detect_points_circles_grid.py,
# tests/test_intrinsics_conics.py) ------------------------------------------------------------------------
# the shared real set's board: a 4 x 3 symmetric grid, diameter 0.78 of the spacing
BIG_CIRCLES = Board(rows=3, cols=4, type="circles", spacing_m=0.09, extra={"circle_diameter_m": 0.07})
# like the held-out thermal set: diameter 2/3 of the spacing
THERMAL_CIRCLES = Board(rows=3, cols=4, type="circles", spacing_m=0.09, extra={"circle_diameter_m": 0.06})
ASYM_CIRCLES = Board(rows=7, cols=3, type="circles", spacing_m=0.03, symmetric=False,
                     extra={"circle_diameter_m": 0.03})  # diameter 0.71 of the nearest-neighbour spacing


def circle_rig(board: Board, seed: int = 0, k1: float = -0.45, k2: float = 0.2, thermal_ink: str = "hot",
               rgb_size: tuple[int, int] = (320, 240), **kw) -> SyntheticRig:
    """A rig whose thermal camera has strong barrel distortion (k1, k2; fx = 0.69 of the width, as the
    held-out thermal circle set), for circle-grid views; a small RGB image by default (rendered, unused)."""
    return make_rig(seed, rgb_size=rgb_size, thermal_focal=(0.69, 0.69), thermal_dist=(k1, k2), board=board,
                    thermal_ink=thermal_ink, **kw)


def circle_views(rig: SyntheticRig, board: Board, n: int, seed: int = 1, fill=(0.4, 0.8), camera="thermal", **kw):
    """``n`` rendered views with the board close to ``camera`` (every circle in view), and their poses."""
    poses = rig.filling_poses(n, seed=seed, camera=camera, fill=fill, board=board, **kw)
    return [rig.render_board_view(p, 100 * seed + i, board=board) for i, p in enumerate(poses)], poses


def true_centroids(rig: SyntheticRig, board: Board, camera: str, pose, keys) -> np.ndarray:
    """Exact area centroids (M, 2) of the imaged circles ``keys`` (what a detector should measure)."""
    R, t = rig.to_camera(camera, *pose)
    _c, cen, _a, _ = projected_centroids(board, keys, rig.camera(camera), cv2.Rodrigues(R)[0], t,
                                         board_circle_radius(board))
    return cen


# ---- ray/layouts work: crafted shards whose pickles would leave a marker file, Ray test helpers
class MarkerPayload:
    """Pickles as ``Path(marker).touch()``: a reader that unpickles it leaves the marker file behind."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def crafted_shard(path: Path, marker: Path, kind: str = "npy") -> Path:
    """A shard shaped like rgbt's (KEY.rgb.npy, KEY.thermal.npy, KEY.json) whose array member carries a pickle.

    ``kind="npy"``: ``rgb.npy`` is an object array (a pickle inside the .npy); ``"pth"``: a v1
    ``image.pth`` member holding the payload (torch.save).
    """
    import io

    buf = io.BytesIO()
    if kind == "npy":
        arr = np.empty(1, dtype=object)
        arr[0] = MarkerPayload(marker)
        np.save(buf, arr, allow_pickle=True)
        name = "x.rgb.npy"
    else:
        torch.save({"image": MarkerPayload(marker)}, buf)
        name = "x.image.pth"
    thermal = io.BytesIO()
    np.save(thermal, np.zeros((2, 3), np.uint8))
    meta = b'{"encoding": {"rgb": {"dtype": "uint8", "offset": 0, "divisor": 255}, "thermal": {"dtype": "uint8", ' \
           b'"offset": 0, "divisor": 255}}}'
    return make_tar(path, {name: buf.getvalue(), "x.thermal.npy": thermal.getvalue(), "x.json": meta})


class KillOnceDataset(torch.utils.data.Dataset):
    """The same dataset (same plan); at index ``at`` the first process to get there kills itself (SIGKILL).

    ``marker`` (created just before) says it happened; later attempts (a retried Ray task) read normally.
    """

    def __init__(self, ds, at: int, marker: Path):
        self._ds, self._at, self._marker = ds, at, Path(marker)

    def __getattr__(self, name):
        if "_ds" not in self.__dict__:  # while unpickling (a Ray worker): no attributes yet
            raise AttributeError(name)
        return getattr(self.__dict__["_ds"], name)

    def __len__(self):
        return len(self._ds)

    def __getitem__(self, i):
        if i == self._at and not self._marker.exists():
            self._marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), 9)
        return self._ds[i]


class PausingDataset(PausedDataset):
    """``PausedDataset`` that also unpickles in a Ray worker (no attribute lookups before its state is set)."""

    def __getattr__(self, name):
        if "_ds" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.__dict__["_ds"], name)


# --- geometry per sample (issue 12: DJI XMP, planes, depth, registration score) ---------------------------------
from rgbt.synthetic_ground import warp_errors  # noqa: E402 - this block's own import


def realdata_path(*parts: str) -> Path | None:
    """A file of the shared real data (``$RGBT_REALDATA``, else ../shared/realdata beside the checkout, else
    /work/shared/realdata), or None when it is absent."""
    roots = [Path(os.environ["RGBT_REALDATA"])] if os.environ.get("RGBT_REALDATA") else []
    here = Path(__file__).resolve().parents[1]
    roots += [here.parent / "shared" / "realdata", here.parents[1] / "shared" / "realdata"]
    for r in roots:
        if (r.joinpath(*parts)).is_file():
            return r.joinpath(*parts)
    return None


_GEOM_RIGS: dict[tuple, SyntheticRig] = {}


def geometry_rig(seed: int = 0, rgb_size: tuple[int, int] = (960, 720), thermal_size: tuple[int, int] = (640, 512),
                 baseline_m: float = 0.06) -> SyntheticRig:
    """A synthetic rig for the per-sample geometry tests (cached): 6 cm baseline unless given."""
    key = (seed, rgb_size, thermal_size, baseline_m)
    if key not in _GEOM_RIGS:
        _GEOM_RIGS[key] = make_rig(seed=seed, rgb_size=rgb_size, thermal_size=thermal_size, baseline_m=baseline_m)
    return _GEOM_RIGS[key]


def truth_errors(rig: SyntheticRig, scene, warp, **geometry) -> tuple[np.ndarray, np.ndarray]:
    """Per truth point of a ``rgbt.synthetic_ground`` scene: output-pixel error of ``warp`` with ``plane=`` or
    ``depth=`` (or its own geometry), and the thermal output row of each point used."""
    m, ok = warp.rgb_sample_points(**geometry)
    err, idx = warp_errors(rig, scene, m.double().numpy(), ok.numpy())
    rows = rig.thermal.undistort_points(scene.thermal_uv[idx])[:, 1]
    return err, rows


def rms_of(err: np.ndarray) -> float:
    return float(np.sqrt((np.linalg.norm(err, axis=1) ** 2).mean()))


# --- tolerances and independent derivations (issue 13: tests that catch regressions) -------------------------
def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (degrees) of the rotation between two rotation matrices, exact for small angles: ``sin θ`` is
    ``|D - Dᵀ|_F / (2√2)`` for ``D = Ra Rbᵀ`` (``rot_err_deg`` through cv2.Rodrigues reads 0 below 1e-5 rad)."""
    D = np.asarray(Ra, np.float64) @ np.asarray(Rb, np.float64).T
    return math.degrees(math.asin(min(1.0, float(np.linalg.norm(D - D.T)) / (2 * math.sqrt(2)))))


def project_by_hand(cam: CameraModel, X_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) -> distorted pixels (N, 2) by the lens equations written out here (OpenCV's
    Brown-Conrady radtan/rational model, or Kannala-Brandt for ``fisheye``), not through ``CameraModel.project`` /
    ``cv2.projectPoints``: an independent truth for the synthetic generator."""
    X = np.asarray(X_cam, np.float64).reshape(-1, 3)
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    d = np.zeros(8)
    d[: min(8, len(cam.dist_coeffs))] = np.asarray(cam.dist_coeffs, np.float64)[:8]
    if cam.model == "fisheye":
        r = np.hypot(x, y)
        th = np.arctan(r)
        th_d = th * (1 + d[0] * th**2 + d[1] * th**4 + d[2] * th**6 + d[3] * th**8)
        s = np.where(r > 0, th_d / np.where(r > 0, r, 1.0), 1.0)
        xd, yd = x * s, y * s
    else:
        if len(cam.dist_coeffs) > 8:
            raise NotImplementedError("thin-prism / tilt terms are not written out here")
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        r2 = x * x + y * y
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = cam.K
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


# --- geometry per sample: a DJI-named drone flight of ground scenes -------------------------------------------
from rgbt.synthetic_ground import ground_scene, write_ground_scene  # noqa: E402 - this block's own import


def write_drone_flight(rig, root: Path, poses, yaw_step_deg: float) -> tuple[Path, list]:
    """DJI-named ground pairs ``rgb/DJI_000i_W.JPG`` + ``thermal/DJI_000i_T.png`` with XMP, one per
    (altitude, pitch, roll) in ``poses`` (yaw i × ``yaw_step_deg``), plus ``DJI_0009`` at 20 m nadir without any
    metadata; the calibration at 30 m. Returns (calibration path, the scenes of ``poses``)."""
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "thermal").mkdir(parents=True, exist_ok=True)
    scenes = []
    for i, (alt, pitch, roll) in enumerate(poses):
        s = ground_scene(rig, alt, pitch, roll, yaw_step_deg * i, seed=i)
        write_ground_scene(s, root / "rgb" / f"DJI_000{i}_W.JPG", root / "thermal" / f"DJI_000{i}_T.png")
        scenes.append(s)
    s = ground_scene(rig, 20.0, -90.0, seed=9)
    write_ground_scene(s, root / "rgb" / "DJI_0009_W.JPG", root / "thermal" / "DJI_0009_T.png", xmp_in=())
    return save_calibration(rig.calibration(30.0), root / "calibration.json"), scenes
