"""One tag decoded more than once: decodes merged over preprocessing variants and scales (:class:`Found`),
and ids seen twice in one image (a second board in view, or a false decode) resolved to the main board."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from rgbt.board import Board

__all__ = ["Found", "resolve_duplicates"]

@dataclass
class Found:
    """Decoded tags at full resolution, merged over preprocessing variants and scales."""

    ids: list[int] = field(default_factory=list)
    corners: list[np.ndarray] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    foreign: set[int] = field(default_factory=set)
    rejected: list[np.ndarray] = field(default_factory=list)  # full-res quads
    counts: dict[str, int] = field(default_factory=dict)
    degenerate: int = 0  # decoded quads dropped as degenerate (see sane_quads)

    def add(self, tag_id: int, quad: np.ndarray, scale: float) -> None:
        """Merge one decode: a second decode of the same tag nearby keeps the one nearest full resolution."""
        side = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1).mean()
        c = quad.mean(axis=0)
        for k, (i, q) in enumerate(zip(self.ids, self.corners, strict=True)):
            if i == tag_id and np.linalg.norm(q.mean(axis=0) - c) < 0.5 * side:
                # the decode nearest full resolution is the better starting point (an enlarged image
                # shifts the decoder's corners by up to ~2 px on Kalibr grids)
                if abs(math.log(scale)) < abs(math.log(self.scale[k])):
                    self.corners[k], self.scale[k] = quad, scale
                return
        self.ids.append(int(tag_id))
        self.corners.append(quad)
        self.scale.append(scale)

    def __len__(self) -> int:
        return len(set(self.ids))


def resolve_duplicates(ids: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Keep one instance per id when an id was decoded more than once (a second board in view, or a
    false decode): the instances that agree with their neighbours on the main board. Returns a mask."""
    N = len(ids)
    uniq, cnt = np.unique(ids, return_counts=True)
    if (cnt <= 1).all():
        return np.ones(N, bool)
    rc = np.array([board.tag_grid_position(int(i)) for i in ids])
    P = board.tag_points(ids)[:, :4, :2]
    side = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2).mean(axis=1)
    adj = np.zeros((N, N), bool)
    for a in range(N):
        Ha = cv2.getPerspectiveTransform(P[a].astype(np.float32), corners[a].astype(np.float32))
        near = (np.abs(rc - rc[a]).max(axis=1) <= 2) & (ids != ids[a])
        for b in np.nonzero(near)[0]:
            pred = cv2.perspectiveTransform(P[b][None], Ha)[0]
            if np.linalg.norm(pred - corners[b], axis=1).max() < 0.3 * side[a]:
                adj[a, b] = adj[b, a] = True
    comp = -np.ones(N, int)
    for s in range(N):
        if comp[s] >= 0:
            continue
        stack, comp[s] = [s], s
        while stack:
            u = stack.pop()
            for v in np.nonzero(adj[u] & (comp < 0))[0]:
                comp[v] = s
                stack.append(v)
    sizes = np.bincount(comp, minlength=N)
    main = comp == np.argmax(sizes)
    dup = np.isin(ids, uniq[cnt > 1])
    dup_comp = np.unique(comp[dup])
    keep = main | (~dup & ~np.isin(comp, dup_comp))
    # an id twice even within the kept set: keep the instance with more consistent neighbours
    degree = adj.sum(axis=1)
    for i in np.unique(ids[keep]):
        k = np.nonzero(keep & (ids == i))[0]
        if len(k) > 1:
            keep[k] = False
            keep[k[np.argmax(degree[k])]] = True
    return keep
