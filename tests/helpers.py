"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations

# --- detection (boards, tag detection, point targets: tests/test_board_*.py, test_detect_*.py) ---------------
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from rgbt.board import Board, pattern_keypoint_positions, pattern_symmetries, pattern_valid_keys  # noqa: E402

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
