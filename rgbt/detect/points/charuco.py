"""ChArUco boards: OpenCV's ``CharucoDetector``, both polarities; the markers fix the labels."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.board.layout import charuco_board
from rgbt.detect.explain import image_quality, quality_words
from rgbt.detect.points.result import PatternResult, as_u8, empty_result, pattern_result
from rgbt.errors import DetectionError

__all__ = ["find_charuco"]

def find_charuco(gray: np.ndarray, board: Board, *, polarity: str = "auto") -> PatternResult:
    """ChArUco corners (OpenCV's ``CharucoDetector``) in an 8-bit grey image, both polarities.

    Keys are OpenCV's ChArUco corner ids; the markers fix the board's orientation, so no symmetry
    rule is needed. ``info["markers"]`` counts the markers read.
    """
    gray = as_u8(gray)
    h, w = gray.shape
    cb = charuco_board(board)
    params = cv2.aruco.DetectorParameters()
    params.minMarkerPerimeterRate = 0.01 if max(h, w) > 1200 else 0.02
    cparams = cv2.aruco.CharucoParameters()
    cparams.minMarkers = 1
    det = cv2.aruco.CharucoDetector(cb, cparams, params)
    info: dict[str, Any] = {"pattern": f"charuco {board.cols}x{board.rows} {board.dictionary}"}
    pols = {"auto": ("dark", "bright"), "dark": ("dark",), "bright": ("bright",)}.get(polarity)
    if pols is None:
        raise DetectionError(f"polarity must be 'auto', 'dark' or 'bright', got {polarity!r}")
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
            q = quality_words(image_quality(gray))
            why += f" ({q})" if q else " (wrong dictionary in the board file, or markers too small)"
        else:
            why = f"{mk} markers read but only {n} ChArUco corners interpolated (need 4): board mostly hidden"
        return empty_result((w, h), why, info)
    info.update(method="CharucoDetector", polarity=pol)
    # No extra saddle refinement here: the markers' edges sit a few pixels from each corner and
    # would pull a wide window (measured: worse than OpenCV's own ChArUco refinement).
    return pattern_result(ch_ids.reshape(-1), ch_c.reshape(-1, 2), (w, h), "", info)
