"""Chessboards: OpenCV's ``findChessboardCornersSB`` for a complete board, else the X-corner grid grower.

Partial views, boards with a covered block of squares and low-resolution thermal frames go through the grid
grower (``rgbt.detect.points.grid``); the lattice it finds is placed on the board where it fits (the covered
block and the board edges seen in the image fix the offset of partial views, :func:`_place`).

Both paths end in the same last accuracy step (``rgbt.detect.points.saddle.refine_saddles``), run on the
image as given (not on the contrast-equalised copy): each corner is refined with a window inside its own
four squares (sized from its neighbours, not from the median square, so a foreshortened outer column's
window no longer reaches the board's edge), checked for a clean saddle, re-fitted from its lattice
prediction or dropped; ``info["saddle"]`` counts the re-fitted and dropped corners and why.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.board.layout import hidden_mask, pattern_grid_shape, pattern_keypoint_positions, pattern_valid_keys
from rgbt.board.symmetry import D4
from rgbt.detect.explain import image_quality, quality_words
from rgbt.detect.points.grid import corners_present, grow_grids, noise_level
from rgbt.detect.points.labels import orient_labels, pose_frame
from rgbt.detect.points.result import PatternResult, as_u8, empty_result, pattern_result
from rgbt.detect.points.saddle import refine_saddles
from rgbt.utils import bilinear

__all__ = ["find_chessboard"]

def _find_sb(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, pts = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or pts is None or len(pts) != rows * cols:
        return None
    return pts.reshape(-1, 2).astype(np.float64)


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
    hidden = hidden_mask(board).reshape(n_r, n_c)
    h, w = img.shape
    noise = noise_level(img)
    ext = lat.max(0) - lat.min(0) + 1
    max_drop = max(2, int(0.2 * len(lat)))
    cands = []
    for gi, M in enumerate(D4):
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
        fr = pose_frame(board, keys, pts[keep])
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
            present = corners_present(img, uv[inside], spacing, noise)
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


def _final_subpix(gray: np.ndarray, keys: np.ndarray, pts: np.ndarray, n_c: int) -> tuple[np.ndarray, np.ndarray,
                                                                                     dict[str, Any]]:
    """The last accuracy step (``rgbt.detect.points.saddle``): each corner refined on its saddle point with a
    window inside its own four squares, checked, re-fitted or dropped. Returns keys, points, info."""
    rc = np.stack(np.divmod(np.asarray(keys, np.int64), n_c), axis=1)
    fit = refine_saddles(gray, rc, pts)
    return np.asarray(keys)[fit.keep], fit.points[fit.keep], fit.info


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
        pa, pb = m + off * n, m - off * n
        d.append(bilinear(img, pa[:, 0], pa[:, 1]) - bilinear(img, pb[:, 0], pb[:, 1]))
    d = np.stack(d, 1)
    same = (np.sign(d) == np.sign(d[:, :1])).all(1)
    strong = np.abs(d).min(1) > max(3.0 * noise_level(img), 2.0)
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
    noise = noise_level(img)
    sides = [np.stack([np.arange(n_c), np.full(n_c, -1)], 1), np.stack([np.arange(n_c), np.full(n_c, n_r)], 1),
             np.stack([np.full(n_r, -1), np.arange(n_r)], 1), np.stack([np.full(n_r, n_c), np.arange(n_r)], 1)]
    for side in sides:
        uv = cv2.perspectiveTransform(side.astype(np.float64)[None], H)[0]
        inside = (uv[:, 0] > 8) & (uv[:, 0] < w - 9) & (uv[:, 1] > 8) & (uv[:, 1] < h - 9)
        if inside.sum() >= 2 and corners_present(img, uv[inside], spacing, noise).mean() >= 0.5:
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


def _chessboard_sb(gray: np.ndarray, board: Board, info: dict[str, Any],
                   original: np.ndarray) -> PatternResult | str | None:
    """A complete board through SB: the result, a reason string (board larger than the file says), or None.
    SB reads ``gray`` (the image as given or its contrast-equalised copy); corners are refined in ``original``."""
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
    keys, oinfo = orient_labels(board, np.arange(n_r * n_c), pts)
    if keys is None:
        return None
    # SB's own sub-pixel step leaves ~0.1 px; a saddle refinement does better (tests).
    keys, pts, sinfo = _final_subpix(original, keys, pts, n_c)
    return pattern_result(keys, pts, (w, h), "", {**info, "method": "sb", "partial": False, "scale": round(scale, 4),
                                                  **oinfo, "saddle": sinfo})


def _chessboard_grid(gray: np.ndarray, board: Board, info: dict[str, Any], min_points: int,
                     original: np.ndarray) -> PatternResult:
    h, w = gray.shape
    n_c = board.cols
    n_valid = len(pattern_valid_keys(board))
    img_f = gray.astype(np.float32)
    # Work at a resolution where squares are tens of pixels at most; map back and refine at full size.
    scale = min(1.0, 1000.0 / max(h, w))
    work = img_f
    if scale < 1:
        work = cv2.resize(img_f, (int(round(w * scale)), int(round(h * scale))), interpolation=cv2.INTER_AREA)
    grid, stats = grow_grids(work, [1.0, 1.6, 2.6, 4.2], n_valid)
    info = {**info, "method": "grid", "candidates": stats["candidates"], "scale": round(scale, 4)}
    if len(grid) < min_points:
        if stats["candidates"] == 0:
            why = "no checkerboard corners found"
        elif not grid:
            why = f"{stats['candidates']} corner-like points found, but they do not form a checkerboard grid"
        else:
            why = f"only {len(grid)} corners of the {n_c} x {board.rows} board found in one grid (need {min_points})"
        return empty_result((w, h), why, info)
    lat = np.array(list(grid.keys()), np.int64)
    pts = np.array(list(grid.values()), np.float64)
    pts = (pts + 0.5) / scale - 0.5 if scale < 1 else pts
    keys, keep, pinfo, why = _place(board, lat, pts, cv2.GaussianBlur(img_f, (0, 0), 1.0))
    if keys is None:
        return empty_result((w, h), why, info)
    pts = pts[keep]
    spacing = _min_spacing(keys, pts, n_c)
    keys, pts, sinfo = _final_subpix(original, keys, pts, n_c)
    if len(keys) < min_points:
        return empty_result((w, h), f"only {len(keys)} corners of the {n_c} x {board.rows} board sit on a clean "
                            f"saddle point (need {min_points})", info)
    info.update(pinfo, partial=len(keys) < n_valid, spacing_px=round(spacing, 2), saddle=sinfo)
    if spacing < 5:
        info["warning"] = f"squares are only ~{spacing:.1f} px: corners are imprecise (too small)"
    return pattern_result(keys, pts, (w, h), "", info)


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
    gray = as_u8(gray)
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
            got = _chessboard_sb(img, board, {**info, "contrast": name}, gray)
            if isinstance(got, PatternResult):
                return got
            if isinstance(got, str):
                larger = got
    if larger:
        return empty_result((w, h), larger, info)
    if not allow_partial:
        q = quality_words(image_quality(gray))
        return empty_result((w, h), f"no complete {n_c} x {n_r} chessboard found" + (f" ({q})" if q else ""), info)
    best: PatternResult | None = None
    for name, img in variants():
        res = _chessboard_grid(img, board, {**info, "contrast": name}, min_points, gray)
        if best is None or len(res) > len(best):
            best = res
        if len(best) >= n_valid:
            break
    assert best is not None
    if not len(best):
        q = quality_words(image_quality(gray))
        if q:
            best.reason += f"; {q}"
    return best
