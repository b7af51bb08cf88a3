"""Recovery of board tags the decoder missed, where their decoded neighbours say they must be.

Each missing tag is predicted by a homography of its nearest found neighbours, re-placed by matching the
tag's known pattern in a locally rectified patch (strong fisheye distortion puts predictions a cell or more
off), fitted with the template until it settles, and kept only if its code then reads right (<= 3 wrong bits
of 36, or up to 15% while no other code in any rotation is as near: these positions are predicted, so a read
may be harder than the decoder's own limit). Tags found feed the next round's predictions; the best reads go
first. Measured on Kalibr's grazing TUM-VI views: right 32 -> 36 of 36, top 32 -> 36 of 36.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.geometry import homographies_from_corners, sane_quads
from rgbt.detect.tags import MIN_PX_PER_CELL, aruco_dictionary, n_cells, tag_cells
from rgbt.detect.template import refine_template
from rgbt.utils import bilinear

__all__ = [
    "PATCH_MARGIN",
    "PATCH_PPC",
    "align_predicted",
    "code_agreement",
    "code_book",
    "expected_in_view",
    "nearest_other_code",
    "recover_missing",
    "rectified_patch",
]

PATCH_PPC = 8  # locally rectified patch for predicted tags: pixels per tag cell ...
PATCH_MARGIN = 5  # ... and cells of search margin around the tag: (n + 10) * 8 px square, fixed

def expected_in_view(board: Board, ids: np.ndarray, corners: np.ndarray, size: tuple[int, int]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Board tags that should be fully in view (homography from the found ones): (ids, px per cell)."""
    if len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    obj = board.tag_points(ids)[:, :4, :2].reshape(-1, 2)
    Hm, _ = cv2.findHomography(obj, corners.reshape(-1, 2), 0)
    if Hm is None:
        return np.zeros(0, np.int64), np.zeros(0)
    all_ids = board.tag_ids
    P = board.tag_points(all_ids)[:, :4, :2]
    proj = cv2.perspectiveTransform(P.reshape(1, -1, 2), Hm)[0].reshape(-1, 4, 2)
    n = n_cells(board)
    cell = np.linalg.norm(proj - np.roll(proj, -1, axis=1), axis=2).mean(axis=1) / n
    w, h = size
    inside = ((proj[..., 0] > cell[:, None]) & (proj[..., 0] < w - 1 - cell[:, None])
              & (proj[..., 1] > cell[:, None]) & (proj[..., 1] < h - 1 - cell[:, None])).all(axis=1)
    return all_ids[inside], cell[inside]


