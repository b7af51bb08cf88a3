"""Circle grids (symmetric or asymmetric), dark or bright circles (thermal boards often show hot circles).

1. Candidates (``ellipses``): contours of several binarisations fitted with ellipses and filtered by
   convexity, fill and ellipse residual, with size limits from the image (big circles, up to the board
   filling the frame, are fine).
2. The grid (``lattice``): a lattice grown from a seed cell over the candidates by local homographies
   (perspective and strong lens distortion only bend it smoothly), then placed on the board's layout.
   ``cv2.findCirclesGrid`` (blob detector sized to the image) is the fallback.
3. Labels (``labels``): among the board's symmetric labellings, the front-facing, most upright one.
4. Centres: each circle's sub-pixel *area centroid* (``ellipses.area_centroids``). Under perspective and
   lens distortion it is not the projection of the circle's centre; ``rgbt.intrinsics.conics`` corrects
   it once a lens model is known (``info["centre"] == "area centroid"`` says which kind of point this is).

A board that is only partly in the image (or partly covered) is refused with the reason: a clipped
circle's centroid is wrong, and a partial symmetric grid cannot be labelled reliably.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.explain import image_quality, quality_words
from rgbt.detect.points.ellipses import Ellipses, area_centroids, find_ellipses, size_limits
from rgbt.detect.points.labels import orient_labels
from rgbt.detect.points.lattice import GridMatch, grow_lattice, match_board
from rgbt.detect.points.result import PatternResult, as_u8, empty_result, pattern_result
from rgbt.errors import DetectionError

__all__ = ["find_circles"]


def _blob_detector(shape: tuple[int, int], color: int, n_circles: int) -> cv2.SimpleBlobDetector:
    p = cv2.SimpleBlobDetector_Params()
    lo, hi = size_limits(shape, n_circles)
    p.filterByColor = True
    p.blobColor = color
    p.filterByArea = True
    p.minArea = lo
    p.maxArea = hi
    p.minDistBetweenBlobs = 2.0
    p.filterByCircularity = False
    p.filterByConvexity = True
    p.minConvexity = 0.8
    p.filterByInertia = True
    p.minInertiaRatio = 0.1
    return cv2.SimpleBlobDetector_create(p)


def _radius_towards(ell: Ellipses, i: int, direction: np.ndarray) -> float:
    """Radius (px) of ellipse ``i`` along a unit direction."""
    a, b = ell.axes[i]
    phi = math.atan2(direction[1], direction[0]) - ell.angle[i]
    return float(a * b / math.hypot(b * math.cos(phi), a * math.sin(phi)))


def _gaps(ell: Ellipses) -> np.ndarray:
    """(N,) px from each ellipse's edge to its nearest neighbour's edge (along the line of centres)."""
    n = len(ell)
    out = np.full(n, np.inf)
    for i in range(n):
        d = np.linalg.norm(ell.centre - ell.centre[i], axis=1)
        d[i] = np.inf
        for j in np.argsort(d)[:4]:
            if not math.isfinite(d[j]):
                continue
            u = (ell.centre[j] - ell.centre[i]) / d[j]
            out[i] = min(out[i], d[j] - _radius_towards(ell, i, u) - _radius_towards(ell, int(j), -u))
    return np.maximum(out, 0.0)


def _centres(gray: np.ndarray, ell: Ellipses) -> tuple[np.ndarray, np.ndarray, int]:
    """Area centroids of the grid's circles, their areas (px²) and how many fell back to the ellipse centre."""
    pts, areas, ok = area_centroids(gray, ell, _gaps(ell))
    return pts, areas, int((~ok).sum())


def _result(gray: np.ndarray, board: Board, keys0: np.ndarray, ell: Ellipses, info: dict[str, Any],
            size: tuple[int, int]) -> PatternResult | None:
    pts, areas, n_fallback = _centres(gray, ell)
    keys, oinfo = orient_labels(board, keys0, pts)
    if keys is None:
        return None
    info.update(oinfo)
    order = np.argsort(keys, kind="stable")
    info.update(centre="area centroid", centroid_fallbacks=n_fallback,
                circle_area_px=[round(float(a), 2) if math.isfinite(a) else None for a in areas[order]],
                ellipse_axes_px=np.round(ell.axes[order], 2).tolist())
    return pattern_result(keys, pts, size, "", info)


def _by_lattice(gray: np.ndarray, board: Board, ell: Ellipses) -> tuple[GridMatch | None, np.ndarray | None]:
    """Grid match over candidate ellipses: (match, candidate indices of the matched circles) or (match, None)."""
    need = board.rows * board.cols
    if len(ell) < 4:
        return None, None
    size = np.sqrt(np.maximum(ell.area, 1e-9))
    lat = grow_lattice(ell.centre, size, need)
    if not lat:
        return None, None
    m = match_board(board, lat)
    return m, (m.idx if m.keys is not None else None)


