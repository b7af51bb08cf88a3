"""Symmetries of point-target boards: the key relabelings under which a board's points map onto themselves.

A detector's ordering is only defined up to these (a symmetric grid looks the same rotated by 180°), so
detection picks one of them by the orientation rule (``rgbt.detect.points.labels``).
"""

from __future__ import annotations

import functools

import numpy as np

from rgbt.board.base import BoardLike
from rgbt.board.layout import grid_xy, pattern_valid_keys

__all__ = ["D4", "pattern_symmetries", "symmetry_perms"]

# the 8 symmetries of the square lattice, as integer (row, col) maps: 4 rotations, then 4 reflections
D4 = tuple(np.array(m, dtype=np.int64) for m in (
    [[1, 0], [0, 1]], [[0, -1], [1, 0]], [[-1, 0], [0, -1]], [[0, 1], [-1, 0]],  # rotations
    [[-1, 0], [0, 1]], [[1, 0], [0, -1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]],  # reflections
))


@functools.lru_cache(maxsize=64)
def symmetry_perms(board: BoardLike, proper_only: bool) -> tuple[np.ndarray, ...]:
    """:func:`pattern_symmetries` as cached read-only arrays (identity first)."""
    keys = pattern_valid_keys(board)
    xy = grid_xy(board)[keys]
    c = (xy.min(0) + xy.max(0)) / 2
    unit = max(board.square_size_m, board.spacing_m) * 1e-3 or 1e-6
    lookup = {tuple(np.round((p - c) / unit).astype(np.int64)): int(k) for p, k in zip(xy, keys, strict=True)}
    perms = []
    for M in D4[:4] if proper_only else D4:
        t = (xy - c) @ M.T.astype(np.float64)
        perm = np.full(len(grid_xy(board)), -1, dtype=np.int64)
        ok = True
        for k, p in zip(keys, t, strict=True):
            j = lookup.get(tuple(np.round(p / unit).astype(np.int64)))
            if j is None:
                ok = False
                break
            perm[k] = j
        if ok:
            perm.setflags(write=False)
            perms.append(perm)
    return tuple(perms)


def pattern_symmetries(board: BoardLike, proper_only: bool = True) -> list[np.ndarray]:
    """Key relabelings under which the board's points map onto themselves.

    Each entry is an array ``perm`` over all keys: relabeling a detection's keys ``k`` as ``perm[k]``
    describes the same image with the board rotated (``proper_only=False`` adds mirror images). The
    identity comes first. A symmetric chessboard or circle grid has two (identity and 180°), a square
    one four; an asymmetric circle grid with an odd number of rows only the identity. Use this to check
    that two cameras labelled one view the same way (``info["orientation_margin"]`` near 0).
    """
    return [p.copy() for p in symmetry_perms(board, proper_only)]
