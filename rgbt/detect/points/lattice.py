"""A circle grid found among candidate points: a lattice grown from a seed cell, then placed on the board.

1. Seed: a candidate A, two of its nearest neighbours B and C of similar size that span an angle, and a
   fourth candidate D where the parallelogram A, B, C predicts it (B + C - A): lattice cell (0,0), (1,0),
   (0,1), (1,1).
2. Growth: every empty lattice position next to the lattice is predicted by a homography fitted to the
   lattice points around it (so perspective and lens distortion only need to be smooth, not absent),
   and takes the nearest candidate within a fraction of the local spacing whose size matches its
   neighbours'. Repeated until nothing more joins.
3. Placement: the grown lattice's integer coordinates are matched to the board's keypoints in their
   nearest-neighbour basis (symmetric grids: (col, row); asymmetric grids, OpenCV's layout, are a square
   lattice rotated by 45°) by an integer unimodular map and a shift. Every match is a labelling; the
   board's symmetries give several (``rgbt.detect.points.labels`` picks among them).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.board.layout import grid_xy

__all__ = ["GridMatch", "board_lattice", "grow_lattice", "match_board"]

# integer 2x2 maps with entries in -2..2 and determinant +-1: the lattice bases a grown lattice may have
_UNIMODULAR = tuple(
    np.array(m, dtype=np.int64).reshape(2, 2)
    for m in itertools.product(range(-2, 3), repeat=4)
    if abs(m[0] * m[3] - m[1] * m[2]) == 1
)


def board_lattice(board: Board) -> np.ndarray:
    """(rows * cols, 2) integer lattice coordinates of every circle in the board's nearest-neighbour basis."""
    xy = np.rint(grid_xy(board) / board.spacing_m).astype(np.int64)
    if board.symmetric:
        return xy
    x, y = xy[:, 0], xy[:, 1]  # x + y is even in OpenCV's asymmetric layout
    return np.stack([(x + y) // 2, (x - y) // 2], axis=1)


@dataclass
class _Grower:
    pts: np.ndarray  # (N, 2) candidate centres
    size: np.ndarray  # (N,) sqrt(area)
    cap: int

    def __post_init__(self) -> None:
        self.pos: dict[tuple[int, int], int] = {}
        self.used = np.zeros(len(self.pts), bool)

    def add(self, p: tuple[int, int], i: int) -> None:
        self.pos[p] = i
        self.used[i] = True

    def _predict(self, p: tuple[int, int]) -> tuple[np.ndarray, float, float] | None:
        """Predicted pixel, local spacing and mean neighbour size at lattice position ``p``."""
        near = [(q, i) for q, i in self.pos.items() if max(abs(q[0] - p[0]), abs(q[1] - p[1])) <= 2]
        if len(near) < 4:
            return None
        near.sort(key=lambda t: abs(t[0][0] - p[0]) + abs(t[0][1] - p[1]))
        near = near[:12]
        L = np.array([q for q, _ in near], np.float64)
        X = self.pts[[i for _, i in near]]
        if np.linalg.matrix_rank(L - L.mean(0)) < 2:
            return None
        if _spans_a_quad(L):  # perspective: a homography (strong foreshortening shrinks steps fast)
            H, _ = cv2.findHomography(L, X, 0)
        else:  # points on a line and one more: only an affine map is fixed
            A, *_ = np.linalg.lstsq(np.column_stack([L, np.ones(len(L))]), X, rcond=None)
            H = np.vstack([A.T, [0.0, 0.0, 1.0]])
        if H is None or not np.all(np.isfinite(H)):
            return None
        q = np.array([[[p[0], p[1]], [p[0] + 1, p[1]], [p[0], p[1] + 1]]], np.float64)
        y = cv2.perspectiveTransform(q, H)[0]
        spacing = min(float(np.linalg.norm(y[1] - y[0])), float(np.linalg.norm(y[2] - y[0])))
        return y[0], spacing, float(np.mean(self.size[[i for _, i in near[:4]]]))

    def _support(self, p: tuple[int, int]) -> int:
        """Lattice points within one step (diagonals too) of ``p``."""
        return sum((p[0] + a, p[1] + b) in self.pos for a in (-1, 0, 1) for b in (-1, 0, 1))

    def grow(self) -> None:
        """Fill the lattice outwards, the best-supported empty position first; a position is tried again
        once more points surround it (an early prediction from few points may have missed)."""
        tried: dict[tuple[int, int], int] = {}
        steps = ((1, 0), (-1, 0), (0, 1), (0, -1))
        while len(self.pos) < self.cap:
            frontier = {(q[0] + d0, q[1] + d1) for q in self.pos for d0, d1 in steps} - set(self.pos)
            ranked = sorted(((self._support(p), p) for p in frontier if tried.get(p, -1) < self._support(p)),
                            reverse=True)
            added = False
            for n, p in ranked:
                tried[p] = n
                pred = self._predict(p)
                if pred is None:
                    continue
                uv, spacing, size = pred
                d = np.linalg.norm(self.pts - uv, axis=1)
                d[self.used] = np.inf
                j = int(np.argmin(d))
                if d[j] < 0.3 * spacing and 0.6 < self.size[j] / size < 1.6:
                    self.add(p, j)
                    added = True
                    break  # supports changed: rank again
            if not added:
                return


def _spans_a_quad(L: np.ndarray) -> bool:
    """Whether lattice points (K, 2) fix a homography: two columns and two rows of two or more points each."""
    for axis in (0, 1):
        _vals, counts = np.unique(L[:, axis], return_counts=True)
        if (counts >= 2).sum() < 2:
            return False
    return True


def _seeds(pts: np.ndarray, size: np.ndarray, a: int) -> list[tuple[int, int, int, int]]:
    """Seed cells (A, B, C, D) at candidate ``a``: B, C among its nearest similar neighbours, D at B + C - A."""
    d = np.linalg.norm(pts - pts[a], axis=1)
    d[a] = np.inf
    similar = (size / size[a] > 0.6) & (size / size[a] < 1.6)
    d[~similar] = np.inf
    nn = [int(i) for i in np.argsort(d)[:5] if math.isfinite(d[i])]
    out = []
    for b, c in itertools.combinations(nn, 2):
        vb, vc = pts[b] - pts[a], pts[c] - pts[a]
        nb, nc = float(np.linalg.norm(vb)), float(np.linalg.norm(vc))
        cosang = float(vb @ vc) / (nb * nc)
        if abs(cosang) > 0.82 or not 0.4 < nb / nc < 2.5:
            continue
        pd = pts[b] + pts[c] - pts[a]
        e = np.linalg.norm(pts - pd, axis=1)
        e[[a, b, c]] = np.inf
        j = int(np.argmin(e))
        if e[j] < 0.25 * min(nb, nc) and 0.6 < size[j] / size[a] < 1.6:
            out.append((a, b, c, j))
    return out


def grow_lattice(pts: np.ndarray, size: np.ndarray, n_target: int, max_seeds: int = 40
                 ) -> dict[tuple[int, int], int]:
    """Largest lattice grown over the candidates: lattice position (p, q) -> candidate index.

    Seeds are tried from the best-supported candidates on; the search stops at the first lattice with
    ``n_target`` points (the board's count).
    """
    best: dict[tuple[int, int], int] = {}
    if len(pts) < 4:
        return best
    cap = 2 * n_target + 4
    order = np.argsort(-size)  # larger candidates first: board circles, not specks
    seen_in_best: set[int] = set()
    tries = 0
    for a in order:
        if int(a) in seen_in_best:
            continue
        for cell in _seeds(pts, size, int(a)):
            tries += 1
            g = _Grower(pts, size, cap)
            for p, i in zip(((0, 0), (1, 0), (0, 1), (1, 1)), cell, strict=True):
                g.add(p, i)
            g.grow()
            if len(g.pos) > len(best):
                best = dict(g.pos)
                seen_in_best = set(best.values())
            if len(best) >= n_target or tries >= max_seeds:
                return best
            break  # one seed cell per candidate: the next candidate gets its turn
    return best


@dataclass
class GridMatch:
    """Result of placing a grown lattice on the board: ``keys`` (K,) and candidate indices ``idx`` (K,) of a
    full match (None when there is none), and the grown lattice's shape in its most compact basis."""

    keys: np.ndarray | None
    idx: np.ndarray | None
    shape: tuple[int, int]
    n_found: int


def _encode(a: np.ndarray) -> np.ndarray:
    return (a[:, 0] + 4096) * 8192 + (a[:, 1] + 4096)


def match_board(board: Board, lattice: dict[tuple[int, int], int]) -> GridMatch:
    """Place a grown lattice on the board: the first integer unimodular map + shift that maps it onto the
    board's lattice exactly (every circle found, nothing extra)."""
    S = board_lattice(board)
    s_code = _encode(S)
    order = np.argsort(s_code)
    s_sorted = s_code[order]
    L = np.array(list(lattice.keys()), np.int64).reshape(-1, 2)
    idx = np.array(list(lattice.values()), np.int64)
    shape = (0, 0)
    best_area = math.inf
    for M in _UNIMODULAR:
        T = L @ M.T
        ext = T.max(0) - T.min(0) + 1
        if ext[0] * ext[1] < best_area:
            best_area, shape = float(ext[0] * ext[1]), (int(ext[0]), int(ext[1]))
        if len(L) != len(S):
            continue
        t = S[np.lexsort((S[:, 1], S[:, 0]))[0]] - T[np.lexsort((T[:, 1], T[:, 0]))[0]]
        code = _encode(T + t)
        pos = np.searchsorted(s_sorted, code)
        pos = np.clip(pos, 0, len(s_sorted) - 1)
        if np.all(s_sorted[pos] == code):
            keys = order[pos]  # board keys: row-major index into grid_xy == index into S
            if len(np.unique(keys)) == len(keys):
                return GridMatch(keys.astype(np.int64), idx, shape, len(L))
    return GridMatch(None, None, shape, len(L))
