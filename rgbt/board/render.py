"""Printable boards at true scale: 8-bit images (area-covered, anti-aliased) and SVG files in millimetres.

Board point (x, y) metres lies at pixel ``((x + margin_m) * px_per_m - 0.5, (y + margin_m) * px_per_m - 0.5)``
of a rendered image (OpenCV pixel centres), for every board type.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from rgbt.board.base import APRILTAG_DICTIONARIES, BoardLike
from rgbt.board.layout import charuco_dictionary, grid_xy

__all__ = [
    "board_svg",
    "pattern_svg",
    "render_board",
    "render_pattern",
    "render_tags",
    "tag_cells",
    "tags_svg",
    "write_print_files",
]


# ============================================================================================= AprilTags
def tag_cells(family: str, border_bits: int, tag_id: int) -> np.ndarray:
    """A tag's cell pattern as a bool array (True = black), shape (n, n), n = code + 2 * border."""
    d = cv2.aruco.getPredefinedDictionary(APRILTAG_DICTIONARIES[family])
    n = d.markerSize + 2 * border_bits
    img = cv2.aruco.generateImageMarker(d, int(tag_id), n, borderBits=border_bits)
    return img < 128


def render_tags(board: BoardLike, px_per_m: float, margin_m: float | None = None) -> tuple[np.ndarray, float]:
    """Render an AprilTag grid as an 8-bit image (black tags on white); see :func:`render_board`."""
    if margin_m is None:
        margin_m = max(board.tag_spacing_m, board.tag_size_m * 0.25)
    w_m, h_m = board.size_m
    W = int(np.ceil((w_m + 2 * margin_m) * px_per_m))
    H = int(np.ceil((h_m + 2 * margin_m) * px_per_m))
    # Supersample 4x then area-average: exact coverage to 1/16 px for any scale.
    ss = 4
    canvas = np.zeros((H * ss, W * ss), dtype=np.uint8)
    f = px_per_m * ss
    for tid in board.tag_ids:
        r, c = board.tag_grid_position(int(tid))
        cells = tag_cells(board.family, board.border_bits, int(tid))
        n = cells.shape[0]
        cell = board.tag_size_m / n
        x0 = margin_m + c * board.pitch_m
        y0 = margin_m + r * board.pitch_m
        for i, j in zip(*np.nonzero(cells), strict=True):
            xa, ya = int(round((x0 + j * cell) * f)), int(round((y0 + i * cell) * f))
            xb, yb = int(round((x0 + (j + 1) * cell) * f)), int(round((y0 + (i + 1) * cell) * f))
            canvas[ya:yb, xa:xb] = 255
    black = cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA)
    return (255 - black).astype(np.uint8), float(margin_m)


def tags_svg(board: BoardLike, margin_m: float | None = None) -> str:
    """SVG of an AprilTag grid in millimetres at true scale (black cells as merged rectangles per row)."""
    if margin_m is None:
        margin_m = max(board.tag_spacing_m, board.tag_size_m * 0.25)
    w_m, h_m = board.size_m
    W, H = (w_m + 2 * margin_m) * 1000, (h_m + 2 * margin_m) * 1000
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.3f}mm" height="{H:.3f}mm" '
        f'viewBox="0 0 {W:.3f} {H:.3f}">',
        f"<!-- rgbt board: {board.family} {board.rows}x{board.cols}, tag {board.tag_size_m * 1000:g} mm, "
        f"gap {board.tag_spacing_m * 1000:g} mm; black = vinyl -->",
        f'<rect x="0" y="0" width="{W:.3f}" height="{H:.3f}" fill="none" stroke="#cccccc" stroke-width="0.2"/>',
    ]
    for tid in board.tag_ids:
        r, c = board.tag_grid_position(int(tid))
        cells = tag_cells(board.family, board.border_bits, int(tid))
        n = cells.shape[0]
        cell = board.tag_size_m * 1000 / n
        x0 = (margin_m + c * board.pitch_m) * 1000
        y0 = (margin_m + r * board.pitch_m) * 1000
        d = []
        for i in range(n):
            j = 0
            while j < n:
                if cells[i, j]:
                    k = j
                    while k < n and cells[i, k]:
                        k += 1
                    d.append(f"M{x0 + j * cell:.3f} {y0 + i * cell:.3f}h{(k - j) * cell:.3f}"
                             f"v{cell:.3f}h{-(k - j) * cell:.3f}z")
                    j = k
                else:
                    j += 1
        parts.append(f'<path id="tag{int(tid)}" d="{"".join(d)}" fill="black"/>')
    parts.append("</svg>")
    return "\n".join(parts)


