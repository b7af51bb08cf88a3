"""Tag decoding backends: OpenCV's ``ArucoDetector`` (default) and pupil-apriltags (optional extra).

Both return :class:`Raw` corners in the detection image's pixels, OpenCV convention (centre of the
top-left pixel at (0, 0)): pupil-apriltags puts that centre at (0.5, 0.5), and OpenCV's own
``CORNER_REFINE_APRILTAG`` returns corners in that convention too; both are converted here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.tags import MIN_PX_PER_CELL, aruco_dictionary, n_cells
from rgbt.errors import DetectionError
from rgbt.utils import optional_import

__all__ = ["BACKENDS", "Raw", "aruco_params", "decode", "decode_opencv", "decode_pupil", "pupil_detector"]

BACKENDS = ("opencv", "pupil")

@dataclass
class Raw:
    """Decoder output in detection-image pixels (OpenCV convention)."""

    ids: np.ndarray  # (K,)
    corners: np.ndarray  # (K, 4, 2)
    rejected: np.ndarray  # (R, 4, 2) quads that looked like tags but did not decode
    size: tuple[int, int]  # detection image (w, h)


def aruco_params(board: Board, det_size: tuple[int, int], refine: str) -> cv2.aruco.DetectorParameters:
    """Detector parameters for the board's tags in an image of ``det_size`` = (w, h)."""
    p = cv2.aruco.DetectorParameters()
    p.markerBorderBits = int(board.border_bits)
    # The default minimum perimeter (3% of the larger side) hides tags below ~60 px in an 8000 px frame;
    # the limit that matters is how many pixels a cell gets, so set it from the tag's cell count.
    cells = n_cells(board)
    min_side = max(8.0, MIN_PX_PER_CELL * cells)
    p.minMarkerPerimeterRate = float(min(0.03, 4 * min_side / max(det_size)))
    # 8 samples per cell instead of 4 reads more foreshortened tags (Kalibr's grazing TUM-VI views:
    # 24 instead of 21 of 36; the EuRoC frame 36 instead of 35) at no measurable cost.
    p.perspectiveRemovePixelPerCell = 8
    # APRILTAG refinement is slow but accurate; otherwise the corners are refined here at full resolution,
    # starting from CONTOUR's line fits (measured on blurred thermal tags: RMS 0.49 px, max 1.5 px,
    # against 0.77 / 2.3 px for the plain polygon corners).
    p.cornerRefinementMethod = {"apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
                                "none": cv2.aruco.CORNER_REFINE_NONE}.get(refine, cv2.aruco.CORNER_REFINE_CONTOUR)
    return p


def decode_opencv(img_u8: np.ndarray, board: Board, refine: str) -> Raw:
    """OpenCV's ``ArucoDetector`` on a uint8 (H, W) image."""
    h, w = img_u8.shape
    det = cv2.aruco.ArucoDetector(aruco_dictionary(board.family), aruco_params(board, (w, h), refine))
    corners, ids, rejected = det.detectMarkers(img_u8)
    ids = np.zeros(0, np.int64) if ids is None else ids.reshape(-1).astype(np.int64)
    c = np.asarray(corners, dtype=np.float64).reshape(len(ids), 4, 2) if len(ids) else np.zeros((0, 4, 2))
    if refine == "apriltag" and len(ids):
        c = c - 0.5  # OpenCV's AprilTag refinement reports corners in the AprilTag (+0.5) convention
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2) if len(rejected) else np.zeros((0, 4, 2))
    return Raw(ids, c, rej, (w, h))


@functools.lru_cache(maxsize=4)
def pupil_detector(family: str, decimate: float) -> Any:
    """A pupil-apriltags detector for one family (cached; raises ``MissingDependencyError`` without the extra)."""
    pupil_apriltags = optional_import("pupil_apriltags", "backend='pupil' decodes tags",
                                      hint=", or use backend='opencv'")

    class _Detector(pupil_apriltags.Detector):
        """pupil-apriltags 1.0.4 frees the tag families before the detector, whose destructor then reads
        them: a segfault when the detector is freed (at exit, after large images; pupil-labs/apriltags#46).
        Free them in the C library's own order instead."""

        def __del__(self) -> None:
            ptr = getattr(self, "tag_detector_ptr", None)
            libc = getattr(self, "libc", None)
            fams = getattr(self, "tag_families", None)
            if ptr is None or libc is None or fams is None:
                return
            self.tag_detector_ptr = None
            libc.apriltag_detector_destroy.restype = None
            libc.apriltag_detector_destroy(ptr)
            for fam, tf in fams.items():
                destroy = getattr(libc, f"{fam}_destroy", None)
                if destroy is not None:
                    destroy.restype = None
                    destroy(tf)

    return _Detector(families=family, nthreads=1, quad_decimate=decimate, quad_sigma=0.0,
                     refine_edges=1, decode_sharpening=0.25)


# pupil-apriltags lists a tag's corners counter-clockwise in its own y-up frame starting at (-1, -1);
# seen in the image (y down) of an upright tag that is TR, TL, BL, BR (measured on rendered tags at
# several rotations, see tests). This reorders them to TL, TR, BR, BL.
_PUPIL_ORDER = [1, 0, 3, 2]


def decode_pupil(img_u8: np.ndarray, board: Board, refine: str) -> Raw:
    """pupil-apriltags on a uint8 (H, W) image (1-cell borders only; its corners converted to ours)."""
    h, w = img_u8.shape
    if board.border_bits != 1:
        raise DetectionError(
            f"pupil-apriltags cannot decode tags with a {board.border_bits}-bit border (Kalibr AprilGrid); "
            "use backend='opencv'"
        )
    det = pupil_detector(board.family, 1.0)
    res = det.detect(np.ascontiguousarray(img_u8))
    ids = np.array([r.tag_id for r in res], dtype=np.int64)
    c = np.array([np.asarray(r.corners, float)[_PUPIL_ORDER] for r in res]).reshape(-1, 4, 2)
    c = c - 0.5  # AprilTag's pixel centres are at +0.5
    return Raw(ids, c, np.zeros((0, 4, 2)), (w, h))


def decode(img_u8: np.ndarray, board: Board, backend: str, refine: str) -> Raw:
    """Decode the board's tags in a uint8 (H, W) image with ``backend`` (see :data:`BACKENDS`)."""
    if backend == "opencv":
        return decode_opencv(img_u8, board, refine)
    if backend == "pupil":
        return decode_pupil(img_u8, board, refine)
    raise DetectionError(f"unknown detection backend {backend!r}; expected one of {', '.join(BACKENDS)}")
