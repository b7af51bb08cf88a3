"""Sub-pixel tag corners at full resolution: :func:`refine_corners` picks edges, template or cornerSubPix.

``"edges"`` fits lines to the tag's outer border (``rgbt.detect.edges``); ``"template"`` fits a blurred model
of the whole tag with side bows for lens distortion (``rgbt.detect.template``), which stays accurate on
small, blurred thermal tags; ``"auto"`` uses edges, and the template where cells are small against the blur.
Measured on the synthetic rig (RGB 2400×1800, thermal 640×512): decoder corners 0.72 / 0.76 px RMS,
cornerSubPix 0.25 / 0.44, OpenCV's AprilTag refinement 0.14 / 0.23, edges 0.07 / 0.29, template 0.06 / 0.08,
auto 0.07 / 0.08.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.edges import black_depth, refine_edges
from rgbt.detect.geometry import MAX_BLUR_PX, sane_quads
from rgbt.detect.result import quad_centres
from rgbt.detect.tags import n_cells, tag_cells
from rgbt.detect.template import refine_template
from rgbt.errors import DetectionError

__all__ = ["REFINE_METHODS", "refine_corners", "refine_subpix"]

REFINE_METHODS = ("auto", "edges", "template", "subpix", "apriltag", "none")

def refine_subpix(gray: np.ndarray, corners: np.ndarray, n: int) -> np.ndarray:
    """``cv2.cornerSubPix`` on each corner, window ~0.4 cell (for comparison, and as a last resort)."""
    g = gray if gray.dtype == np.float32 else gray.astype(np.float32)
    out = corners.copy()
    bit = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).min(axis=1) / n
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.001)
    h, w = g.shape
    for i, q in enumerate(corners):
        win = int(np.clip(round(0.4 * bit[i]), 2, 15)) if np.isfinite(bit[i]) else 2
        if not (np.isfinite(q).all() and (q >= 0).all() and (q[:, 0] <= w - 1).all() and (q[:, 1] <= h - 1).all()):
            continue  # cornerSubPix refuses corners outside the image
        pts = q.astype(np.float32).reshape(-1, 1, 2).copy()
        cv2.cornerSubPix(g, pts, (win, win), (-1, -1), crit)
        out[i] = pts.reshape(4, 2)
    return out


def refine_corners(gray: np.ndarray, corners: np.ndarray, ids: np.ndarray, board: Board, *,
                   method: str = "auto", dark_tags: bool = True, sigma_px: float = 1.0,
                   template_below: float = 6.0) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Sub-pixel tag corners (and centres) at the resolution of ``gray``.

    Args:
        gray: (H, W) image, any dtype (not modified, not copied).
        corners: (N, 4, 2) initial corners TL, TR, BR, BL (OpenCV pixel convention), good to ~2 px or half
            a cell.
        ids: (N,) tag ids: their codes tell the edge fit which parts of the border are safe to measure
            and give the template fit the whole pattern.
        board: the board (family, border width, tag spacing).
        method: ``"auto"`` (default: ``"edges"``, then ``"template"`` for tags whose cells are smaller than
            ``template_below`` blur sigmas, or whose border could not be measured), ``"edges"`` (fit lines
            to the outer border's edges and intersect them),
            ``"template"`` (fit a blurred model of the whole tag, with side bows for lens distortion),
            ``"subpix"`` (``cv2.cornerSubPix``) or ``"none"``.
        dark_tags: True when tags are darker than the plate in ``gray`` (False for raw thermal boards).
        sigma_px: starting guess of the blur (re-estimated).
        template_below: with ``"auto"``, the cell size (in blur sigmas) under which the template fit runs;
            measured on the synthetic rig it is the more accurate one there (0.06–0.09 px against
            0.09–0.37 px RMS for edges at 3–5 sigma per cell), and no better above ~6.

    Returns:
        ``(corners (N, 4, 2), centres (N, 2), info)``. Centres are the template model's tag centre where
        that fit ran (under lens distortion this is the projection of the true centre) and otherwise the
        intersection of the diagonals. ``info``: ``blur_px`` (estimated edge blur sigma), ``methods``
        (count per method used), ``unrefined`` (ids whose corners could not be refined).

    Example:
        >>> from rgbt.board import Board
        >>> b = Board(rows=1, cols=1, tag_size_m=0.08, tag_spacing_m=0.02)
        >>> img, m = b.render(1000.0)  # 80 px tag; TL corner at pixel (m * 1000 - 0.5, same)
        >>> q0 = np.array([[[20.0, 19.0], [100.5, 20.0], [99.0, 100.0], [19.0, 99.0]]])
        >>> c, ctr, info = refine_corners(img, q0, b.tag_ids, b)
        >>> bool(np.abs(c[0, 0] - (m * 1000 - 0.5)).max() < 0.05)
        True
    """
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    if method not in ("auto", "edges", "template", "subpix", "none"):
        raise DetectionError(f"unknown corner refinement {method!r}; expected auto, edges, template, subpix or none")
    n = n_cells(board)
    N = len(ids)
    info: dict[str, Any] = {"methods": {}, "unrefined": []}
    if N == 0 or method == "none":
        return corners.copy(), quad_centres(corners), info
    sane = sane_quads(corners, (gray.shape[1], gray.shape[0]))
    if not sane.all():
        # degenerate hypotheses (non-finite, absurdly large, self-intersecting) are returned as given and
        # listed; no window, profile or model is ever sized from their corners
        out, ctr = corners.copy(), np.full((N, 2), np.nan)
        if sane.any():
            out[sane], ctr[sane], info = refine_corners(gray, corners[sane], ids[sane], board, method=method,
                                                        dark_tags=dark_tags, sigma_px=sigma_px,
                                                        template_below=template_below)
        with np.errstate(invalid="ignore"):
            ctr[~sane] = quad_centres(corners[~sane])
        info["unrefined"] = sorted([*info.get("unrefined", []), *ids[~sane].tolist()])
        info["degenerate"] = ids[~sane].tolist()
        return out, ctr, info
    if method == "subpix":
        out = refine_subpix(gray, corners, n)
        info["methods"] = {"subpix": N}
        return out, quad_centres(out), info
    gap_cells = board.tag_spacing_m / board.tag_size_m * n if board.tag_spacing_m > 0 else 1.0
    sigma = float(np.clip(sigma_px, 0.2, MAX_BLUR_PX)) if math.isfinite(sigma_px) else 1.0
    cur = corners.copy()
    ok_e = np.zeros(N, bool)
    if method in ("auto", "edges"):
        depth = np.stack([black_depth(tag_cells(board.family, board.border_bits, int(i))) for i in ids])
        sign = 1.0 if dark_tags else -1.0
        cur, ok_e, sigma = refine_edges(gray, cur, depth, n, gap_cells, sign, sigma)
        # a second pass re-samples around tags that moved (their profiles were laid out on the old sides)
        again = ~ok_e | (np.linalg.norm(cur - corners, axis=2).max(axis=1) > 0.2)
        if again.any():
            c2, ok2, _ = refine_edges(gray, cur[again], depth[again], n, gap_cells, sign, sigma)
            cur[again], ok_e[again] = c2, ok2
    centres = quad_centres(cur)
    bit = np.linalg.norm(np.roll(cur, -1, axis=1) - cur, axis=2).min(axis=1) / n
    if method == "template":
        use_t = np.ones(N, bool)
    elif method == "auto":
        use_t = (bit < template_below * max(sigma, 0.3)) | ~ok_e
    else:
        use_t = np.zeros(N, bool)
    ok_t = np.zeros(N, bool)
    if use_t.any():
        cells = np.stack([tag_cells(board.family, board.border_bits, int(i)) for i in ids[use_t]])
        ct, cc, okk, sig_t = refine_template(gray, cur[use_t], cells, gap_cells, sigma)
        idx = np.nonzero(use_t)[0]
        cur[idx[okk]], centres[idx[okk]] = ct[okk], cc[okk]
        ok_t[idx[okk]] = True
        if okk.any() and not ok_e.any():
            sigma = float(np.median(sig_t[okk]))
    failed = ~(ok_e | ok_t)
    if method == "edges" and failed.any():
        # border too small or too blurred to measure: cornerSubPix is better than the decoder's corners
        cur[failed] = refine_subpix(gray, corners[failed], n)
        centres[failed] = quad_centres(cur[failed])
    info["blur_px"] = round(float(sigma), 3)
    info["methods"] = {k: int(v) for k, v in (("edges", (ok_e & ~ok_t).sum()), ("template", ok_t.sum()),
                                              ("subpix" if method == "edges" else "none", failed.sum())) if v}
    info["unrefined"] = ids[failed].tolist()
    return cur, centres, info
