"""Point-target boards: chessboards, circle grids and ChArUco — keypoint layout, detection, rendering.

Keypoints (see ``Board.keypoint_positions``): one integer key per corner or circle, row-major over the
board's grid, so detections of different views and cameras meet on the same keys.

- ``chessboard``: ``rows`` x ``cols`` inner corners; key ``r * cols + c`` at ((c + 1) s, (r + 1) s)
  with s = ``square_size_m``: the board frame's origin is the outer top-left corner of the square
  grid, so ``Board.outline_m`` encloses every square. The top-left square is black.
- ``circles``: ``rows`` x ``cols`` circles; symmetric: key ``r * cols + c`` at (c d, r d); asymmetric
  (OpenCV's layout): at ((2c + r % 2) d, r d), d = ``spacing_m``.
- ``charuco``: ``rows`` x ``cols`` squares, (rows - 1) x (cols - 1) inner corners; key = OpenCV's
  ChArUco corner id, at ((c + 1) s, (r + 1) s) (OpenCV's own board frame).

Data flow of detection, top to bottom:

1. ``find_chessboard``: OpenCV's ``findChessboardCornersSB`` for a complete board; otherwise (partial
   views, boards with a covered block of squares, low-resolution thermal frames) our own grid grower:
   X-corner candidates from the Hessian's saddle response at several scales, each checked by the
   four-arc intensity pattern on a ring around it, then a lattice grown from a seed by predicting each
   neighbour from a local homography, and placed on the board where it fits (the covered block and
   the board edges seen in the image fix the offset of partial views).
2. ``find_circles``: ``findCirclesGrid`` with a blob detector sized to the image, dark and bright
   circles (thermal boards show heated circles bright).
3. ``find_charuco``: OpenCV's ``CharucoDetector``, both polarities.
4. Labels: a detector's ordering is only defined up to the board's symmetries (a symmetric grid looks
   the same rotated by 180°; OpenCV may even hand back a mirrored order). Among the orderings the
   board's symmetry allows, we keep the one seen from the front (board-to-image map preserves
   handedness) and, of those, the one whose x axis points most to the image's right and y axis most
   down. That rule gives the same labels in the RGB and the thermal image of one pose (the cameras
   sit side by side, same roll); ``info["orientation_margin"]`` says how clear the choice was (near 0:
   the board was held at ~45°/90° and the two cameras could disagree). ChArUco needs none of this.

Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board, BoardError
from rgbt.board.layout import (
    PATTERN_TYPES,
    charuco_dictionary,
    check_pattern_board,
    pattern_grid_shape,
    pattern_keypoint_positions,
    pattern_valid_keys,
)
from rgbt.board.layout import charuco_board as _charuco_board
from rgbt.board.layout import hidden_mask as _hidden_mask
from rgbt.board.render import pattern_svg, render_pattern
from rgbt.board.symmetry import D4 as _D4
from rgbt.board.symmetry import pattern_symmetries
from rgbt.board.symmetry import symmetry_perms as _symmetry_perms_cached

__all__ = [
    "PatternResult",
    "detect_pattern",
    "find_chessboard",
    "find_circles",
    "find_charuco",
    "pattern_grid_shape",
    "pattern_keypoint_positions",
    "pattern_valid_keys",
    "pattern_symmetries",
    "check_pattern_board",
    "charuco_dictionary",
    "render_pattern",
    "pattern_svg",
    "PATTERN_TYPES",
]


# ============================================================================================ layout


# ========================================================================================= symmetry


def _h_jacobian(H: np.ndarray, x: float, y: float) -> np.ndarray:
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    return np.array([[H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]],
                     [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]]]) / w


def _upright_score(J: np.ndarray) -> float:
    ux = J[:, 0] / (np.linalg.norm(J[:, 0]) + 1e-12)
    uy = J[:, 1] / (np.linalg.norm(J[:, 1]) + 1e-12)
    return float(ux[0] + uy[1])


def _pose_frame(board: Board, keys: np.ndarray, uv: np.ndarray) -> tuple[float, float] | None:
    """(det of the board->image Jacobian at the points' centroid, upright score) or None (degenerate)."""
    X = pattern_keypoint_positions(board, keys)[:, :2]
    if len(X) < 4:
        return None
    H, _ = cv2.findHomography(X, uv.astype(np.float64), 0)
    if H is None:
        return None
    cx, cy = X.mean(0)
    J = _h_jacobian(H, cx, cy)
    return float(np.linalg.det(J)), _upright_score(J)


def _orient_labels(board: Board, keys0: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Pick, among the board's symmetric relabelings of ``keys0``, the front-facing, most upright one."""
    cands = []
    for perm in _symmetry_perms_cached(board, False):
        k = perm[keys0]
        if (k < 0).any():
            continue
        fr = _pose_frame(board, k, uv)
        if fr is None or fr[0] <= 0:
            continue
        cands.append((fr[1], k))
    if not cands:
        return None, {}
    cands.sort(key=lambda t: -t[0])
    margin = cands[0][0] - cands[1][0] if len(cands) > 1 else float("inf")
    return cands[0][1], {"orientation_rule": "image-upright", "symmetric_labelings": len(cands),
                         "orientation_margin": round(margin, 3) if math.isfinite(margin) else None}


# ====================================================================================== results
@dataclass
class PatternResult:
    """Points found for a point-target board, before wrapping into ``rgbt.detect.Detections``.

    ``keys`` (N,) ascending, ``points`` (N, 2) pixels (OpenCV convention), ``reason`` plain words
    when nothing or little was found, ``info`` how (method, polarity, partial, orientation).
    """

    keys: np.ndarray
    points: np.ndarray
    image_size: tuple[int, int]
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keys)


def _result(keys: np.ndarray, pts: np.ndarray, size: tuple[int, int], reason: str,
            info: dict[str, Any]) -> PatternResult:
    keys = np.asarray(keys, np.int64).reshape(-1)
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    order = np.argsort(keys, kind="stable")
    return PatternResult(keys[order], pts[order], size, reason, info)


def _empty(size: tuple[int, int], reason: str, info: dict[str, Any]) -> PatternResult:
    return PatternResult(np.zeros(0, np.int64), np.zeros((0, 2)), size, reason, info)


def _image_quality(gray: np.ndarray) -> dict[str, float]:
    lo, hi = np.percentile(gray[:: max(1, gray.shape[0] // 300), :: max(1, gray.shape[1] // 300)], (1, 99))
    lap = cv2.Laplacian(gray, cv2.CV_32F)
    sharp = float(np.std(lap)) / max(float(hi - lo), 1.0)
    return {"contrast": float(hi - lo), "sharpness": sharp}


def _quality_words(q: dict[str, float]) -> str:
    bits = []
    if q["contrast"] < 20:
        bits.append(f"very low contrast (1–99 % range {q['contrast']:.0f} grey levels)")
    if q["sharpness"] < 0.02:
        bits.append("the image looks blurred")
    return "; ".join(bits)


def _as_u8(gray: np.ndarray) -> np.ndarray:
    g = np.asarray(gray)
    if g.ndim == 3:
        from rgbt.detect import to_gray

        g = to_gray(g)
    if g.dtype != np.uint8:
        from rgbt.detect import normalize_to_uint8

        g = normalize_to_uint8(g)
    return np.ascontiguousarray(g)


# ===================================================================================== chessboards
_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.005)


def _find_sb(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, pts = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or pts is None or len(pts) != rows * cols:
        return None
    return pts.reshape(-1, 2).astype(np.float64)


def _bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at (..., 2) points (x, y); out-of-image samples clamp."""
    shp = pts.shape[:-1]
    p = pts.reshape(-1, 2).astype(np.float32)
    n = len(p)
    if n == 0:
        return np.zeros(shp, np.float32)
    width = 1024  # remap maps must stay below 32767 on each side
    rows = -(-n // width)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = p[:, 0], p[:, 1]
    out = cv2.remap(img, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n].reshape(shp)


@dataclass
class _Corners:
    pts: np.ndarray  # (K, 2)
    ang: np.ndarray  # (K, 2) the two edge-line angles through each corner, radians in [0, pi)
    contrast: np.ndarray  # (K,)
    radius: np.ndarray  # (K,) ring radius the corner passed the X-junction test at

    @staticmethod
    def empty() -> _Corners:
        return _Corners(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))


_N_RING = 48
_RING = np.stack([np.cos(np.arange(_N_RING) * 2 * np.pi / _N_RING),
                  np.sin(np.arange(_N_RING) * 2 * np.pi / _N_RING)], axis=1)


def _ring_check(img: np.ndarray, pts: np.ndarray, radius: float, min_contrast: float,
                tol: float | None = math.radians(25)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """X-junction test: a ring around a checkerboard corner crosses exactly 4 edges, opposite ones
    collinear (lines through the corner stay straight under perspective). ``tol=None`` checks only
    the crossing count and contrast (for integer-pixel candidates, whose offset skews the angles).
    Returns (ok (K,), edge-line angles (K, 2) in [0, pi), contrast (K,))."""
    k = len(pts)
    ang = np.zeros((k, 2))
    contrast = np.zeros(k)
    if k == 0:
        return np.zeros(0, bool), ang, contrast
    prof = _bilinear(img, pts[:, None, :] + radius * _RING[None]).astype(np.float64)  # (K, N)
    prof = (np.roll(prof, 1, axis=1) + 2 * prof + np.roll(prof, -1, axis=1)) / 4  # tame pixel noise
    lo = np.percentile(prof, 10, axis=1)
    hi = np.percentile(prof, 90, axis=1)
    mid = (lo + hi) / 2
    b = prof > mid[:, None]
    trans = b != np.roll(b, 1, axis=1)
    ok = (trans.sum(1) == 4) & ((hi - lo) >= min_contrast)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return ok, ang, contrast
    rows, cols = np.nonzero(trans[idx])
    j = cols.reshape(-1, 4)  # crossing between samples j - 1 and j, ascending
    sub = prof[idx]
    r4 = np.repeat(np.arange(len(idx)), 4).reshape(-1, 4)
    f0 = sub[r4, (j - 1) % _N_RING] - mid[idx, None]
    f1 = sub[r4, j] - mid[idx, None]
    frac = np.where(f0 != f1, f0 / np.where(f0 != f1, f0 - f1, 1.0), 0.5)
    a = ((j - 1) + frac) * 2 * np.pi / _N_RING
    d13 = (a[:, 2] - a[:, 0]) % (2 * np.pi)
    d24 = (a[:, 3] - a[:, 1]) % (2 * np.pi)
    l1 = (np.angle(np.exp(2j * a[:, 0]) + np.exp(2j * a[:, 2])) / 2) % np.pi
    l2 = (np.angle(np.exp(2j * a[:, 1]) + np.exp(2j * a[:, 3])) / 2) % np.pi
    good = _line_diff(l1, l2) > math.radians(20)
    if tol is not None:
        good &= (np.abs(d13 - np.pi) <= tol) & (np.abs(d24 - np.pi) <= tol)
    on = b[idx]
    con = (np.where(on, sub, 0).sum(1) / np.maximum(on.sum(1), 1)
           - np.where(~on, sub, 0).sum(1) / np.maximum((~on).sum(1), 1))
    ok[idx] = good
    ang[idx] = np.stack([l1, l2], axis=1)
    contrast[idx] = con
    ang[~ok] = 0
    contrast[~ok] = 0
    return ok, ang, contrast


def _mean_line_angle(a: float, b: float) -> float:
    # mean of two line directions (mod pi) via doubled angles
    z = np.exp(2j * a) + np.exp(2j * b)
    return float((np.angle(z) / 2) % np.pi)


def _line_diff(a: float | np.ndarray, b: float | np.ndarray) -> Any:
    d = np.abs((np.asarray(a) - np.asarray(b)) % np.pi)
    return np.minimum(d, np.pi - d)


def _noise_level(img: np.ndarray) -> float:
    hp = img - cv2.GaussianBlur(img, (0, 0), 1.0)
    return float(1.4826 * np.median(np.abs(hp[:: 2, :: 2]))) + 1e-3


def _xcorners(img: np.ndarray, sigma: float, max_points: int = 20000) -> _Corners:
    """Checkerboard X-corner candidates at one scale, refined to sub-pixel and ring-checked.

    Peaks of the Hessian's saddle response (-det H) at ``sigma``; each must cross exactly four edges on
    a ring of radius 1.2 sigma or 2 sigma (the smaller ring fits foreshortened squares, the larger one
    averages more noise away).
    """
    g = cv2.GaussianBlur(img, (0, 0), sigma)
    gxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    gyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    gxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    resp = -(gxx * gyy - gxy * gxy)
    resp[resp < 0] = 0
    k = 2 * int(math.ceil(sigma)) + 1
    peaks = (resp >= cv2.dilate(resp, np.ones((k, k), np.uint8))) & (resp > 0)
    pos = resp[resp > 0]
    if pos.size == 0:
        return _Corners.empty()
    thr = 0.01 * float(np.percentile(pos, 99.9))
    ys, xs = np.nonzero(peaks & (resp > thr))
    radii = sorted({max(2.5, 1.2 * sigma), max(2.5, 2.0 * sigma)})
    rmax = radii[-1]
    h, w = img.shape
    inside = (xs >= rmax + 1) & (ys >= rmax + 1) & (xs < w - rmax - 2) & (ys < h - rmax - 2)
    xs, ys = xs[inside], ys[inside]
    order = np.argsort(-resp[ys, xs])[:max_points]
    pts = np.stack([xs[order], ys[order]], axis=1).astype(np.float32)
    if len(pts) == 0:
        return _Corners.empty()
    sharp = cv2.GaussianBlur(img, (0, 0), max(0.7, 0.5 * sigma))
    min_contrast = max(6.0 * _noise_level(sharp), 4.0)
    ok = np.zeros(len(pts), bool)
    for r in radii:
        ok |= _ring_check(sharp, pts.astype(np.float64), r, min_contrast, tol=None)[0]
    pts = pts[ok]
    if len(pts) == 0:
        return _Corners.empty()
    win = max(2, int(round(1.5 * sigma)))
    ref = cv2.cornerSubPix(sharp, pts.reshape(-1, 1, 2).copy(), (win, win), (-1, -1), _SUBPIX).reshape(-1, 2)
    moved = np.linalg.norm(ref - pts, axis=1) < max(1.5, sigma)
    ref = ref[moved].astype(np.float64)
    ok = np.zeros(len(ref), bool)
    ang = np.zeros((len(ref), 2))
    con = np.zeros(len(ref))
    rad = np.zeros(len(ref))
    for r in radii:  # the larger ring wins where both pass
        o, a, c = _ring_check(sharp, ref, r, min_contrast)
        ok |= o
        ang[o], con[o], rad[o] = a[o], c[o], r
    ref, ang, con, rad = ref[ok], ang[ok], con[ok], rad[ok]
    keep = _dedupe(ref, 1.5)
    return _Corners(ref[keep], ang[keep], con[keep], rad[keep])


def _dedupe(pts: np.ndarray, dist: float) -> np.ndarray:
    """Mask keeping the first of any points closer than ``dist`` (earlier points win)."""
    keep = np.ones(len(pts), bool)
    for i in range(len(pts)):
        if keep[i]:
            d = np.linalg.norm(pts[i + 1 :] - pts[i], axis=1)
            keep[i + 1 :][d < dist] = False
    return keep


def _xcorners_multiscale(img: np.ndarray, sigmas: list[float]) -> _Corners:
    """Union of the candidates of every scale; where scales agree the coarser (less noisy) one is kept."""
    parts = [_xcorners(img, s) for s in sorted(sigmas, reverse=True)]
    parts = [p for p in parts if len(p.pts)]
    if not parts:
        return _Corners.empty()
    allc = _Corners(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("pts", "ang", "contrast", "radius")))
    keep = _dedupe(allc.pts, 1.5)
    return _Corners(allc.pts[keep], allc.ang[keep], allc.contrast[keep], allc.radius[keep])


class _Grower:
    """Grow a checkerboard lattice over X-corner candidates (lattice coords (i, j) -> candidate)."""

    def __init__(self, img: np.ndarray, c: _Corners):
        self.img = cv2.GaussianBlur(img, (0, 0), 1.0)
        self.c = c
        self.noise = _noise_level(self.img)

    # -- helpers
    def _edge_ok(self, p: np.ndarray, q: np.ndarray, contrast: float) -> bool:
        """The segment p-q is a checkerboard edge: dark on one side, bright on the other, all along."""
        v = q - p
        L = float(np.linalg.norm(v))
        if L < 2:
            return False
        n = np.array([-v[1], v[0]]) / L
        off = max(1.0, min(0.25 * L, 6.0))
        ts = np.array([0.3, 0.5, 0.7])
        mids = p[None] + ts[:, None] * v[None]
        a = _bilinear(self.img, mids + off * n)
        b = _bilinear(self.img, mids - off * n)
        d = a - b
        need = max(0.3 * contrast, 3.0 * self.noise)
        return bool((np.abs(d) > need).all() and (np.sign(d) == np.sign(d[0])).all())

    def _angles_ok(self, j: int, dirs: list[np.ndarray]) -> bool:
        la = np.array([math.atan2(d[1], d[0]) % np.pi for d in dirs])
        ang = self.c.ang[j]
        tol = math.radians(20)
        return all(min(_line_diff(a, ang[0]), _line_diff(a, ang[1])) < tol for a in la)

    def seed(self, i: int) -> dict[tuple[int, int], int] | None:
        P, ang, con = self.c.pts, self.c.ang, self.c.contrast
        v = P - P[i]
        dist = np.linalg.norm(v, axis=1)
        dist[i] = np.inf
        found: dict[tuple[int, int], int] = {(0, 0): i}
        steps = {}
        for axis in (0, 1):
            phi = ang[i, axis]
            for sgn in (1, -1):
                d = sgn * np.array([math.cos(phi), math.sin(phi)])
                cosang = (v @ d) / np.maximum(dist, 1e-9)
                ok = (cosang > math.cos(math.radians(15))) & (dist > 2.5)
                ok &= np.minimum(_line_diff(ang[:, 0], phi), _line_diff(ang[:, 1], phi)) < math.radians(20)
                cand = np.flatnonzero(ok)
                for j in cand[np.argsort(dist[cand])][:3]:
                    if self._edge_ok(P[i], P[j], con[i]):
                        key = (sgn, 0) if axis == 0 else (0, sgn)
                        found[key] = int(j)
                        steps[key] = dist[j]
                        break
        has0 = (1, 0) in found or (-1, 0) in found
        has1 = (0, 1) in found or (0, -1) in found
        if not (has0 and has1) or len(found) < 4:
            return None
        for a, b in (((1, 0), (-1, 0)), ((0, 1), (0, -1))):
            if a in steps and b in steps and not 0.5 < steps[a] / steps[b] < 2.0:
                return None
        return found

    def _predict(self, grid: dict[tuple[int, int], int], q: tuple[int, int]) -> tuple[np.ndarray, float] | None:
        """Predicted image position of lattice point ``q`` and the local square size there.

        A homography (an affine map with fewer points) over the assigned points nearest to ``q``;
        the window widens until it spans both lattice axes, so a new row can start from one row.
        """
        P = self.c.pts
        nb = [P[grid[k]] for k in ((q[0] + 1, q[1]), (q[0] - 1, q[1]), (q[0], q[1] + 1), (q[0], q[1] - 1)) if k in grid]
        if not nb:
            return None
        qv = np.array(q, np.float64)
        pred = None
        for rad in (2, 3, 4, 6):
            near = [k for k in grid if max(abs(k[0] - q[0]), abs(k[1] - q[1])) <= rad]
            if len(near) < 3:
                continue
            L = np.array(near, np.float64)
            if len(set(L[:, 0])) < 2 or len(set(L[:, 1])) < 2:
                continue
            X = np.array([P[grid[k]] for k in near], np.float64)
            if len(near) >= 6:
                H, _ = cv2.findHomography(L, X, 0)
                if H is None:
                    continue
                pr = H @ np.array([qv[0], qv[1], 1.0])
                if abs(pr[2]) < 1e-9:
                    continue
                pred = pr[:2] / pr[2]
            else:
                A = np.hstack([L, np.ones((len(L), 1))])
                coef, *_ = np.linalg.lstsq(A, X, rcond=None)
                pred = np.array([qv[0], qv[1], 1.0]) @ coef
            break
        if pred is None:
            return None
        s = float(min(np.linalg.norm(pred - p) for p in nb))
        return pred, s

    def grow(self, grid: dict[tuple[int, int], int], max_rounds: int = 80) -> dict[tuple[int, int], int]:
        P, con = self.c.pts, self.c.contrast
        used = set(grid.values())
        # A position that failed is retried only once more of its neighbourhood is known.
        failed: dict[tuple[int, int], int] = {}
        h, w = self.img.shape

        def support(q: tuple[int, int]) -> int:
            return sum(1 for da in range(-2, 3) for db in range(-2, 3) if (q[0] + da, q[1] + db) in grid)

        for _ in range(max_rounds):
            empties: dict[tuple[int, int], int] = {}
            for (a, b) in grid:
                for q in ((a + 1, b), (a - 1, b), (a, b + 1), (a, b - 1)):
                    if q not in grid:
                        empties[q] = empties.get(q, 0) + 1
            todo = [(q, n) for q, n in empties.items() if support(q) > failed.get(q, -1)]
            if not todo:
                break
            added = 0
            for q, _n in sorted(todo, key=lambda t: -t[1]):
                sup = support(q)
                got = self._predict(grid, q)
                if got is None:
                    failed[q] = sup
                    continue
                pred, s = got
                if not (3 <= pred[0] < w - 4 and 3 <= pred[1] < h - 4):
                    failed[q] = 10**6  # outside the image: never
                    continue
                if s < 4.0:
                    failed[q] = sup
                    continue
                tol = 0.25 * s
                nbk = [k for k in ((q[0] + 1, q[1]), (q[0] - 1, q[1]), (q[0], q[1] + 1), (q[0], q[1] - 1)) if k in grid]
                dirs = [P[grid[k]] - pred for k in nbk]
                d = np.linalg.norm(P - pred, axis=1)
                j = -1
                for cand in np.argsort(d)[:3]:
                    if d[cand] > tol:
                        break
                    if int(cand) in used:
                        continue
                    if self._angles_ok(int(cand), dirs) and self._edge_ok(P[grid[nbk[0]]], P[cand], con[grid[nbk[0]]]):
                        j = int(cand)
                        break
                if j < 0:
                    j = self._refine_at(pred, tol, dirs, grid[nbk[0]], used)
                    P, con = self.c.pts, self.c.contrast
                if j < 0:
                    failed[q] = sup
                    continue
                grid[q] = j
                used.add(j)
                added += 1
            if not added:
                break
        return grid

    def _refine_at(self, pred: np.ndarray, tol: float, dirs: list[np.ndarray], nb: int, used: set[int]) -> int:
        """Look for a corner the candidate stage missed, right where the lattice predicts one."""
        radius = float(np.clip(0.3 * tol / 0.25, 2.5, 8.0))
        win = max(2, int(round(0.8 * tol)))
        p = cv2.cornerSubPix(self.img, pred.reshape(1, 1, 2).astype(np.float32), (win, win), (-1, -1),
                             _SUBPIX).reshape(2).astype(np.float64)
        if np.linalg.norm(p - pred) > tol:
            return -1
        if used and np.min(np.linalg.norm(self.c.pts[list(used)] - p, axis=1)) < 0.5 * tol:
            return -1  # slid onto a corner that is already in the grid
        ok, ang, con = _ring_check(self.img, p[None], radius, max(6.0 * self.noise, 4.0))
        if not ok[0]:
            return -1
        self.c = _Corners(np.vstack([self.c.pts, p[None]]), np.vstack([self.c.ang, ang]),
                          np.concatenate([self.c.contrast, con]), np.concatenate([self.c.radius, [radius]]))
        j = len(self.c.pts) - 1
        if not self._angles_ok(j, dirs) or not self._edge_ok(self.c.pts[nb], p, self.c.contrast[nb]):
            return -1
        return j

    def parity_filter(self, grid: dict[tuple[int, int], int]) -> dict[tuple[int, int], int]:
        """Drop corners whose squares break the checkerboard's colour alternation (e.g. junctions
        inside a coded board's marker that happen to sit where the lattice predicts a corner)."""
        P = self.c.pts
        sq: dict[tuple[int, int], float] = {}
        for (a, b) in grid:
            ks = [(a, b), (a + 1, b), (a, b + 1), (a + 1, b + 1)]
            if all(k in grid for k in ks):
                ctr = np.mean([P[grid[k]] for k in ks], axis=0)
                sq[(a, b)] = float(_bilinear(self.img, ctr[None])[0])
        if len(sq) < 4:
            return grid
        even = [v for (a, b), v in sq.items() if (a + b) % 2 == 0]
        odd = [v for (a, b), v in sq.items() if (a + b) % 2 == 1]
        if not even or not odd:
            return grid
        me, mo = float(np.median(even)), float(np.median(odd))
        mid = (me + mo) / 2
        sign = 1.0 if me > mo else -1.0
        bad_sq = {k for k, v in sq.items() if sign * (v - mid) * (1 if (k[0] + k[1]) % 2 == 0 else -1) <= 0}
        if not bad_sq:
            return grid
        votes: dict[tuple[int, int], list[int]] = {}
        for (a, b) in sq:
            for k in ((a, b), (a + 1, b), (a, b + 1), (a + 1, b + 1)):
                votes.setdefault(k, []).append(1 if (a, b) in bad_sq else 0)
        out = {k: v for k, v in grid.items() if not (k in votes and np.mean(votes[k]) > 0.5)}
        return _largest_component(out)


def _largest_component(grid: dict[tuple[int, int], int]) -> dict[tuple[int, int], int]:
    left = set(grid)
    best: set[tuple[int, int]] = set()
    while left:
        start = left.pop()
        comp = {start}
        stack = [start]
        while stack:
            a, b = stack.pop()
            for q in ((a + 1, b), (a - 1, b), (a, b + 1), (a, b - 1)):
                if q in left:
                    left.remove(q)
                    comp.add(q)
                    stack.append(q)
        if len(comp) > len(best):
            best = comp
    return {k: grid[k] for k in best}


def _grow_grids(img_f: np.ndarray, sigmas: list[float],
                target: int) -> tuple[dict[tuple[int, int], np.ndarray], dict[str, Any]]:
    """Best lattice grown from several seeds over the multi-scale candidates: (lattice -> point), stats."""
    c = _xcorners_multiscale(img_f, sigmas)
    best: dict[tuple[int, int], np.ndarray] = {}
    if len(c.pts) < 4:
        return best, {"candidates": len(c.pts)}
    g = _Grower(img_f, c)
    tried = 0
    for i in np.argsort(-c.contrast)[:60]:
        if any(np.linalg.norm(c.pts[i] - p) < 1.0 for p in best.values()):
            continue  # already part of the best grid
        s = g.seed(int(i))
        if s is None:
            continue
        tried += 1
        grid = g.parity_filter(g.grow(dict(s)))
        if len(grid) > len(best):
            best = {k: g.c.pts[v].copy() for k, v in grid.items()}
        if len(best) >= target or tried >= 8:
            break
    return best, {"candidates": len(c.pts)}


def _corners_present(img: np.ndarray, pts: np.ndarray, spacing: float, noise: float) -> np.ndarray:
    """(K,) bool: is there a checkerboard X-corner at each predicted point (within a quarter square)?"""
    if len(pts) == 0:
        return np.zeros(0, bool)
    radius = float(np.clip(0.3 * spacing, 2.5, 8.0))
    win = max(2, int(round(0.6 * radius)))
    ref = cv2.cornerSubPix(img, pts.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1),
                           _SUBPIX).reshape(-1, 2).astype(np.float64)
    ok, _, _ = _ring_check(img, ref, radius, max(6.0 * noise, 4.0))
    return ok & (np.linalg.norm(ref - pts, axis=1) < 0.25 * spacing)


def _place(board: Board, lat: np.ndarray, pts: np.ndarray,
           img: np.ndarray) -> tuple[np.ndarray | None, np.ndarray, dict[str, Any], str]:
    """Fit a detected lattice onto the board: keys, kept mask, info, failure reason.

    Candidates are the 8 lattice symmetries times every offset that keeps the points on the board.
    Points landing off the board or on its covered block are dropped (junctions inside a coded
    board's marker or on its frame); the placements keeping the most points survive. Each survivor is
    then checked against the image: around the detected area, a corner must be present where the
    placement puts a board corner and absent where it puts the covered block or the space beyond
    the board's edge. That fixes the offset of a partial view whenever a board edge or the covered
    block is in sight; the 180° ambiguity of a symmetric board is left to the upright rule.
    """
    n_r, n_c = pattern_grid_shape(board)
    hidden = _hidden_mask(board).reshape(n_r, n_c)
    h, w = img.shape
    noise = _noise_level(img)
    ext = lat.max(0) - lat.min(0) + 1
    max_drop = max(2, int(0.2 * len(lat)))
    cands = []
    for gi, M in enumerate(_D4):
        B = lat @ M.T
        rmin, cmin = B.min(0)
        rmax, cmax = B.max(0)
        for dr in range(-rmin - max_drop, n_r - rmax + max_drop):
            for dc in range(-cmin - max_drop, n_c - cmax + max_drop):
                r = B[:, 0] + dr
                c = B[:, 1] + dc
                keep = (r >= 0) & (r < n_r) & (c >= 0) & (c < n_c)
                if len(lat) - keep.sum() > max_drop:
                    continue
                keep[keep] = ~hidden[r[keep], c[keep]]
                if len(lat) - keep.sum() > max_drop:
                    continue
                cands.append((int(keep.sum()), gi, dr, dc, r, c, keep))
    if not cands:
        return None, np.zeros(len(lat), bool), {}, (
            f"found a checkerboard grid of {ext[0]} x {ext[1]} corners that does not fit the board's "
            f"{n_r} x {n_c} inner corners (check rows/cols in the board file: they count inner corners)")
    top = max(cd[0] for cd in cands)
    scored = []
    for _, gi, dr, dc, r, c, keep in (cd for cd in cands if cd[0] == top):
        keys = (r * n_c + c)[keep]
        fr = _pose_frame(board, keys, pts[keep])
        if fr is None or fr[0] <= 0:
            continue  # mirrored: a board seen from behind
        scored.append([fr[1], gi, dr, dc, keys, keep, r, c, 0])
    if not scored:
        return None, np.zeros(len(lat), bool), {}, "the checkerboard grid found looks mirrored (seen from behind?)"
    offsets_open = len({(s[1]) for s in scored}) < len(scored)
    v_scores: list[int] = []
    if offsets_open:
        spacing = _min_spacing(scored[0][4], pts[scored[0][5]], n_c)
        for sc in scored:
            _, gi, dr, dc, keys, keep, r, c, _ = sc
            X = pattern_keypoint_positions(board, keys)[:, :2]
            H, _ = cv2.findHomography(X, pts[keep], 0)
            if H is None:
                continue
            have = set(zip(r[keep].tolist(), c[keep].tolist(), strict=True))
            near = set()
            for rr, cc in zip(r.tolist(), c.tolist(), strict=True):
                for a in range(-2, 3):
                    for b in range(-2, 3):
                        q = (rr + a, cc + b)
                        if q not in have and -1 <= q[0] <= n_r and -1 <= q[1] <= n_c:
                            near.add(q)
            if not near:
                continue
            q = np.array(sorted(near), np.float64)
            sq = board.square_size_m
            Xq = np.stack([(q[:, 1] + 1) * sq, (q[:, 0] + 1) * sq], axis=1)
            uv = cv2.perspectiveTransform(Xq[None], H)[0]
            m = 8.0
            inside = (uv[:, 0] > m) & (uv[:, 0] < w - 1 - m) & (uv[:, 1] > m) & (uv[:, 1] < h - 1 - m)
            qi = q[inside].astype(np.int64)
            expect = (qi[:, 0] >= 0) & (qi[:, 0] < n_r) & (qi[:, 1] >= 0) & (qi[:, 1] < n_c)
            expect[expect] = ~hidden[qi[expect, 0], qi[expect, 1]]
            present = _corners_present(img, uv[inside], spacing, noise)
            sc[8] = int((present == expect).sum() - (present != expect).sum())
        v_scores = sorted((sc[8] for sc in scored), reverse=True)
        best_v = v_scores[0]
        # Evidence margin: the best placement must beat every other offset by a few agreeing
        # positions; closer than that, the image does not say which part of the board this is.
        scored = [sc for sc in scored if sc[8] >= best_v - 2]
    by_g: dict[int, list[Any]] = {}
    for sc in scored:
        by_g.setdefault(sc[1], []).append(sc)
    g_best = sorted(by_g.values(), key=lambda v: -v[0][0])
    chosen = g_best[0]
    margin = g_best[0][0][0] - g_best[1][0][0] if len(g_best) > 1 else None
    if len(chosen) > 1:  # offset still open: best evidence first, then nearest the board centre
        centre = np.array([(n_r - 1) / 2, (n_c - 1) / 2])
        chosen = sorted(chosen, key=lambda sc: (-sc[8], float(np.linalg.norm(
            np.stack([sc[6], sc[7]], axis=1)[sc[5]].mean(0) - centre))))
    keys, keep = chosen[0][4], chosen[0][5]
    info = {
        "orientation_rule": "image-upright",
        "orientation_margin": None if margin is None else round(margin, 3),
        "symmetric_labelings": len(g_best),
        "offset_ambiguous": len(chosen) > 1,
        "offset_evidence": v_scores[:4] if offsets_open else None,
        "dropped_points": int(len(lat) - keep.sum()),
    }
    return keys, keep, info, ""


def _final_subpix(gray: np.ndarray, pts: np.ndarray, spacing: float) -> np.ndarray:
    win = int(max(2, min(12, round(0.3 * spacing))))
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 0.7)
    ref = cv2.cornerSubPix(g, pts.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1),
                           _SUBPIX).reshape(-1, 2).astype(np.float64)
    moved = np.linalg.norm(ref - pts, axis=1)
    return np.where((moved < 0.25 * spacing)[:, None], ref, pts)


def _min_spacing(keys: np.ndarray, pts: np.ndarray, n_c: int) -> float:
    lut = {int(k): p for k, p in zip(keys, pts, strict=True)}
    d = []
    for k, p in lut.items():
        r, c = divmod(k, n_c)
        for q in (k + 1 if c + 1 < n_c else None, k + n_c):
            if q is not None and q in lut:
                d.append(np.linalg.norm(lut[q] - p))
    return float(np.median(d)) if d else 10.0


def _edges_consistent(gray: np.ndarray, n_r: int, n_c: int, pts: np.ndarray) -> bool:
    """True when neighbouring grid points are joined by checkerboard edges (dark on one side, bright on
    the other, all along), as they must be; False for a lattice that skips or shears across squares."""
    img = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    g = pts.reshape(n_r, n_c, 2)
    p = np.concatenate([g[:, :-1].reshape(-1, 2), g[:-1, :].reshape(-1, 2)])
    q = np.concatenate([g[:, 1:].reshape(-1, 2), g[1:, :].reshape(-1, 2)])
    v = q - p
    L = np.linalg.norm(v, axis=1, keepdims=True)
    n = np.stack([-v[:, 1], v[:, 0]], 1) / np.maximum(L, 1e-9)
    off = np.clip(0.25 * L, 1.0, 6.0)
    d = []
    for t in (0.3, 0.5, 0.7):
        m = p + t * v
        d.append(_bilinear(img, m + off * n) - _bilinear(img, m - off * n))
    d = np.stack(d, 1)
    same = (np.sign(d) == np.sign(d[:, :1])).all(1)
    strong = np.abs(d).min(1) > max(3.0 * _noise_level(img), 2.0)
    return bool(np.mean(same & strong) >= 0.8)


def _grid_continues(gray: np.ndarray, n_r: int, n_c: int, pts: np.ndarray) -> bool:
    """True when checkerboard corners continue beyond a complete grid on some side: the printed
    board is larger than the board file says (SB then returns an arbitrary sub-board)."""
    r, c = np.divmod(np.arange(n_r * n_c), n_c)
    H, _ = cv2.findHomography(np.stack([c, r], 1).astype(np.float64), pts, 0)
    if H is None:
        return False
    img = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    h, w = gray.shape
    spacing = _min_spacing(np.arange(n_r * n_c), pts, n_c)
    noise = _noise_level(img)
    sides = [np.stack([np.arange(n_c), np.full(n_c, -1)], 1), np.stack([np.arange(n_c), np.full(n_c, n_r)], 1),
             np.stack([np.full(n_r, -1), np.arange(n_r)], 1), np.stack([np.full(n_r, n_c), np.arange(n_r)], 1)]
    for side in sides:
        uv = cv2.perspectiveTransform(side.astype(np.float64)[None], H)[0]
        inside = (uv[:, 0] > 8) & (uv[:, 0] < w - 9) & (uv[:, 1] > 8) & (uv[:, 1] < h - 9)
        if inside.sum() >= 2 and _corners_present(img, uv[inside], spacing, noise).mean() >= 0.5:
            return True
    return False


def _local_contrast(gray: np.ndarray) -> np.ndarray:
    """uint8 image with the local mean removed and the local contrast equalised (Gaussian window of
    ~1/40 of the image): a heated board's hot spot and vignetting no longer swamp its squares."""
    h, w = gray.shape
    sigma = float(np.clip(max(h, w) / 40.0, 6.0, 40.0))
    g = gray.astype(np.float32)
    d = g - cv2.GaussianBlur(g, (0, 0), sigma)
    sd = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma)) + 1.0
    return np.clip(128 + 48 * d / sd, 0, 255).astype(np.uint8)


