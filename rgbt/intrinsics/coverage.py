"""Step 4b: coverage of an image grid and of the frame's four corners by the used points."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rgbt.intrinsics.result import Coverage

__all__ = ["image_coverage"]


def image_coverage(points_uv: np.ndarray | Sequence[np.ndarray], image_size: tuple[int, int],
                   grid: tuple[int, int] = (8, 6)) -> Coverage:
    """Which cells of a ``grid`` = (cols, rows) over the image hold at least one point, and the corners."""
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in points_uv]) \
        if not isinstance(points_uv, np.ndarray) else points_uv.reshape(-1, 2)
    w, h = image_size
    gc, gr = grid
    cells = np.zeros((gr, gc), dtype=bool)
    if len(pts):
        col = np.clip(np.floor((pts[:, 0] + 0.5) / w * gc).astype(int), 0, gc - 1)
        rw = np.clip(np.floor((pts[:, 1] + 0.5) / h * gr).astype(int), 0, gr - 1)
        cells[rw, col] = True
    corners = {"top-left": bool(cells[0, 0]), "top-right": bool(cells[0, -1]),
               "bottom-left": bool(cells[-1, 0]), "bottom-right": bool(cells[-1, -1])}
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    half_diag = math.hypot(w, h) / 2
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1)) / half_diag) if len(pts) else 0.0
    return Coverage((gc, gr), cells, corners, radius)