# ================================================================================ chessboards, circles, ChArUco
def _charuco_cells(board: BoardLike) -> list[tuple[int, int, int]]:
    """(square row, square col, marker id) of every marker, OpenCV's layout (top-left square black)."""
    legacy = bool(board.extra.get("legacy_pattern")) and board.rows % 2 == 0
    out = []
    k = 0
    for r in range(board.rows):
        for c in range(board.cols):
            black = (r + c) % 2 == (1 if legacy else 0)
            if not black:
                out.append((r, c, k))
                k += 1
    return out


def _shapes(board: BoardLike) -> tuple[list[tuple[float, float, float, float]], list[tuple[float, float, float]]]:
    """Black rectangles (x0, y0, x1, y1) and discs (x, y, radius) of a board, in metres."""
    rects: list[tuple[float, float, float, float]] = []
    discs: list[tuple[float, float, float]] = []
    if board.type == "chessboard":
        s = board.square_size_m
        hid = board.hidden_squares
        for r in range(board.rows + 1):
            for c in range(board.cols + 1):
                if hid and hid[0] <= r < hid[0] + hid[2] and hid[1] <= c < hid[1] + hid[3]:
                    continue
                if (r + c) % 2 == 0:
                    rects.append((c * s, r * s, (c + 1) * s, (r + 1) * s))
    elif board.type == "charuco":
        s, m = board.square_size_m, board.marker_size_m
        legacy = bool(board.extra.get("legacy_pattern")) and board.rows % 2 == 0
        for r in range(board.rows):
            for c in range(board.cols):
                if (r + c) % 2 == (1 if legacy else 0):
                    rects.append((c * s, r * s, (c + 1) * s, (r + 1) * s))
        d = cv2.aruco.getPredefinedDictionary(charuco_dictionary(board.dictionary))
        n = d.markerSize + 2
        cell = m / n
        for r, c, k in _charuco_cells(board):
            bits = cv2.aruco.generateImageMarker(d, k, n, borderBits=1) < 128
            x0 = c * s + (s - m) / 2
            y0 = r * s + (s - m) / 2
            for i, j in zip(*np.nonzero(bits), strict=True):
                rects.append((x0 + j * cell, y0 + i * cell, x0 + (j + 1) * cell, y0 + (i + 1) * cell))
    elif board.type == "circles":
        xy = grid_xy(board)
        nn = board.spacing_m if board.symmetric else board.spacing_m * math.sqrt(2)
        radius = float(board.extra.get("circle_diameter_m", 0.5 * nn)) / 2
        discs = [(float(x), float(y), radius) for x, y in xy]
    return rects, discs


def _default_margin(board: BoardLike) -> float:
    if board.type == "circles":
        return 1.5 * board.spacing_m
    return board.square_size_m if board.type == "chessboard" else 0.5 * board.square_size_m


def _extent(board: BoardLike) -> tuple[float, float, float, float]:
    """Drawn area (x0, y0, x1, y1) in metres: squares for chessboards / charuco, disc centres for circles."""
    w, h = board.size_m
    return 0.0, 0.0, w, h


