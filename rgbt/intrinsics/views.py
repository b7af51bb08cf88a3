"""Step 1: the views. Each input (a ``Detections``, an unreadable image reported by ``detect_files``, or a
plain ``(keys, uv[, path])`` tuple / dict) becomes a view of keypoints matched to board points; views with
too few points or with all tags on one line are skipped with a reason.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.errors import IntrinsicsError
from rgbt.intrinsics.result import RejectedCorner, ViewReport

__all__: list[str] = []


@dataclass
class _View:
    index: int
    path: str | None
    keys: np.ndarray  # (M,)
    uv: np.ndarray  # (M, 2)
    obj: np.ndarray  # (M, 3)


def _as_points(item: Any, include_centres: bool) -> tuple[np.ndarray, np.ndarray, str | None, Any, str]:
    """(keys, uv, path, image_size or None, detector's reason) from one input item."""
    if hasattr(item, "keypoints"):
        keys, uv = item.keypoints(include_centres=include_centres)
        path = getattr(item, "path", None)
        return (np.asarray(keys), np.asarray(uv, dtype=np.float64), None if path is None else str(path),
                getattr(item, "image_size", None), str(getattr(item, "reason", "") or ""))
    if isinstance(item, dict):
        return (np.asarray(item["keys"]), np.asarray(item["uv"], dtype=np.float64), item.get("path"),
                item.get("image_size"), "")
    if isinstance(item, (tuple, list)) and len(item) in (2, 3):
        path = item[2] if len(item) == 3 else None
        return (np.asarray(item[0]), np.asarray(item[1], dtype=np.float64),
                None if path is None else str(path), None, "")
    raise TypeError(
        f"cannot read keypoints from {type(item).__name__}: expected a Detections, an ImageReadError, "
        "a (keys, uv[, path]) tuple or a dict with 'keys' and 'uv'")


class _UnreadableImage(OSError):
    """An image ``detect_files`` could not read, carried through as a skipped view."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.filename = path

    def __str__(self) -> str:
        return str(self.args[0])


def _error_path(err: BaseException) -> str | None:
    """The file an image error is about: its ``filename``, or the ``PATH: ...`` prefix of its message."""
    name = getattr(err, "filename", None)
    if name:
        return str(name)
    head = str(err).split(": ", 1)[0]
    return head if head != str(err) and Path(head).suffix else None


def _known_keys(board: Any, keys: np.ndarray, valid_ids: set[int] | None) -> np.ndarray:
    """Mask of keys that are points of ``board`` (a detector may report ids of another board)."""
    if valid_ids is not None:
        return np.isin(keys // 5, list(valid_ids))
    try:
        board.keypoint_positions(keys)
        return np.ones(len(keys), dtype=bool)
    except (ValueError, KeyError, IndexError):
        ok = np.zeros(len(keys), dtype=bool)
        for j, k in enumerate(keys):
            try:
                board.keypoint_positions(np.array([k]))
                ok[j] = True
            except (ValueError, KeyError, IndexError):
                pass
        return ok


def _line_check_points(board: Any, keys: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, str]:
    """Points whose spread decides 'all on one line': tag centres for tag boards, else the points."""
    if getattr(board, "type", "") == "apriltag_grid":
        ids = np.unique(keys // 5)
        return board.keypoint_positions(ids * 5 + 4)[:, :2], f"all {len(ids)} tags"
    return obj[:, :2], "all points"


def _is_collinear(xy: np.ndarray, rel_tol: float) -> bool:
    if len(xy) < 3:
        return True
    s = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    return bool(s[0] <= 0 or s[1] / s[0] < rel_tol)


def _gather_views(
    items: Sequence[Any], board: Any, include_centres: bool, min_points: int, image_size: tuple[int, int] | None,
) -> tuple[list[_View], list[ViewReport], list[RejectedCorner], tuple[int, int] | None]:
    views: list[_View] = []
    reports: list[ViewReport] = []
    dropped: list[RejectedCorner] = []
    sizes: dict[tuple[int, int], list[str]] = {}
    valid_ids = set(int(i) for i in board.tag_ids) if getattr(board, "type", "") == "apriltag_grid" else None
    for i, item in enumerate(items):
        if isinstance(item, BaseException):
            where = _error_path(item)
            msg = str(item)
            if where and msg.startswith(f"{where}: "):  # the row names the file already: once per line
                msg = msg[len(where) + 2:]
            reports.append(ViewReport(i, where, 0, "skipped", f"unreadable: {msg}"))
            continue
        keys, uv, path, size, det_reason = _as_points(item, include_centres)
        label = Path(path).name if path else f"view {i}"
        if size is not None:
            sizes.setdefault((int(size[0]), int(size[1])), []).append(label)
        keys = keys.astype(np.int64).reshape(-1)
        uv = uv.reshape(-1, 2)
        if len(keys) != len(uv):
            raise IntrinsicsError(f"{label}: {len(keys)} keys but {len(uv)} image points")
        ok = np.all(np.isfinite(uv), axis=1) & _known_keys(board, keys, valid_ids)
        keys, uv = keys[ok], uv[ok]
        # A key seen twice (a reflection, a mis-decoded tag) has no single 3D point: drop both copies.
        uniq, counts = np.unique(keys, return_counts=True)
        dup = uniq[counts > 1]
        if len(dup):
            for k in dup:
                dropped.append(RejectedCorner(i, path, int(k), None, "keypoint detected more than once in this view"))
            keep = ~np.isin(keys, dup)
            keys, uv = keys[keep], uv[keep]
        if len(keys) == 0:
            why = "no tags found" + (f" ({det_reason})" if det_reason else "")
            reports.append(ViewReport(i, path, 0, "skipped", why))
            continue
        if len(keys) < min_points:
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      f"only {len(keys)} points (need at least {min_points})"))
            continue
        obj = board.keypoint_positions(keys)
        line_xy, what = _line_check_points(board, keys, obj)
        if _is_collinear(line_xy, 1e-3):
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      f"{what} lie on one line of the board (the view fixes no plane)"))
            continue
        if _is_collinear(uv, 0.02):
            reports.append(ViewReport(i, path, len(keys), "skipped",
                                      "points lie on one line in the image (board seen edge-on)"))
            continue
        views.append(_View(i, path, keys, uv, obj))
        reports.append(ViewReport(i, path, len(keys), "used"))
    if len(sizes) > 1:
        parts = []
        for (w, h), names in sorted(sizes.items(), key=lambda kv: -len(kv[1])):
            shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
            parts.append(f"{w}x{h}: {shown}")
        raise IntrinsicsError("images of different sizes cannot be calibrated as one camera: " + "; ".join(parts))
    found = next(iter(sizes)) if sizes else None
    if image_size is not None:
        image_size = (int(image_size[0]), int(image_size[1]))
        if found is not None and found != image_size:
            raise IntrinsicsError(f"image_size {image_size[0]}x{image_size[1]} was given but the detections "
                                  f"come from {found[0]}x{found[1]} images ({', '.join(sizes[found][:3])})")
        found = image_size
    return views, reports, dropped, found



def _default_name(items: list[Any]) -> str:
    paths = [str((_error_path(d) if isinstance(d, BaseException) else getattr(d, "path", None)) or "")
             for d in items]
    paths = [p for p in paths if p]
    cams = {getattr(d, "camera", None) for d in items} - {None, "auto"}
    cam = f"{next(iter(cams))} camera" if len(cams) == 1 else "camera"
    if paths:
        try:
            folder = os.path.commonpath([str(Path(p).parent) for p in paths])
        except ValueError:
            folder = ""
        if folder:
            return f"{cam} ({folder})"
    return cam
