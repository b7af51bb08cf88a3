"""Circle grids (symmetric or asymmetric): ``findCirclesGrid`` with a blob detector sized to the image, dark
and bright circles (thermal boards show heated circles bright)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.explain import image_quality, quality_words
from rgbt.detect.points.labels import orient_labels
from rgbt.detect.points.result import PatternResult, as_u8, empty_result, pattern_result
from rgbt.errors import DetectionError

__all__ = ["find_circles"]

def _blob_detector(shape: tuple[int, int], color: int) -> cv2.SimpleBlobDetector:
    p = cv2.SimpleBlobDetector_Params()
    h, w = shape
    p.filterByColor = True
    p.blobColor = color
    p.filterByArea = True
    p.minArea = 4.0
    p.maxArea = 0.05 * h * w
    p.minDistBetweenBlobs = 2.0
    p.filterByCircularity = False
    p.filterByConvexity = True
    p.minConvexity = 0.8
    p.filterByInertia = True
    p.minInertiaRatio = 0.1
    return cv2.SimpleBlobDetector_create(p)


def find_circles(gray: np.ndarray, board: Board, *, polarity: str = "auto") -> PatternResult:
    """Circle-grid centres (symmetric or asymmetric) in an 8-bit grey image.

    Args:
        polarity: "dark" (dark circles on a light board, as printed), "bright" (heated circles on a
            cold board, as thermal cameras often see them) or "auto" (both, dark first).

    Returns:
        ``PatternResult`` with keys = circle indices, ascending, ``info["polarity"]``.
    """
    gray = as_u8(gray)
    h, w = gray.shape
    n_r, n_c = board.rows, board.cols
    base = cv2.CALIB_CB_SYMMETRIC_GRID if board.symmetric else cv2.CALIB_CB_ASYMMETRIC_GRID
    kind = "symmetric" if board.symmetric else "asymmetric"
    info: dict[str, Any] = {"pattern": f"circles {n_c}x{n_r} {kind}"}
    pols = {"auto": ("dark", "bright"), "dark": ("dark",), "bright": ("bright",)}.get(polarity)
    if pols is None:
        raise DetectionError(f"polarity must be 'auto', 'dark' or 'bright', got {polarity!r}")
    counts = {}
    for pol in pols:
        det = _blob_detector((h, w), 0 if pol == "dark" else 255)
        for extra in (0, cv2.CALIB_CB_CLUSTERING):
            try:
                ok, centers = cv2.findCirclesGrid(gray, (n_c, n_r), None, flags=base | extra, blobDetector=det)
            except cv2.error:
                ok, centers = False, None
            if ok and centers is not None and len(centers) == n_r * n_c:
                pts = centers.reshape(-1, 2).astype(np.float64)
                keys, oinfo = orient_labels(board, np.arange(n_r * n_c), pts)
                if keys is None:
                    continue
                info.update(method="findCirclesGrid" + ("+clustering" if extra else ""), polarity=pol, **oinfo)
                return pattern_result(keys, pts, (w, h), "", info)
        counts[pol] = len(det.detect(gray))
    found = ", ".join(f"{n} {p}" for p, n in counts.items())
    need = n_r * n_c
    if max(counts.values()) == 0:
        why = "no circle-like blobs found"
        q = quality_words(image_quality(gray))
        why += f" ({q})" if q else ""
    elif max(counts.values()) < need:
        why = (f"only {found} circle-like blobs found, the {n_c} x {n_r} grid needs {need}: "
               "board partly outside the image, occluded, or circles too small")
    else:
        why = (f"{found} circle-like blobs found but no {n_c} x {n_r} {kind} grid among them "
               "(clutter around the board, strong perspective, or wrong rows/cols/symmetric in the board file)")
    info["blobs"] = counts
    return empty_result((w, h), why, info)