def render_pattern(board: BoardLike, px_per_m: float, margin_m: float | None = None) -> tuple[np.ndarray, float]:
    """Render a chessboard / circles / charuco board as uint8 (black on white); see ``Board.render``.

    Board point (x, y) metres lies at pixel ``((x + margin_m) * px_per_m - 0.5, (y + margin_m) *
    px_per_m - 0.5)``. Edges are anti-aliased by 4x supersampling and area averaging.
    """
    if margin_m is None:
        margin_m = _default_margin(board)
    x0, y0, x1, y1 = _extent(board)
    W = int(math.ceil((x1 - x0 + 2 * margin_m) * px_per_m))
    H = int(math.ceil((y1 - y0 + 2 * margin_m) * px_per_m))
    ss = 4
    f = px_per_m * ss
    canvas = np.zeros((H * ss, W * ss), np.uint8)
    rects, discs = _shapes(board)
    for a, b, c, d in rects:
        xa, ya = int(round((a + margin_m) * f)), int(round((b + margin_m) * f))
        xb, yb = int(round((c + margin_m) * f)), int(round((d + margin_m) * f))
        canvas[ya:yb, xa:xb] = 255
    shift = 4
    for x, y, r in discs:
        cx = ((x + margin_m) * f - 0.5) * (1 << shift)
        cy = ((y + margin_m) * f - 0.5) * (1 << shift)
        cv2.circle(canvas, (int(round(cx)), int(round(cy))), int(round(r * f * (1 << shift))), 255, -1,
                   lineType=cv2.LINE_8, shift=shift)
    black = cv2.resize(canvas, (W, H), interpolation=cv2.INTER_AREA)
    return (255 - black).astype(np.uint8), float(margin_m)


def pattern_svg(board: BoardLike, margin_m: float | None = None) -> str:
    """SVG (millimetres, true scale) of a chessboard / circles / charuco board; black = print."""
    if margin_m is None:
        margin_m = _default_margin(board)
    x0, y0, x1, y1 = _extent(board)
    W, H = (x1 - x0 + 2 * margin_m) * 1000, (y1 - y0 + 2 * margin_m) * 1000
    mm = margin_m * 1000
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.3f}mm" height="{H:.3f}mm" viewBox="0 0 {W:.3f} {H:.3f}">',
        f"<!-- rgbt board: {board.type} {board.rows}x{board.cols} -->",
        f'<rect x="0" y="0" width="{W:.3f}" height="{H:.3f}" fill="white" stroke="#cccccc" stroke-width="0.2"/>',
    ]
    rects, discs = _shapes(board)
    d = "".join(f"M{a * 1000 + mm:.3f} {b * 1000 + mm:.3f}H{c * 1000 + mm:.3f}V{e * 1000 + mm:.3f}"
                f"H{a * 1000 + mm:.3f}z" for a, b, c, e in rects)
    if d:
        parts.append(f'<path d="{d}" fill="black"/>')
    for x, y, r in discs:
        parts.append(f'<circle cx="{x * 1000 + mm:.3f}" cy="{y * 1000 + mm:.3f}" r="{r * 1000:.3f}" fill="black"/>')
    parts.append("</svg>")
    return "\n".join(parts)


# ========================================================================================= any board
def render_board(board: BoardLike, px_per_m: float, margin_m: float | None = None) -> tuple[np.ndarray, float]:
    """Render any board as an 8-bit image (black on white); returns the image (H, W) and ``margin_m``.

    Board point (x, y) metres lies at pixel ``((x + margin_m) * px_per_m - 0.5, (y + margin_m) * px_per_m - 0.5)``
    (OpenCV pixel centres). Cells are filled by area coverage, so edges are anti-aliased and unbiased.
    """
    if board.type != "apriltag_grid":
        return render_pattern(board, px_per_m, margin_m)
    return render_tags(board, px_per_m, margin_m)


def board_svg(board: BoardLike, margin_m: float | None = None) -> str:
    """SVG of any board in millimetres at true scale (black = vinyl / print)."""
    if board.type != "apriltag_grid":
        return pattern_svg(board, margin_m)
    return tags_svg(board, margin_m)


def write_print_files(board: BoardLike, out_stem: str | Path, dpi: float = 300.0) -> tuple[Path, Path]:
    """Write ``<stem>.svg`` (mm, for a vinyl cutter) and ``<stem>.png`` at ``dpi``; returns both paths."""
    stem = Path(out_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    svg = stem.with_suffix(".svg")
    svg.write_text(board_svg(board))
    img, _ = render_board(board, px_per_m=dpi / 0.0254)
    png = stem.with_suffix(".png")
    Image.fromarray(img).save(png, dpi=(dpi, dpi))
    return svg, png
