"""Rig calibration: match the two cameras' keypoints, solve the rig pose, fit the paper's homography and
the depth-aware one, and measure both on pairs the fit never saw.

The stages, in the order data flows through them (one module each):

1. **Pairing** (``rgbt.pairing``, re-exported here): which RGB file goes with which thermal file.
2. **Correspondences** (:mod:`rgbt.rig.correspondences`): both cameras' detections undistorted with
   their own models and intersected by keypoint key (the paper's S_RGB ∩ S_Th, eq. 4).
3. **The paper's homography** (:mod:`rgbt.rig.paper`): section 4.2, eqs 7–18, as written.
4. **Board poses and rig extrinsics** (:mod:`rgbt.rig.poses`, :mod:`rgbt.rig.extrinsics`):
   ``X_thermal = R X_rgb + t`` from board poses seen by both cameras, outlier pairs rejected robustly,
   then ``cv2.stereoCalibrate`` (intrinsics fixed) or a joint refinement, whichever predicts held-out
   pairs better. The default homography is ``H(d) = K_t (R + t nᵀ/d) K_rgb⁻¹``.
5. **Evaluation** (:mod:`rgbt.rig.evaluation`): detected RGB pixel → undistort → H → distort → compare
   with the detected thermal pixel, in thermal pixels, x and y apart.
6. :func:`calibrate_rig` (:mod:`rgbt.rig.calibrate`) runs 3–5 on a held-out split and returns a
   ``RigCalibration``; :mod:`rgbt.rig.sweep` is the paper's resize sweep, :mod:`rgbt.rig.summary` the
   printed table.

All pixel coordinates follow OpenCV's convention (centre of the top-left pixel at (0, 0)); homographies
map undistorted full-resolution RGB pixels to undistorted thermal pixels (DESIGN.md).
"""

from rgbt.calibration import homography_from_extrinsics  # noqa: F401 - importable from rgbt.rig, as before
from rgbt.pairing import ImagePair, PairingError, PairingResult, pair_images
from rgbt.pairing import read_pair_manifest as read_manifest
from rgbt.rig.calibrate import RigResult, calibrate_rig
from rgbt.rig.correspondences import PairPoints, match_keypoints, pair_points
from rgbt.rig.evaluation import (
    camera_evidence,
    coverage,
    error_stats,
    evaluate_homography,
    holdout_split,
    registration_errors,
    view_rms,
)
from rgbt.rig.extrinsics import ExtrinsicsResult, solve_extrinsics
from rgbt.rig.paper import PaperHomography, dlt_rows, hartley_normalization, homography_paper
from rgbt.rig.poses import board_pose
from rgbt.rig.summary import format_summary
from rgbt.rig.sweep import PAPER_SWEEP_SCALES, format_sweep, resize_sweep

__all__ = [
    "PAPER_SWEEP_SCALES",
    "PairingError",
    "ImagePair",
    "PairingResult",
    "pair_images",
    "read_manifest",
    "PairPoints",
    "match_keypoints",
    "pair_points",
    "hartley_normalization",
    "dlt_rows",
    "PaperHomography",
    "homography_paper",
    "board_pose",
    "ExtrinsicsResult",
    "solve_extrinsics",
    "registration_errors",
    "error_stats",
    "evaluate_homography",
    "holdout_split",
    "view_rms",
    "coverage",
    "RigResult",
    "camera_evidence",
    "calibrate_rig",
    "resize_sweep",
    "format_sweep",
    "format_summary",
]
