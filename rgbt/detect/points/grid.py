"""The X-corner grid grower: checkerboard corners found without OpenCV's complete-board search.

X-corner candidates from the Hessian's saddle response at several scales, each checked by the four-arc
intensity pattern on a ring around it (:func:`ring_check`), then a lattice grown from a seed by predicting
each neighbour from a local homography (:class:`_Grower`). Placing the lattice on the board is
``rgbt.detect.points.chessboard``'s job. Pixel convention: OpenCV's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rgbt.utils import bilinear

__all__ = ["SUBPIX", "Corners", "corners_present", "grow_grids", "line_diff", "noise_level", "ring_check"]

SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.005)


@dataclass
class Corners:
    """X-corner candidates: positions, the two edge-line angles through each, contrast, ring radius."""

    pts: np.ndarray  # (K, 2)
    ang: np.ndarray  # (K, 2) the two edge-line angles through each corner, radians in [0, pi)
    contrast: np.ndarray  # (K,)
    radius: np.ndarray  # (K,) ring radius the corner passed the X-junction test at

    @staticmethod
    def empty() -> Corners:
        return Corners(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))


_N_RING = 48


_RING = np.stack([np.cos(np.arange(_N_RING) * 2 * np.pi / _N_RING),
                  np.sin(np.arange(_N_RING) * 2 * np.pi / _N_RING)], axis=1)


def ring_check(img: np.ndarray, pts: np.ndarray, radius: float, min_contrast: float,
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
    ring = pts[:, None, :] + radius * _RING[None]
    prof = bilinear(img, ring[..., 0], ring[..., 1])  # (K, N)
    prof = (np.roll(prof, 1, axis=1) + 2 * prof + np.roll(prof, -1, axis=1)) / 4  # tame pixel noise
    lo, hi = np.percentile(prof, (10, 90), axis=1)  # one call: this runs for every candidate the grid grows to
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
    good = line_diff(l1, l2) > math.radians(20)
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


def line_diff(a: float | np.ndarray, b: float | np.ndarray) -> Any:
    """Angle between line directions (mod pi), in [0, pi/2]."""
    d = np.abs((np.asarray(a) - np.asarray(b)) % np.pi)
    return np.minimum(d, np.pi - d)


def noise_level(img: np.ndarray) -> float:
    """Robust pixel-noise sigma of an image (MAD of its high-pass), never 0."""
    hp = img - cv2.GaussianBlur(img, (0, 0), 1.0)
    return float(1.4826 * np.median(np.abs(hp[:: 2, :: 2]))) + 1e-3


def _xcorners(img: np.ndarray, sigma: float, max_points: int = 20000) -> Corners:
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
        return Corners.empty()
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
        return Corners.empty()
    sharp = cv2.GaussianBlur(img, (0, 0), max(0.7, 0.5 * sigma))
    min_contrast = max(6.0 * noise_level(sharp), 4.0)
    ok = np.zeros(len(pts), bool)
    for r in radii:
        ok |= ring_check(sharp, pts.astype(np.float64), r, min_contrast, tol=None)[0]
    pts = pts[ok]
    if len(pts) == 0:
        return Corners.empty()
    win = max(2, int(round(1.5 * sigma)))
    ref = cv2.cornerSubPix(sharp, pts.reshape(-1, 1, 2).copy(), (win, win), (-1, -1), SUBPIX).reshape(-1, 2)
    moved = np.linalg.norm(ref - pts, axis=1) < max(1.5, sigma)
    ref = ref[moved].astype(np.float64)
    ok = np.zeros(len(ref), bool)
    ang = np.zeros((len(ref), 2))
    con = np.zeros(len(ref))
    rad = np.zeros(len(ref))
    for r in radii:  # the larger ring wins where both pass
        o, a, c = ring_check(sharp, ref, r, min_contrast)
        ok |= o
        ang[o], con[o], rad[o] = a[o], c[o], r
    ref, ang, con, rad = ref[ok], ang[ok], con[ok], rad[ok]
    keep = _dedupe(ref, 1.5)
    return Corners(ref[keep], ang[keep], con[keep], rad[keep])


def _dedupe(pts: np.ndarray, dist: float) -> np.ndarray:
    """Mask keeping the first of any points closer than ``dist`` (earlier points win)."""
    keep = np.ones(len(pts), bool)
    for i in range(len(pts)):
        if keep[i]:
            d = np.linalg.norm(pts[i + 1 :] - pts[i], axis=1)
            keep[i + 1 :][d < dist] = False
    return keep


def _xcorners_multiscale(img: np.ndarray, sigmas: list[float]) -> Corners:
    """Union of the candidates of every scale; where scales agree the coarser (less noisy) one is kept."""
    parts = [_xcorners(img, s) for s in sorted(sigmas, reverse=True)]
    parts = [p for p in parts if len(p.pts)]
    if not parts:
        return Corners.empty()
    allc = Corners(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("pts", "ang", "contrast", "radius")))
    keep = _dedupe(allc.pts, 1.5)
    return Corners(allc.pts[keep], allc.ang[keep], allc.contrast[keep], allc.radius[keep])


class _Grower:
    """Grow a checkerboard lattice over X-corner candidates (lattice coords (i, j) -> candidate)."""

    def __init__(self, img: np.ndarray, c: Corners):
        self.img = cv2.GaussianBlur(img, (0, 0), 1.0)
        self.c = c
        self.noise = noise_level(self.img)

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
        pa, pb = mids + off * n, mids - off * n
        a = bilinear(self.img, pa[:, 0], pa[:, 1])
        b = bilinear(self.img, pb[:, 0], pb[:, 1])
        d = a - b
        need = max(0.3 * contrast, 3.0 * self.noise)
        return bool((np.abs(d) > need).all() and (np.sign(d) == np.sign(d[0])).all())

    def _angles_ok(self, j: int, dirs: list[np.ndarray]) -> bool:
        la = np.array([math.atan2(d[1], d[0]) % np.pi for d in dirs])
        ang = self.c.ang[j]
        tol = math.radians(20)
        return all(min(line_diff(a, ang[0]), line_diff(a, ang[1])) < tol for a in la)

    def seed(self, i: int) -> dict[tuple[int, int], int] | None:
        """A first lattice cell around candidate ``i``: its neighbours along both edge directions, or None."""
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
                ok &= np.minimum(line_diff(ang[:, 0], phi), line_diff(ang[:, 1], phi)) < math.radians(20)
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
        """Grow ``grid`` (lattice (i, j) -> candidate index) until no neighbour position can be filled."""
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
                             SUBPIX).reshape(2).astype(np.float64)
        if np.linalg.norm(p - pred) > tol:
            return -1
        if used and np.min(np.linalg.norm(self.c.pts[list(used)] - p, axis=1)) < 0.5 * tol:
            return -1  # slid onto a corner that is already in the grid
        ok, ang, con = ring_check(self.img, p[None], radius, max(6.0 * self.noise, 4.0))
        if not ok[0]:
            return -1
        self.c = Corners(np.vstack([self.c.pts, p[None]]), np.vstack([self.c.ang, ang]),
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
                sq[(a, b)] = float(bilinear(self.img, ctr[None, 0], ctr[None, 1])[0])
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


def grow_grids(img_f: np.ndarray, sigmas: list[float],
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


def corners_present(img: np.ndarray, pts: np.ndarray, spacing: float, noise: float) -> np.ndarray:
    """(K,) bool: is there a checkerboard X-corner at each predicted point (within a quarter square)?"""
    if len(pts) == 0:
        return np.zeros(0, bool)
    radius = float(np.clip(0.3 * spacing, 2.5, 8.0))
    win = max(2, int(round(0.6 * radius)))
    ref = cv2.cornerSubPix(img, pts.reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1),
                           SUBPIX).reshape(-1, 2).astype(np.float64)
    ok, _, _ = ring_check(img, ref, radius, max(6.0 * noise, 4.0))
    return ok & (np.linalg.norm(ref - pts, axis=1) < 0.25 * spacing)
