"""Candidate ellipses (imaged circles) and their sub-pixel area centroids.

Candidates: contours of several binarisations of the image (adaptive thresholds at a few block sizes
tied to the image size, and Otsu), each fitted with ``cv2.fitEllipse`` and kept when it looks like a
filled ellipse: convex (contour area / hull area), filled (contour area / ellipse area), a small ellipse
residual, not touching the image border, and an area within limits taken from the image size and the
number of circles on the board (not OpenCV's blob-detector defaults). Duplicates from different
binarisations are merged.

Centres: :func:`area_centroids` measures each circle's *area centroid* (the first moment of its imaged
region, bounded by the edge's mid-level crossing) with sub-pixel accuracy: inside a window a little larger
than the ellipse, each pixel's weight is its fraction of "circle" between a local plane fitted to the board
around the circle and one fitted to the circle's core, steepened about the mid level (slope 2, clipped to
0..1). Inside and outside then weigh exactly 1 and 0, so uneven light or board temperature over a large
circle does not shift the centroid (with the plain fraction it did, by up to 0.3 px on synthetic views
with 90 px circles), and a blurred edge keeps its mid-level crossing. That centroid is not the projection
of the circle's centre under perspective and lens distortion; ``rgbt.intrinsics.conics`` corrects it with
the lens model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Ellipses", "area_centroids", "find_ellipses", "size_limits"]

_STEEP = 2.0  # slope of the pixel weight about the mid level (1 would be the plain fraction of "circle")


@dataclass
class Ellipses:
    """Candidate ellipses: ``centre`` (N, 2) px, ``axes`` (N, 2) semi-axes (major, minor) px, ``angle`` (N,)
    radians of the major axis, ``area`` (N,) contour area px², ``score`` (N,) fit residual (lower is better),
    ``support`` (N,) how many binarisations produced it."""

    centre: np.ndarray
    axes: np.ndarray
    angle: np.ndarray
    area: np.ndarray
    score: np.ndarray
    support: np.ndarray

    def __len__(self) -> int:
        return len(self.centre)

    def take(self, idx: np.ndarray) -> Ellipses:
        """The candidates at ``idx`` (int array or bool mask)."""
        return Ellipses(self.centre[idx], self.axes[idx], self.angle[idx], self.area[idx], self.score[idx],
                        self.support[idx])

    @staticmethod
    def empty() -> Ellipses:
        z = np.zeros(0)
        return Ellipses(np.zeros((0, 2)), np.zeros((0, 2)), z, z, z, np.zeros(0, np.int64))


def size_limits(shape: tuple[int, int], n_circles: int) -> tuple[float, float]:
    """(min, max) area in px² of one imaged circle: a few pixels at least; at most what ``n_circles``
    circles of a fully visible board can take of the frame (a circle's share of the frame, doubled for
    perspective: the near circles of a tilted board are larger than the average)."""
    h, w = shape
    return 8.0, 2.0 * h * w / max(4, n_circles)


MIN_CONTOUR_POINTS = 6  # a contour with fewer points is a speck of the threshold image, not a circle's outline


def _binaries(gray: np.ndarray, dark: bool) -> list[np.ndarray]:
    """Binary images (255 = circle side) from adaptive thresholds at three block sizes and Otsu."""
    h, w = gray.shape
    lo, hi = np.percentile(gray[:: max(1, h // 300), :: max(1, w // 300)], (2, 98))
    c = max(2.0, 0.04 * float(hi - lo))
    mode = cv2.THRESH_BINARY_INV if dark else cv2.THRESH_BINARY
    out = []
    for frac in (0.35, 0.12, 0.05):
        block = max(11, int(round(frac * min(h, w))) | 1)
        out.append(cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_MEAN_C, mode, block, c if dark else -c))
    _, otsu = cv2.threshold(gray, 0, 255, mode | cv2.THRESH_OTSU)
    out.append(otsu)
    return out


def _ellipse_of(contour: np.ndarray, shape: tuple[int, int], min_area: float,
                max_area: float) -> tuple[float, ...] | None:
    """(cx, cy, a, b, angle, area, residual) of a contour (``MIN_CONTOUR_POINTS`` or more points: :func:`find_ellipses`
    leaves out the specks) that looks like a filled ellipse, else None."""
    area = float(cv2.contourArea(contour))
    if not min_area <= area <= max_area:
        return None
    x, y, bw, bh = cv2.boundingRect(contour)
    h, w = shape
    if x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1:
        return None  # clipped by the image border: its centroid would be wrong
    hull = float(cv2.contourArea(cv2.convexHull(contour)))
    if hull <= 0 or area / hull < 0.9:
        return None
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(contour)
    a, b = max(d1, d2) / 2, min(d1, d2) / 2
    if b < 1.0 or b / a < 0.12:
        return None
    fill = area / (math.pi * a * b)
    if not 0.85 < fill < 1.12:
        return None
    theta = math.radians(ang) + (math.pi / 2 if d2 > d1 else 0.0)
    p = contour.reshape(-1, 2).astype(np.float64) - (cx, cy)
    ct, st = math.cos(theta), math.sin(theta)
    u, v = p[:, 0] * ct + p[:, 1] * st, -p[:, 0] * st + p[:, 1] * ct
    rho = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    resid = float(np.percentile(np.abs(rho - 1.0), 90)) * b  # roughly px
    if resid > 0.8 + 0.06 * b:
        return None
    return cx, cy, a, b, theta, area, resid / (0.8 + 0.06 * b)


def _holes_area(contours: list[np.ndarray], hier: np.ndarray, k: int) -> float:
    """Total area of the holes of outer contour ``k`` (``RETR_CCOMP`` hierarchy)."""
    total = 0.0
    j = int(hier[k][2])
    while j != -1:
        total += float(cv2.contourArea(contours[j]))
        j = int(hier[j][0])
    return total


def find_ellipses(gray: np.ndarray, dark: bool, n_circles: int) -> Ellipses:
    """Candidate ellipses of one polarity (``dark``: dark circles on a bright board) in a uint8 image."""
    h, w = gray.shape
    lo, hi = size_limits((h, w), n_circles)
    found: list[tuple[float, ...]] = []
    for binary in _binaries(gray, dark):
        contours, hier = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hier is None:
            continue
        hier = hier[0]
        # outer boundaries only (a hole's boundary is the other polarity's blob), and not the specks of a threshold
        # image (most of its contours): picked out at once, not one by one
        n_points = np.fromiter(map(len, contours), np.int64, len(contours))
        for k in np.nonzero((hier[:, 3] == -1) & (n_points >= MIN_CONTOUR_POINTS))[0].tolist():
            c = contours[k]
            e = _ellipse_of(c, (h, w), lo, hi)
            if e is not None and _holes_area(contours, hier, k) < 0.1 * e[5]:
                found.append(e)  # a ring around a blob of the other polarity is not a circle
    if not found:
        return Ellipses.empty()
    arr = np.asarray(found, dtype=np.float64)
    return _merge(arr)


def _merge(arr: np.ndarray) -> Ellipses:
    """One candidate per imaged circle: the best-fitting of those with nearly the same centre and size."""
    order = np.argsort(arr[:, 6])
    arr = arr[order]
    keep: list[int] = []
    support: list[int] = []
    for i in range(len(arr)):
        cx, cy, a, b = arr[i, :4]
        dup = -1
        for j, k in enumerate(keep):
            ck = arr[k]
            # two circles of a grid are at least a diameter apart; the same circle seen by two
            # binarisations is within a fraction of its mean radius
            if (math.hypot(cx - ck[0], cy - ck[1]) < 0.35 * math.sqrt(min(a * b, ck[2] * ck[3]))
                    and 0.7 < math.sqrt(a * b / (ck[2] * ck[3])) < 1.43):
                dup = j
                break
        if dup < 0:
            keep.append(i)
            support.append(1)
        else:
            support[dup] += 1
    a = arr[keep]
    return Ellipses(a[:, :2].copy(), a[:, 2:4].copy(), a[:, 4].copy(), a[:, 5].copy(), a[:, 6].copy(),
                    np.asarray(support, np.int64))


# ------------------------------------------------------------------------------------ area centroids
def _plane(x: np.ndarray, y: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """Robust least-squares plane v ≈ c0 + c1 x + c2 y (two rounds, 3-MAD clipping); None if too few."""
    if len(v) < 6:
        return None
    A = np.stack([np.ones_like(x), x, y], axis=1)
    keep = np.ones(len(v), bool)
    coef = None
    for _ in range(2):
        if keep.sum() < 6:
            break
        coef, *_ = np.linalg.lstsq(A[keep], v[keep], rcond=None)
        r = v - A @ coef
        mad = float(np.median(np.abs(r[keep]))) * 1.4826 + 1e-6
        keep = np.abs(r) < 3.0 * mad + 1e-3
    return coef


def _one_centroid(img: np.ndarray, c: np.ndarray, a: float, b: float, theta: float, margin: float,
                  ring: float) -> tuple[np.ndarray, float] | None:
    """Area centroid (2,) and area (px²) of one imaged circle around centre ``c`` (None if no contrast)."""
    h, w = img.shape
    r_out = a + margin + ring
    x0, x1 = max(0, int(math.floor(c[0] - r_out))), min(w, int(math.ceil(c[0] + r_out)) + 1)
    y0, y1 = max(0, int(math.floor(c[1] - r_out))), min(h, int(math.ceil(c[1] + r_out)) + 1)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dx, dy = xx - c[0], yy - c[1]
    ct, st = math.cos(theta), math.sin(theta)
    u, v = dx * ct + dy * st, -dx * st + dy * ct

    def inside(da: float) -> np.ndarray:
        return (u / max(a + da, 0.5)) ** 2 + (v / max(b + da, 0.5)) ** 2 <= 1.0

    win = inside(margin)
    outer = inside(margin + ring) & ~win
    core = inside(-min(margin, 0.5 * b))
    vals = img[y0:y1, x0:x1]
    bg = _plane(dx[outer], dy[outer], vals[outer])
    fg = _plane(dx[core], dy[core], vals[core])
    if bg is None or fg is None:
        return None
    X, Y = dx[win], dy[win]
    lev_bg = bg[0] + bg[1] * X + bg[2] * Y
    lev_fg = fg[0] + fg[1] * X + fg[2] * Y
    contrast = lev_fg - lev_bg
    if abs(fg[0] - bg[0]) < 3.0 or np.any(np.sign(contrast) != np.sign(fg[0] - bg[0])):
        return None
    # The fraction of "circle", steepened about the mid level: inside and outside read exactly 1 and 0, so
    # the level models need not be right there, and the edge's mid-level crossing (where a blurred edge
    # sits) keeps its place.
    wgt = np.clip(0.5 + _STEEP * ((vals[win] - lev_bg) / contrast - 0.5), 0.0, 1.0)
    m = float(wgt.sum())
    if m <= 0:
        return None
    return c + np.array([float((wgt * X).sum()) / m, float((wgt * Y).sum()) / m]), m


def area_centroids(gray: np.ndarray, ell: Ellipses, gaps: np.ndarray | None = None,
                   iterations: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel area centroids of imaged circles.

    Args:
        gray: (H, W) image (any real dtype; not stretched).
        ell: the circles' ellipses (from :func:`find_ellipses`), one per circle.
        gaps: (N,) px from each circle's edge to its nearest neighbour's edge (limits the window);
            None: no neighbours.
        iterations: window re-centring rounds.

    Returns:
        centres (N, 2) (the ellipse centre where the measurement failed), areas (N,) px² (nan where it
        failed) and ok (N,) bool.
    """
    img = np.asarray(gray, dtype=np.float64)
    n = len(ell)
    out = ell.centre.astype(np.float64).copy()
    areas = np.full(n, np.nan)
    ok = np.zeros(n, bool)
    for i in range(n):
        a, b = float(ell.axes[i, 0]), float(ell.axes[i, 1])
        gap = float(gaps[i]) if gaps is not None and math.isfinite(gaps[i]) else 2.0 * a
        margin = min(max(2.0, 0.3 * b), max(1.0, 0.45 * gap))
        ring = min(max(1.5, 0.6 * margin), max(1.0, 0.9 * gap - margin))
        c = out[i].copy()
        res = None
        for _ in range(iterations):
            res = _one_centroid(img, c, a, b, float(ell.angle[i]), margin, ring)
            if res is None:
                break
            step = res[0] - c
            c = res[0]
            if float(np.hypot(*step)) < 1e-3:
                break
        if res is not None and float(np.hypot(*(c - ell.centre[i]))) < 0.5 * b + 1.0:
            out[i], areas[i], ok[i] = c, res[1], True
    return out, areas, ok