def _by_opencv(gray: np.ndarray, board: Board, pol: str, ell: Ellipses) -> tuple[np.ndarray, np.ndarray, str] | None:
    """``cv2.findCirclesGrid`` (blob detector sized to the image): (keys, candidate indices, method)."""
    n_r, n_c = board.rows, board.cols
    base = cv2.CALIB_CB_SYMMETRIC_GRID if board.symmetric else cv2.CALIB_CB_ASYMMETRIC_GRID
    det = _blob_detector(gray.shape, 0 if pol == "dark" else 255, n_r * n_c)
    for extra in (0, cv2.CALIB_CB_CLUSTERING):
        try:
            ok, centers = cv2.findCirclesGrid(gray, (n_c, n_r), None, flags=base | extra, blobDetector=det)
        except cv2.error:
            ok, centers = False, None
        if not (ok and centers is not None and len(centers) == n_r * n_c) or len(ell) == 0:
            continue
        pts = centers.reshape(-1, 2).astype(np.float64)
        d = np.linalg.norm(pts[:, None] - ell.centre[None], axis=2)
        j = np.argmin(d, axis=1)
        if len(np.unique(j)) == len(j) and np.all(d[np.arange(len(j)), j] < 0.5 * ell.axes[j, 1] + 1.0):
            return np.arange(n_r * n_c), j, "findCirclesGrid" + ("+clustering" if extra else "")
    return None


def find_circles(gray: np.ndarray, board: Board, *, polarity: str = "auto") -> PatternResult:
    """Circle-grid centres (symmetric or asymmetric) in an 8-bit grey image.

    Args:
        polarity: "dark" (dark circles on a light board, as printed), "bright" (heated circles on a
            cold board, as thermal cameras often see them) or "auto" (both, dark first).

    Returns:
        ``PatternResult`` with keys = circle indices, ascending, points = the circles' sub-pixel area
        centroids; ``info["polarity"]``, ``info["method"]``, ``info["circle_area_px"]`` (each circle's
        imaged area) and ``info["centre"] = "area centroid"``.
    """
    gray = as_u8(gray)
    h, w = gray.shape
    n_r, n_c = board.rows, board.cols
    kind = "symmetric" if board.symmetric else "asymmetric"
    info: dict[str, Any] = {"pattern": f"circles {n_c}x{n_r} {kind}"}
    pols = {"auto": ("dark", "bright"), "dark": ("dark",), "bright": ("bright",)}.get(polarity)
    if pols is None:
        raise DetectionError(f"polarity must be 'auto', 'dark' or 'bright', got {polarity!r}")
    need = n_r * n_c
    cands: dict[str, Ellipses] = {}
    matches: dict[str, GridMatch | None] = {}
    for pol in pols:  # the second polarity's candidates only where the first found no grid
        cands[pol] = find_ellipses(gray, pol == "dark", need)
        m, idx = _by_lattice(gray, board, cands[pol])
        matches[pol] = m
        if m is not None and idx is not None:
            res = _result(gray, board, m.keys, cands[pol].take(idx), {**info, "method": "ellipse lattice",
                                                                         "polarity": pol}, (w, h))
            if res is not None:
                return res
    for pol in pols:
        m = matches[pol]
        if m is not None and m.n_found > need:
            continue  # a bigger grid than the board file's: OpenCV would return a part of it
        found = _by_opencv(gray, board, pol, cands[pol])
        if found is not None:
            keys0, idx, method = found
            res = _result(gray, board, keys0, cands[pol].take(idx), {**info, "method": method, "polarity": pol},
                          (w, h))
            if res is not None:
                return res
    counts = {pol: len(c) for pol, c in cands.items()}
    info["blobs"] = counts
    return empty_result((w, h), _why(gray, board, counts, matches), info)


def _why(gray: np.ndarray, board: Board, counts: dict[str, int], matches: dict[str, GridMatch | None]) -> str:
    """Plain words: why no complete grid was found."""
    n_r, n_c = board.rows, board.cols
    need = n_r * n_c
    kind = "symmetric" if board.symmetric else "asymmetric"
    found = ", ".join(f"{n} {p}" for p, n in counts.items())
    best = max((m for m in matches.values() if m is not None), key=lambda m: m.n_found, default=None)
    if max(counts.values()) == 0:
        q = quality_words(image_quality(gray))
        return "no circle-like blobs found" + (f" ({q})" if q else "")
    if best is not None and best.n_found > need:
        a, b = best.shape
        return (f"a grid of {best.n_found} circles (about {max(a, b)} x {min(a, b)}) found, but the board file "
                f"says {n_c} x {n_r} = {need}: wrong rows/cols in the board file?")
    if best is not None and best.n_found == need:
        return (f"{need} circles found in a grid pattern but not laid out as the {n_c} x {n_r} {kind} grid: "
                "wrong rows/cols/symmetric in the board file?")
    if best is not None and best.n_found >= max(4, need // 3):
        return (f"only {best.n_found} circles of the {n_c} x {n_r} grid found in a grid pattern ({found} "
                f"circle-like blobs in all), the {n_c} x {n_r} grid needs {need}: the board is partly outside "
                "the image or covered (a partly visible circle grid is not used)")
    if max(counts.values()) < need:
        return (f"only {found} circle-like blobs found, the {n_c} x {n_r} grid needs {need}: "
                "board partly outside the image, occluded, or circles too small")
    return (f"{found} circle-like blobs found but no {n_c} x {n_r} {kind} grid among them "
            "(clutter around the board, strong perspective, or wrong rows/cols/symmetric in the board file)")
