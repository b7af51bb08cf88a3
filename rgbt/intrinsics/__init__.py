"""One camera's calibration from many views of a board: models, outlier views, uncertainty, coverage.

Data flow, top to bottom:

1. ``views``: each input (a ``Detections``, an unreadable image reported by ``detect_files``,
   or a plain ``(keys, uv[, path])`` tuple) becomes a view of keypoints matched to board points; views
   with too few points or with all tags on one line are skipped with a reason.
2. ``fit``: OpenCV's own planar initialisation is poor under strong distortion, so the focal length
   is first estimated from homographies, several focal guesses are refined with a 2-parameter model
   (f, k1), and the best one seeds the full model (``cv2.calibrateCameraExtended`` for pinhole models,
   ``cv2.fisheye.calibrate`` for Kannala-Brandt; a view the fisheye solver refuses is dropped with the
   solver's reason).
3. ``rejection``: the worst view far above the median (median + k·MAD, with a floor) is dropped, then
   single corners with large residuals, refitting after each step.
4. ``uncertainty`` (OpenCV's for pinhole; for fisheye the same Gauss-Newton estimate from the
   ``cv2.fisheye.projectPoints`` Jacobian), ``coverage`` of an image grid and of the frame's four corners,
   and warnings in plain words (``report``).
5. ``verdict``: a quality verdict from evidence (``good`` / ``poor`` / ``failed``, the most likely cause first):
   RMS, sigmas, focal length and principal point against the image, pose spread (``evidence``), coverage,
   k-fold cross-validation over views, and what the detections say against the board file (``mismatch``).
   ``quality`` holds the ``Verdict`` record and ``check_calibration_quality``, which refuses a file marked
   failed. The verdict only adds: no number of the calibration changes.

``api.calibrate_camera`` runs the steps; ``result`` holds what it returns (and ``format_report``, ``format_brief``);
``files`` reads and writes one-camera JSON files. Pixels follow OpenCV's convention (centre of the
top-left pixel = (0, 0)).
"""

from rgbt.errors import CalibrationQualityError, IntrinsicsError, TooFewViewsError
from rgbt.intrinsics.api import calibrate_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid, unbiased_detections
from rgbt.intrinsics.coverage import image_coverage
from rgbt.intrinsics.files import load_camera, save_camera
from rgbt.intrinsics.fit import MODELS
from rgbt.intrinsics.quality import Verdict, check_calibration_quality
from rgbt.intrinsics.result import (
    CameraCalibrationResult,
    Coverage,
    RejectedCorner,
    ViewReport,
    format_brief,
    format_report,
)
from rgbt.intrinsics.uncertainty import parameter_std_from_jacobian

__all__ = [
    "MODELS",
    "IntrinsicsError",
    "TooFewViewsError",
    "CalibrationQualityError",
    "Verdict",
    "check_calibration_quality",
    "ViewReport",
    "RejectedCorner",
    "Coverage",
    "CameraCalibrationResult",
    "calibrate_camera",
    "calibrate_circle_grid",
    "unbiased_detections",
    "image_coverage",
    "parameter_std_from_jacobian",
    "format_report",
    "format_brief",
    "load_camera",
    "save_camera",
]
