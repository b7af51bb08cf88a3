"""Point-target boards: chessboards (OpenCV's SB or the X-corner grid grower), circle grids and ChArUco.

Data flow, top to bottom:

1. ``find_chessboard``: OpenCV's ``findChessboardCornersSB`` for a complete board; otherwise (partial
   views, boards with a covered block of squares, low-resolution thermal frames) our own grid grower
   (``grid``): X-corner candidates from the Hessian's saddle response at several scales, each checked by
   the four-arc intensity pattern on a ring around it, then a lattice grown from a seed by predicting each
   neighbour from a local homography, and placed on the board where it fits (the covered block and the
   board edges seen in the image fix the offset of partial views).
2. ``find_circles``: candidate ellipses (``ellipses``: contours + ``fitEllipse``, size limits from the
   image), a lattice grown over them by local homographies and placed on the board (``lattice``;
   ``findCirclesGrid`` is the fallback), dark and bright circles; points are sub-pixel area centroids
   (``rgbt.intrinsics.circle_grid`` unbiases them with the lens model).
3. ``find_charuco``: OpenCV's ``CharucoDetector``, both polarities.
4. Labels (``labels``): a detector's ordering is only defined up to the board's symmetries; we keep the
   front-facing, most upright one, which gives the same labels in the RGB and the thermal image of one pose.
   ChArUco needs none of this.

Keypoint layouts: ``rgbt.board.layout``. Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)).
"""

from rgbt.detect.points.charuco import find_charuco
from rgbt.detect.points.chessboard import find_chessboard
from rgbt.detect.points.circles import find_circles
from rgbt.detect.points.find import detect_pattern, find_pattern
from rgbt.detect.points.labels import consistent_labels
from rgbt.detect.points.result import PatternResult

__all__ = [
    "PatternResult", "consistent_labels", "detect_pattern", "find_charuco", "find_chessboard", "find_circles",
    "find_pattern",
]