def code_agreement(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, dark_tags: bool, border: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """How well the image inside each quad matches its expected cell pattern: a decode with a known id.

    Samples the inner half of every cell (3×3 points) and splits cells at the midpoint between the
    expected black and white groups. Returns (fraction of code bits read right (T,), fraction of border
    cells read black (T,), separation d' of the two groups (T,), the code bits read (T, m, m) bool, True =
    black). With tag36h11 (minimum Hamming distance 11) ≤ 3 wrong bits of 36 cannot be another code, and
    clutter reads ~50%.
    """
    T, n = len(corners), cells.shape[1]
    off = (np.arange(3) - 1) * 0.25
    sub = (np.arange(n)[:, None] + 0.5 + off[None, :]).reshape(-1)  # (3n,)
    uu, vv = np.meshgrid(sub, sub)
    src = np.stack([uu.ravel(), vv.ravel()], 1)[None]
    Hs = homographies_from_corners(corners, n)
    inner = np.zeros((n, n), bool)
    inner[border:n - border, border:n - border] = True
    code, ring, sep = np.zeros(T), np.zeros(T), np.zeros(T)
    bits = np.zeros((T, n - 2 * border, n - 2 * border), bool)
    for k in range(T):
        pts = cv2.perspectiveTransform(src, Hs[k])[0]
        val = bilinear(gray, pts[:, 0], pts[:, 1]).reshape(n, 3, n, 3).mean(axis=(1, 3))
        if not dark_tags:
            val = -val
        blk, wht = val[cells[k]], val[~cells[k]]
        if len(blk) == 0 or len(wht) == 0:
            continue
        mid = 0.5 * (np.median(blk) + np.median(wht))
        read = val < mid  # True = black
        code[k] = np.mean(read[inner] == cells[k][inner])
        ring[k] = np.mean(read[~inner])
        pooled = math.sqrt(0.5 * (blk.var() + wht.var())) + 1e-9
        sep[k] = (wht.mean() - blk.mean()) / pooled
        bits[k] = read[border:n - border, border:n - border]
    return code, ring, sep, bits


@functools.lru_cache(maxsize=8)
def code_book(family: str) -> np.ndarray:
    """Every code of a family in its four rotations: (K, 4, m * m) bool, True = black."""
    d = aruco_dictionary(family)
    m = int(d.markerSize)
    out = np.zeros((d.bytesList.shape[0], 4, m * m), bool)
    for i in range(d.bytesList.shape[0]):
        c = cv2.aruco.generateImageMarker(d, i, m + 2, borderBits=1)[1:-1, 1:-1] < 128
        for r in range(4):
            out[i, r] = np.rot90(c, r).reshape(-1)
    return out


def nearest_other_code(bits: np.ndarray, family: str, tag_id: int) -> int:
    """Hamming distance from bits read (m, m) to the nearest code that is not ``tag_id`` upright: every other
    id in any rotation, and ``tag_id`` itself rotated."""
    book = code_book(family)
    dist = (book != bits.reshape(1, 1, -1)).sum(axis=2)
    dist[tag_id, 0] = bits.size + 1
    return int(dist.min())


def rectified_patch(gray: np.ndarray, quad: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The image around a tag hypothesis warped into that tag's own cell frame, float32.

    Patch pixel ``i`` (centre) is cell coordinate ``(i + 0.5) / PATCH_PPC - PATCH_MARGIN``; the patch is
    ``(n + 2 * PATCH_MARGIN) * PATCH_PPC`` pixels square, whatever the quad's size or position (a huge or
    far-off hypothesis cannot make it larger). Returns ``(patch, H patch px -> image px)``, or None for a
    degenerate quad.
    """
    if not sane_quads(quad[None], (gray.shape[1], gray.shape[0]))[0]:
        return None
    ppc, m = PATCH_PPC, PATCH_MARGIN
    side = (n + 2 * m) * ppc
    Hq = homographies_from_corners(quad[None], n)[0]
    A = np.array([[1.0 / ppc, 0, 0.5 / ppc - m], [0, 1.0 / ppc, 0.5 / ppc - m], [0, 0, 1]])
    Hp = Hq @ A
    if not np.isfinite(Hp).all():
        return None
    src = gray if gray.dtype in (np.uint8, np.uint16, np.float32) else gray.astype(np.float32)
    patch = cv2.warpPerspective(src, Hp, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
    return patch.astype(np.float32), Hp


@functools.lru_cache(maxsize=256)
def pattern_template(family: str, border_bits: int, tag_id: int, px: int, blur: float, dark: bool
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A tag's pattern with a one-cell quiet ring, ``px`` square, blurred; and the match mask, which leaves out
    the ring's corner cells (Kalibr grids put black squares there)."""
    cells = tag_cells(family, border_bits, tag_id)
    n = cells.shape[0]
    ind = np.zeros((n + 2, n + 2), np.float32)
    ind[1:-1, 1:-1] = cells
    big = np.kron(ind, np.ones((16, 16), np.float32))
    t = cv2.resize(big, (px, px), interpolation=cv2.INTER_AREA)
    t = 1.0 - t if dark else t
    if blur > 0.3:
        t = cv2.GaussianBlur(t, (0, 0), blur, borderType=cv2.BORDER_REPLICATE)
    mask = np.ones((px, px), np.float32)
    c = int(round(px / (n + 2)))
    for sl_y in (slice(0, c), slice(px - c, px)):
        for sl_x in (slice(0, c), slice(px - c, px)):
            mask[sl_y, sl_x] = 0.0
    return t, mask


def align_predicted(gray: np.ndarray, quads: np.ndarray, board: Board, ids: Sequence[int], dark_tags: bool,
                    blur_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-place predicted tags by finding their known pattern in a locally rectified patch.

    A prediction from neighbours can be off by a cell or more where lens distortion is strong (the edge of
    a fisheye view), and the template fit then settles one cell off, where most of the 2-cell border still
    overlaps. Each prediction's neighbourhood is warped into the predicted tag's own cell frame
    (:func:`rectified_patch`, fixed size), where the tag is close to square and upright; its expected
    pattern is matched there by normalised cross-correlation over shifts of up to ~4 cells and sizes
    0.8–1.25x; the best placement is mapped back to the image. Returns (quads (T, 4, 2), match score (T,),
    -1 where no patch could be made; the input quad is kept there).
    """
    n = n_cells(board)
    ppc = PATCH_PPC
    out = np.array(quads, dtype=np.float64, copy=True).reshape(-1, 4, 2)
    score = np.full(len(out), -1.0)
    for k, (q, tag_id) in enumerate(zip(out.copy(), ids, strict=True)):
        made = rectified_patch(gray, q, n)
        if made is None:
            continue
        patch, Hp = made
        bit = float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).min()) / n
        blur = float(np.clip(blur_px * ppc / max(bit, 1e-3), 0.0, ppc))
        best = (-2.0, 0.0, 0.0, 1.0)
        for s in (0.8, 0.9, 1.0, 1.12, 1.25):
            px = int(round((n + 2) * ppc * s))
            if px >= patch.shape[0] - 2:
                continue
            tmpl, mask = pattern_template(board.family, board.border_bits, int(tag_id), px, round(blur * s, 1),
                                          dark_tags)
            res = np.nan_to_num(cv2.matchTemplate(patch, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask), nan=-1.0,
                                posinf=-1.0, neginf=-1.0)
            j, i = np.unravel_index(int(np.argmax(res)), res.shape)
            v = float(res[j, i])
            if v <= best[0]:
                continue
            dx = dy = 0.0  # sub-pixel peak (parabola through the neighbours)
            if 0 < i < res.shape[1] - 1:
                a, b, c = res[j, i - 1], v, res[j, i + 1]
                dx = float(np.clip(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5)) if a - 2 * b + c < 0 else 0.0
            if 0 < j < res.shape[0] - 1:
                a, b, c = res[j - 1, i], v, res[j + 1, i]
                dy = float(np.clip(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5)) if a - 2 * b + c < 0 else 0.0
            best = (v, i + dx, j + dy, px / ((n + 2) * ppc))
        v, x, y, s_eff = best
        if v <= -1.0:
            continue
        # template pixel a lies on patch pixel x + a; the tag's outer corner is one ring cell in
        e0 = np.array([x + ppc * s_eff, y + ppc * s_eff])
        sq = e0[None] + n * ppc * s_eff * np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
        pts = np.concatenate([sq - 0.5, np.ones((4, 1))], axis=1) @ Hp.T  # patch edge coords -> centres -> image
        new = pts[:, :2] / pts[:, 2:]
        if sane_quads(new[None], (gray.shape[1], gray.shape[0]))[0]:
            out[k], score[k] = new, v
    return out, score


def recover_missing(gray: np.ndarray, board: Board, ids: np.ndarray, corners: np.ndarray, dark_tags: bool,
                    sigma: float, size: tuple[int, int], rejected: Sequence[np.ndarray] = (), rounds: int = 6
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Find board tags the decoder missed where the found neighbours say they must be.

    Each missing tag is predicted by a homography fitted to its found neighbours only (the 3x3 block of
    grid positions around it, else 5x5: local, so lens distortion matters little); a square the decoder
    saw but could not read (``rejected``) near the prediction is a better start when there is one. The
    prediction is then re-placed by matching the tag's known pattern in a locally rectified patch
    (:func:`align_predicted`), fitted with the whole-tag template (again from where each fit got to, until
    the corners settle), and accepted only if the image then reads as the expected code: >= 90% of its bits
    and of its border, well separated, or up to 15% of the bits wrong while the read stays less than half-way
    to every other code in any rotation. Tags recovered in one round are neighbours in the next (while some
    read almost perfectly, only those are taken), and a tag that failed is tried again once new neighbours
    predict it. Returns (ids, corners, centres) of the recovered tags.
    """
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2)
    rej_c = rej.mean(axis=1)
    n = n_cells(board)
    gap_cells = board.tag_spacing_m / board.tag_size_m * n if board.tag_spacing_m > 0 else 1.0
    known = {int(i): q for i, q in zip(ids, corners, strict=True)}
    rc = {int(i): board.tag_grid_position(int(i)) for i in board.tag_ids}
    out_ids: list[int] = []
    out_c: list[np.ndarray] = []
    out_ctr: list[np.ndarray] = []
    tried: dict[int, set[int]] = {}  # tag -> the neighbours that predicted it when it last failed
    w, h = size
    for rnd in range(rounds):
        cand, preds = [], []
        for m in board.tag_ids:
            m = int(m)
            if m in known:
                continue
            r0, c0 = rc[m]
            nb = [i for i in known if max(abs(rc[i][0] - r0), abs(rc[i][1] - c0)) <= 1]
            if len(nb) < 2:  # e.g. a corner of the board: reach one cell further
                nb = [i for i in known if max(abs(rc[i][0] - r0), abs(rc[i][1] - c0)) <= 2]
            if len(nb) < 2 or (m in tried and set(nb) <= tried[m]):
                continue  # too few neighbours, or none new since this tag last failed
            obj = board.tag_points(nb)[:, :4, :2].reshape(-1, 2)
            Hm, _ = cv2.findHomography(obj, np.array([known[i] for i in nb]).reshape(-1, 2), 0)
            if Hm is None or not np.isfinite(Hm).all():
                continue
            q = cv2.perspectiveTransform(board.tag_points([m])[:, :4, :2].reshape(1, -1, 2), Hm)[0]
            if not sane_quads(q[None], size)[0]:
                continue
            sides = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
            nb_side = float(np.median([np.linalg.norm(known[i] - np.roll(known[i], -1, axis=0), axis=1)
                                       for i in nb]))
            cell = sides.min() / n
            if (cell < MIN_PX_PER_CELL or sides.max() > 2 * nb_side
                    or sides.min() < 0.5 * nb_side or not cv2.isContourConvex(q.astype(np.float32))):
                continue
            if not ((q[:, 0] > cell) & (q[:, 0] < w - 1 - cell) & (q[:, 1] > cell) & (q[:, 1] < h - 1 - cell)).all():
                continue
            if len(rej):
                near = np.nonzero(np.linalg.norm(rej_c - q.mean(axis=0), axis=1) < 0.3 * sides.mean())[0]
                best_d, best_q = 0.35 * sides.mean(), None
                for r in near:
                    for rot in range(4):  # the rejected quad's corner order is arbitrary
                        rq = np.roll(rej[r], -rot, axis=0)
                        dist = np.linalg.norm(rq - q, axis=1).max()
                        if dist < best_d:
                            best_d, best_q = dist, rq
                if best_q is not None:
                    q = best_q
            cand.append(m)
            preds.append(q)
            tried[m] = set(nb)
        if not cand:
            break
        cells = np.stack([tag_cells(board.family, board.border_bits, i) for i in cand])
        blur = max(1.5 * sigma, 1.0)
        pq, _ = align_predicted(gray, np.array(preds), board, cand, dark_tags, sigma)
        ct, cc, ok, _ = refine_template(gray, pq, cells, gap_cells, blur)
        # A fit reads only the pixels near its starting edges, so from a prediction a few px off it stops
        # part-way; fit again from where it got to until the corners settle (seen: 4 px -> 0.6 px).
        active = ok.copy()
        for _ in range(4):
            if not active.any():
                break
            idx = np.nonzero(active)[0]
            ct2, cc2, ok2, _ = refine_template(gray, ct[idx], cells[idx], gap_cells, blur)
            moved = np.linalg.norm(ct2 - ct[idx], axis=2).max(axis=1)
            ct[idx[ok2]], cc[idx[ok2]] = ct2[ok2], cc2[ok2]
            active[idx] = ok2 & (moved > 0.05)
        code, ring, sep, bits = code_agreement(gray, ct, cells, dark_tags, board.border_bits)
        n_bits = bits[0].size
        wrong = np.rint((1.0 - code) * n_bits).astype(int)
        good = ok & (code >= 0.9) & (ring >= 0.9) & (sep >= 2.5)
        # The neighbours put this tag here, so a read may have a couple more wrong bits than the decoder's
        # own limit (small, foreshortened cells blur out) if it stays unambiguous: within 15% of the
        # expected code and less than half-way to the nearest other code in any rotation (for tag36h11,
        # minimum distance 11: at most 5 wrong of 36, which no other code can explain as well).
        for k in np.nonzero(ok & ~good & (ring >= 0.9) & (sep >= 2.5) & (wrong <= 0.15 * n_bits))[0]:
            good[k] = 2 * wrong[k] < nearest_other_code(bits[k], board.family, cand[k])
        # best evidence first: while some tags read (almost) perfectly, take only those; the others are
        # predicted again from them in the next round (a poor prediction can fit a sheared quad that
        # still reads 33 of 36 bits)
        strong = good & (code >= 0.97) & (ring >= 0.97) & (sep >= 4.0)
        if strong.any() and rnd < rounds - 1:
            for k in np.nonzero(good & ~strong)[0]:
                tried.pop(cand[k], None)  # deferred, not failed: predicted again next round
            good = strong
        for k in np.nonzero(good)[0]:
            known[cand[k]] = ct[k]
            out_ids.append(cand[k])
            out_c.append(ct[k])
            out_ctr.append(cc[k])
        if not good.any():
            break
    if not out_ids:
        return np.zeros(0, np.int64), np.zeros((0, 4, 2)), np.zeros((0, 2))
    return np.array(out_ids, np.int64), np.array(out_c), np.array(out_ctr)
