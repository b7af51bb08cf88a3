"""Board-file mismatch: detections that hold ids or grid positions the board file does not have, or that fit
a grid of another size than the file says (:func:`find_board_mismatch`).

AprilTag grids: a tag id only fixes a grid position through the file's ``cols`` (and ``first_id``): id ``i``
sits at ``divmod(i - first_id, cols)``. With the wrong ``cols`` the detected tag centres do not lie on one
projective grid. So every column count (and id offset) is tried: the one whose grid positions a homography
maps onto the detected centres with the smallest residual (relative to the tag pitch in the image) is the
board's. The row count then follows from the largest id seen, counting ids the file does not have when the
detector reports them (``Detections.info["foreign_ids"]``, or keys of plain arrays outside the board).

Point grids (chessboards, circles): the detector looks for the file's grid, so a mismatch shows as views
whose found grid does not fit the file (the detector's reason names its size), keys outside the grid, or a
file grid that no view ever fills.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from rgbt.intrinsics.views import _as_points
from rgbt.patterns import pattern_grid_shape

__all__ = ["BoardMismatch", "find_board_mismatch"]

# A homography maps a board's tag centres onto the detections to a small part of the tag pitch even under
# strong lens distortion (measured: < 0.05 pitch on the strongly distorted synthetic thermal camera, ~0.07 on
# real Kalibr fisheye grids); a wrong column count puts tags a large part of a pitch (or more) off.
_GRID_FITS = 0.12  # median residual / pitch below which a grid explains the detections
_GRID_BETTER = 3.0  # the best grid must beat the file's by this factor to be named instead
_MAX_VIEWS = 8  # views (those with the most tags) that check the file's grid
_SEARCH_VIEWS = 4  # of those, the ones that search other grids


@dataclass
class BoardMismatch:
    """What the detections say about the board file.

    ``kind``: ``"grid"`` (the ids fit another column count), ``"offset"`` (the ids fit the file's columns
    shifted: a wrong ``first_id``), ``"ids"`` (ids outside the file, the grid otherwise consistent),
    ``"point_grid"`` (a chessboard / circle grid of another size). ``severity``: ``"failed"`` when the
    calibration cannot be right with this file, ``"poor"`` when it works but the file is incomplete.
    """

    kind: str
    severity: str
    message: str
    evidence: dict[str, Any] = field(default_factory=dict)


def _grid_text(rows: int, cols: int, what: str) -> str:
    return f"{rows}×{cols} {what}"


def _id_ranges(ids: Sequence[int], limit: int = 6) -> str:
    """Compact ranges: 35–41, 44, 46–47."""
    ids = sorted(set(int(i) for i in ids))
    runs: list[tuple[int, int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    parts = [f"{a}–{b}" if b > a else f"{a}" for a, b in runs[:limit]]
    return ", ".join(parts) + (", ..." if len(runs) > limit else "")


def _tag_views(items: Sequence[Any]) -> tuple[list[tuple[np.ndarray, np.ndarray]], set[int], bool]:
    """Per view (tag ids, centres px), every id seen (with ids only the detector reported), and whether the
    detector reports ids the board does not have."""
    views: list[tuple[np.ndarray, np.ndarray]] = []
    seen: set[int] = set()
    reports_foreign = False
    for item in items:
        if isinstance(item, BaseException):
            continue
        info = getattr(item, "info", None)
        if isinstance(info, dict) and "foreign_ids" in info:
            reports_foreign = True
            seen.update(int(i) for i in info["foreign_ids"])
        try:
            keys, uv, *_ = _as_points(item, True)
        except TypeError:
            continue
        keys = np.asarray(keys, dtype=np.int64).reshape(-1)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        ok = np.all(np.isfinite(uv), axis=1)
        keys, uv = keys[ok], uv[ok]
        ids_all, k = np.divmod(keys, 5)
        seen.update(int(i) for i in np.unique(ids_all))
        ids, centres = [], []
        for i in np.unique(ids_all):
            m = ids_all == i
            if np.sum(m & (k == 4)) == 1:
                centres.append(uv[m & (k == 4)][0])
            elif np.sum(m & (k < 4)) == 4 and len(np.unique(k[m & (k < 4)])) == 4:
                centres.append(uv[m & (k < 4)].mean(axis=0))
            else:
                continue
            ids.append(int(i))
        if len(ids) >= 6 and _spans_area(np.array(centres)):
            views.append((np.array(ids, dtype=np.int64), np.array(centres)))
    return views, seen, reports_foreign


def _spans_area(px: np.ndarray) -> bool:
    """Points that span an area in the image (not one line of tags)."""
    s = np.linalg.svd(px - px.mean(0), compute_uv=False)
    return bool(s[0] > 0 and s[1] / s[0] > 0.05)


def _grid_score(ids: np.ndarray, centres: np.ndarray, cols: int, base: int) -> float | None:
    """Median residual / pitch of the best homography from grid positions ``divmod(id - base, cols)`` onto
    the centres; None when the positions span less than two rows and two columns."""
    r, c = np.divmod(ids - base, cols)
    if np.ptp(r) < 1 or np.ptp(c) < 1:
        return None
    X = np.stack([c, r], axis=1).astype(np.float64)
    if np.linalg.svd(X - X.mean(0), compute_uv=False)[-1] < 0.5:
        return None
    H, _ = cv2.findHomography(X, centres, 0)
    if H is None or not np.all(np.isfinite(H)):
        return None
    proj = cv2.perspectiveTransform(X[None], H)[0]
    m = X.mean(0)
    probe = cv2.perspectiveTransform(np.array([[m, m + [1, 0], m + [0, 1]]]), H)[0]
    pitch = 0.5 * (np.linalg.norm(probe[1] - probe[0]) + np.linalg.norm(probe[2] - probe[0]))
    if not pitch > 0:
        return None
    return float(np.median(np.linalg.norm(proj - centres, axis=1)) / pitch)


def _median_score(views: list[tuple[np.ndarray, np.ndarray]], cols: int, base: int) -> float | None:
    s = [_grid_score(ids, ctr, cols, base) for ids, ctr in views]
    s = [v for v in s if v is not None]
    return float(np.median(s)) if len(s) >= max(1, (len(views) + 1) // 2) else None


def _infer_tag_grid(views: list[tuple[np.ndarray, np.ndarray]], board: Any) -> dict[str, Any] | None:
    """The column count and id base that best explain the views: {cols, base, score, file_score}.

    The file's own grid is tried first; only when it does not fit are other column counts (up to twice the
    file's, at least 16) and id offsets searched, on the views with the most tags.
    """
    views = sorted(views, key=lambda v: -len(v[0]))[:_MAX_VIEWS]
    file_score = _median_score(views, board.cols, board.first_id)
    if file_score is not None and file_score < _GRID_FITS:
        return {"cols": board.cols, "base": board.first_id, "score": file_score, "file_score": file_score}
    views = views[:_SEARCH_VIEWS]
    span = max(int(np.ptp(ids)) + 1 for ids, _ in views)
    scores: dict[tuple[int, int], float] = {}
    for cols in range(2, min(max(2 * board.cols + 2, 16), span) + 1):
        for off in range(cols):
            v = _median_score(views, cols, board.first_id - off)
            if v is not None:
                scores[(cols, board.first_id - off)] = v
    if not scores:
        return None
    (cols, base), best = min(scores.items(), key=lambda kv: (round(kv[1], 6), kv[0][0] != board.cols, kv[0][0]))
    return {"cols": cols, "base": base, "score": best,
            "file_score": math.inf if file_score is None else file_score}


def _tag_mismatch(items: Sequence[Any], board: Any) -> BoardMismatch | None:
    views, seen, reports_foreign = _tag_views(items)
    n_file = board.rows * board.cols
    outside = sorted(i for i in seen if not board.first_id <= i < board.first_id + n_file)
    file_grid = _grid_text(board.rows, board.cols, "tags")
    ev: dict[str, Any] = {"file_grid": [board.rows, board.cols], "file_ids": [board.first_id,
                                                                               board.first_id + n_file - 1],
                          "ids_not_in_file": outside, "detector_reports_foreign_ids": reports_foreign}
    found = _infer_tag_grid(views, board) if views else None
    if found is not None:
        ev.update(inferred_cols=found["cols"], id_base=found["base"],
                  grid_residual_pitch=round(found["score"], 4),
                  file_grid_residual_pitch=round(found["file_score"], 4) if math.isfinite(found["file_score"])
                  else None)
    wrong_grid = (found is not None and found["score"] < _GRID_FITS
                  and (found["cols"], found["base"]) != (board.cols, board.first_id)
                  and found["file_score"] > _GRID_BETTER * max(found["score"], 1e-3)
                  and found["file_score"] > _GRID_FITS)
    if wrong_grid:
        cols, base = found["cols"], found["base"]
        ids = np.array(sorted(seen), dtype=np.int64)
        first = int(base + ((ids.min() - base) // cols) * cols)  # the first id of the top row seen
        rows = int((ids.max() - first) // cols + 1)
        ev.update(inferred_grid=[rows, cols], inferred_first_id=first)
        if cols != board.cols:
            # Without the ids the file lacks (a detector that drops them) the rows seen are a lower bound.
            found_grid = (f"a {rows}×{cols} grid" if reports_foreign or outside
                          else f"a grid {cols} tags wide (at least {rows} rows)")
            msg = (f"the board file says {file_grid} but the detections fit {found_grid} (the tag centres lie on "
                   f"one grid only when a row holds {cols} tags, not {board.cols})")
            if outside:
                msg += (f"; ids {_id_ranges(outside)} are not on the file's board (ids {board.first_id}–"
                        f"{board.first_id + n_file - 1})")
            return BoardMismatch("grid", "failed", msg + "; fix rows/cols in the board file", ev)
        return BoardMismatch("offset", "failed",
                             f"the tag ids are shifted against the board file: they fit its {board.cols} columns "
                             f"only when the top-left tag's id is {first} (the file says first_id "
                             f"{board.first_id}); fix first_id in the board file", ev)
    if outside:
        k = np.array(sorted(seen), dtype=np.int64) - board.first_id
        rows = int(k.max() // board.cols + 1) if len(k) and k.max() >= 0 else board.rows
        ev["inferred_grid"] = [max(rows, board.rows), board.cols]
        more = f"; the board looks like a {max(rows, board.rows)}×{board.cols} grid" if rows > board.rows else ""
        return BoardMismatch("ids", "poor",
                             f"the detections hold tag ids {_id_ranges(outside)} that the board file ({file_grid}, "
                             f"ids {board.first_id}–{board.first_id + n_file - 1}) does not have{more}; their "
                             "points were not used: check rows, cols and first_id in the board file", ev)
    return None


_FOUND_GRID = re.compile(r"grid of (\d+) x (\d+) (?:corners|circles)")


def _point_mismatch(items: Sequence[Any], board: Any) -> BoardMismatch | None:
    n_r, n_c = pattern_grid_shape(board)
    what = "circles" if board.type == "circles" else "inner corners"
    bigger: list[tuple[int, int]] = []
    outside = 0
    n_keys = 0
    full = 0
    spans: list[tuple[int, int]] = []
    for item in items:
        if isinstance(item, BaseException):
            continue
        m = _FOUND_GRID.search(str(getattr(item, "reason", "") or ""))
        if m:
            bigger.append((int(m.group(1)), int(m.group(2))))
        try:
            keys = np.asarray(_as_points(item, False)[0], dtype=np.int64).reshape(-1)
        except TypeError:
            continue
        bad = (keys < 0) | (keys >= n_r * n_c)
        outside += int(bad.sum())
        n_keys += len(keys)
        keys = keys[~bad]
        if len(keys):
            r, c = np.divmod(keys, n_c)
            spans.append((int(np.ptp(r)) + 1, int(np.ptp(c)) + 1))
            full += int(len(np.unique(keys)) >= n_r * n_c)
    ev: dict[str, Any] = {"file_grid": [n_r, n_c], "views_with_full_grid": full,
                          "largest_grid_seen": list(max(spans, key=lambda s: s[0] * s[1])) if spans else None,
                          "keys_outside_grid": outside, "views_with_bigger_grid": len(bigger)}
    file_grid = _grid_text(n_r, n_c, what)
    if outside and outside >= 0.05 * max(n_keys, 1):
        return BoardMismatch("point_grid", "failed",
                             f"{outside} detected points have grid positions the board file ({file_grid}) does not "
                             "have: the board is bigger than the file says", ev)
    if bigger:
        g = max(set(bigger), key=bigger.count)
        ev["found_grid"] = list(g)
        return BoardMismatch("point_grid", "failed" if len(bigger) >= max(2, len(items) // 2) else "poor",
                             f"the board file says {file_grid} but {len(bigger)} view(s) show a {g[0]}×{g[1]} grid: "
                             "fix rows/cols in the board file (they count inner corners or circles)", ev)
    return None


def find_board_mismatch(items: Sequence[Any], board: Any) -> BoardMismatch | None:
    """What the raw detections ``items`` (as ``calibrate_camera`` takes them) say against the board file.

    Returns None when nothing points at a wrong board file. Weak hints (a file grid no view ever filled) are
    left to :func:`point_grid_hint`, for a calibration that fails for other reasons.
    """
    if getattr(board, "type", "apriltag_grid") == "apriltag_grid":
        return _tag_mismatch(items, board)
    if board.type in ("chessboard", "circles"):
        return _point_mismatch(items, board)
    return None


def point_grid_hint(items: Sequence[Any], board: Any) -> str | None:
    """For a point grid no view ever filled: the largest grid seen, as a possible cause of a bad fit."""
    if getattr(board, "type", "") not in ("chessboard", "circles"):
        return None
    m = _point_mismatch(items, board)
    if m is not None:
        return m.message
    n_r, n_c = pattern_grid_shape(board)
    spans = []
    full = False
    for item in items:
        if isinstance(item, BaseException):
            continue
        try:
            keys = np.unique(np.asarray(_as_points(item, False)[0], dtype=np.int64).reshape(-1))
        except TypeError:
            continue
        keys = keys[(keys >= 0) & (keys < n_r * n_c)]
        if len(keys):
            r, c = np.divmod(keys, n_c)
            spans.append((int(np.ptp(r)) + 1, int(np.ptp(c)) + 1))
            full |= len(keys) >= n_r * n_c
    if not spans or full:
        return None
    g = max(spans, key=lambda s: s[0] * s[1])
    what = "circles" if board.type == "circles" else "inner corners"
    return (f"no view shows the board file's whole {n_r}×{n_c} {what} grid (the largest seen is {g[0]}×{g[1]}): "
            "if the board is smaller than the file says, its points were placed at guessed offsets")