_SB_MAX_PX = 2000  # SB runs at most at this size (seconds per 12 MP frame otherwise); corners are refined at full size


def _chessboard_sb(gray: np.ndarray, board: Board, info: dict[str, Any]) -> PatternResult | str | None:
    """A complete board through SB: the result, a reason string (board larger than the file says), or None."""
    n_r, n_c = board.rows, board.cols
    h, w = gray.shape
    scale = min(1.0, _SB_MAX_PX / max(h, w))
    work = gray
    if scale < 1:
        work = cv2.resize(gray, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
    pts = _find_sb(work, n_c, n_r)
    if pts is None or not _edges_consistent(work, n_r, n_c, pts):
        return None  # not found, or SB linked corners that are not neighbours
    if _grid_continues(work, n_r, n_c, pts):
        return (f"the checkerboard in the image has more corners than the board file's {n_c} x {n_r}: "
                "set rows/cols to the board's inner corners")
    if scale < 1:
        pts = (pts + 0.5) / scale - 0.5
    keys, oinfo = _orient_labels(board, np.arange(n_r * n_c), pts)
    if keys is None:
        return None
    # SB's own sub-pixel step leaves ~0.1 px; a saddle refinement does better (tests).
    pts = _final_subpix(gray, pts, _min_spacing(keys, pts, n_c))
    return _result(keys, pts, (w, h), "", {**info, "method": "sb", "partial": False, "scale": round(scale, 4),
                                           **oinfo})


def _chessboard_grid(gray: np.ndarray, board: Board, info: dict[str, Any], min_points: int) -> PatternResult:
    h, w = gray.shape
    n_c = board.cols
    n_valid = len(pattern_valid_keys(board))
    img_f = gray.astype(np.float32)
    # Work at a resolution where squares are tens of pixels at most; map back and refine at full size.
    scale = min(1.0, 1000.0 / max(h, w))
    work = img_f
    if scale < 1:
        work = cv2.resize(img_f, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
    grid, stats = _grow_grids(work, [1.0, 1.6, 2.6, 4.2], n_valid)
    info = {**info, "method": "grid", "candidates": stats["candidates"], "scale": round(scale, 4)}
    if len(grid) < min_points:
        if stats["candidates"] == 0:
            why = "no checkerboard corners found"
        elif not grid:
            why = f"{stats['candidates']} corner-like points found, but they do not form a checkerboard grid"
        else:
            why = f"only {len(grid)} corners of the {n_c} x {board.rows} board found in one grid (need {min_points})"
        return _empty((w, h), why, info)
    lat = np.array(list(grid.keys()), np.int64)
    pts = np.array(list(grid.values()), np.float64)
    pts = (pts + 0.5) / scale - 0.5 if scale < 1 else pts
    keys, keep, pinfo, why = _place(board, lat, pts, cv2.GaussianBlur(img_f, (0, 0), 1.0))
    if keys is None:
        return _empty((w, h), why, info)
    pts = pts[keep]
    spacing = _min_spacing(keys, pts, n_c)
    pts = _final_subpix(gray, pts, spacing)
    info.update(pinfo, partial=len(keys) < n_valid, spacing_px=round(spacing, 2))
    if spacing < 5:
        info["warning"] = f"squares are only ~{spacing:.1f} px: corners are imprecise (too small)"
    return _result(keys, pts, (w, h), "", info)


def find_chessboard(gray: np.ndarray, board: Board, *, allow_partial: bool = True,
                    min_points: int = 6) -> PatternResult:
    """Chessboard inner corners in an 8-bit grey image.

    A complete board goes through ``findChessboardCornersSB``; otherwise (partial view, covered
    ``hidden_squares``, a low-resolution thermal frame) the grid grower finds what it can. Each runs
    on the image as given and, when that falls short, on a locally contrast-equalised copy (unevenly
    heated boards). The labels go through the orientation rule of the module docstring.

    Returns:
        ``PatternResult`` with keys = corner indices r * cols + c, ascending; ``info["method"]`` is
        "sb" or "grid", ``info["partial"]`` whether part of the board was found, ``info["contrast"]``
        "as given" or "local".
    """
    gray = _as_u8(gray)
    h, w = gray.shape
    n_r, n_c = board.rows, board.cols
    n_valid = len(pattern_valid_keys(board))
    info: dict[str, Any] = {"pattern": f"chessboard {n_c}x{n_r}"}
    local: np.ndarray | None = None

    def variants() -> Any:
        nonlocal local
        yield "as given", gray
        if local is None:
            local = _local_contrast(gray)
        yield "local", local

    larger = ""
    if not board.hidden_squares:
        for name, img in variants():
            got = _chessboard_sb(img, board, {**info, "contrast": name})
            if isinstance(got, PatternResult):
                return got
            if isinstance(got, str):
                larger = got
    if larger:
        return _empty((w, h), larger, info)
    if not allow_partial:
        q = _quality_words(_image_quality(gray))
        return _empty((w, h), f"no complete {n_c} x {n_r} chessboard found" + (f" ({q})" if q else ""), info)
    best: PatternResult | None = None
    for name, img in variants():
        res = _chessboard_grid(img, board, {**info, "contrast": name}, min_points)
        if best is None or len(res) > len(best):
            best = res
        if len(best) >= n_valid:
            break
    assert best is not None
    if not len(best):
        q = _quality_words(_image_quality(gray))
        if q:
            best.reason += f"; {q}"
    return best


# ========================================================================================== circles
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
    gray = _as_u8(gray)
    h, w = gray.shape
    n_r, n_c = board.rows, board.cols
    base = cv2.CALIB_CB_SYMMETRIC_GRID if board.symmetric else cv2.CALIB_CB_ASYMMETRIC_GRID
    kind = "symmetric" if board.symmetric else "asymmetric"
    info: dict[str, Any] = {"pattern": f"circles {n_c}x{n_r} {kind}"}
    pols = {"auto": ("dark", "bright"), "dark": ("dark",), "bright": ("bright",)}.get(polarity)
    if pols is None:
        raise ValueError(f"polarity must be 'auto', 'dark' or 'bright', got {polarity!r}")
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
                keys, oinfo = _orient_labels(board, np.arange(n_r * n_c), pts)
                if keys is None:
                    continue
                info.update(method="findCirclesGrid" + ("+clustering" if extra else ""), polarity=pol, **oinfo)
                return _result(keys, pts, (w, h), "", info)
        counts[pol] = len(det.detect(gray))
    found = ", ".join(f"{n} {p}" for p, n in counts.items())
    need = n_r * n_c
    if max(counts.values()) == 0:
        why = "no circle-like blobs found"
        q = _quality_words(_image_quality(gray))
        why += f" ({q})" if q else ""
    elif max(counts.values()) < need:
        why = (f"only {found} circle-like blobs found, the {n_c} x {n_r} grid needs {need}: "
               "board partly outside the image, occluded, or circles too small")
    else:
        why = (f"{found} circle-like blobs found but no {n_c} x {n_r} {kind} grid among them "
               "(clutter around the board, strong perspective, or wrong rows/cols/symmetric in the board file)")
    info["blobs"] = counts
    return _empty((w, h), why, info)


# ========================================================================================== charuco


def find_charuco(gray: np.ndarray, board: Board, *, polarity: str = "auto") -> PatternResult:
    """ChArUco corners (OpenCV's ``CharucoDetector``) in an 8-bit grey image, both polarities.

    Keys are OpenCV's ChArUco corner ids; the markers fix the board's orientation, so no symmetry
    rule is needed. ``info["markers"]`` counts the markers read.
    """
    gray = _as_u8(gray)
    h, w = gray.shape
    cb = _charuco_board(board)
    params = cv2.aruco.DetectorParameters()
    params.minMarkerPerimeterRate = 0.01 if max(h, w) > 1200 else 0.02
    cparams = cv2.aruco.CharucoParameters()
    cparams.minMarkers = 1
    det = cv2.aruco.CharucoDetector(cb, cparams, params)
    info: dict[str, Any] = {"pattern": f"charuco {board.cols}x{board.rows} {board.dictionary}"}
    pols = {"auto": ("dark", "bright"), "dark": ("dark",), "bright": ("bright",)}.get(polarity)
    if pols is None:
        raise ValueError(f"polarity must be 'auto', 'dark' or 'bright', got {polarity!r}")
    best: tuple[int, Any] | None = None
    markers = {}
    for pol in pols:
        img = gray if pol == "dark" else 255 - gray
        ch_c, ch_ids, m_c, m_ids = det.detectBoard(img)
        markers[pol] = 0 if m_ids is None else len(m_ids)
        n = 0 if ch_ids is None else len(ch_ids)
        if best is None or n > best[0]:
            best = (n, (ch_c, ch_ids, pol))
        if n >= 0.8 * (board.rows - 1) * (board.cols - 1):
            break
    assert best is not None
    n, (ch_c, ch_ids, pol) = best
    info["markers"] = markers
    if n < 4:
        mk = max(markers.values())
        if mk == 0:
            why = "no ArUco markers of the ChArUco board found"
            q = _quality_words(_image_quality(gray))
            why += f" ({q})" if q else " (wrong dictionary in the board file, or markers too small)"
        else:
            why = f"{mk} markers read but only {n} ChArUco corners interpolated (need 4): board mostly hidden"
        return _empty((w, h), why, info)
    info.update(method="CharucoDetector", polarity=pol)
    # No extra saddle refinement here: the markers' edges sit a few pixels from each corner and
    # would pull a wide window (measured: worse than OpenCV's own ChArUco refinement).
    return _result(ch_ids.reshape(-1), ch_c.reshape(-1, 2), (w, h), "", info)


# ========================================================================================= dispatch
def find_pattern(gray: np.ndarray, board: Board, *, polarity: str = "auto", allow_partial: bool = True,
                 min_points: int = 6) -> PatternResult:
    """Plain-array detection for any point-target board (``PatternResult``)."""
    if board.type == "chessboard":
        return find_chessboard(gray, board, allow_partial=allow_partial, min_points=min_points)
    if board.type == "circles":
        return find_circles(gray, board, polarity=polarity)
    if board.type == "charuco":
        return find_charuco(gray, board, polarity=polarity)
    raise BoardError(f"{board.type!r} is not a point-target board type ({', '.join(PATTERN_TYPES)}); "
                     "AprilTag grids go through rgbt.detect.detect")


def detect_pattern(gray_u8: np.ndarray, board: Board, *, path: str | None = None, camera: str = "rgb",
                   polarity: str = "auto", allow_partial: bool = True, min_points: int = 6,
                   info: dict[str, Any] | None = None) -> Any:
    """Detect a chessboard, circle grid or ChArUco board and return ``rgbt.detect.Detections``.

    ``ids`` are the keys (corner / circle indices), ``corners`` has shape (N, 0, 2) and ``centres``
    (N, 2) holds the points. ``reason`` says in plain words why nothing or little was found.

    Args:
        gray_u8: (H, W) uint8 image, already preprocessed (other dtypes are percentile-stretched).
        board: a ``Board`` of type chessboard, circles or charuco.
        path, camera: recorded in the result.
        polarity: for circles and ChArUco: "auto", "dark" or "bright" (see ``find_circles``).
        allow_partial: chessboards: fall back to the grid grower for partial / coded boards.
        min_points: fewest chessboard corners reported as a detection.
        info: merged into the result's ``info`` (the caller's preprocessing, scale...).

    Example:
        >>> from rgbt.board import Board
        >>> b = Board(rows=5, cols=7, type="chessboard", square_size_m=0.03)
        >>> img, _ = b.render(px_per_m=2000)
        >>> len(detect_pattern(img, b))
        35
    """
    from rgbt.detect import Detections

    res = find_pattern(gray_u8, board, polarity=polarity, allow_partial=allow_partial, min_points=min_points)
    merged = dict(info or {})
    merged.update(res.info)
    return Detections(res.keys, np.zeros((len(res.keys), 0, 2)), res.points, res.image_size, path=path,
                      camera=camera, reason=res.reason, info=merged)


# ======================================================================================== rendering


