"""Tag detection in RGB and thermal images: preprocessing, decoding, sub-pixel corners, plain-words reasons.

Data flow, one module each (the dispatcher :func:`detect` lives in ``detector``):

1. **Preprocess** (``preprocess``: :func:`to_gray`, :func:`normalize_to_uint8`, :func:`flatten_background`,
   :func:`preprocess_thermal`): grey, percentile stretch of 8/16-bit or float counts, optional background
   flattening (image minus a wide blur, for unevenly heated boards) and inversion (thermal boards show
   tags bright on a dark plate).
2. **Decode** (``backends``, driven by ``detector``) at a detection scale chosen from the image: reduced
   for very large RGB frames (the decoder's size thresholds are set for that scale), enlarged for tiny
   thermal sensors, and retried finer when tags that should be in view are missing. OpenCV's
   ``ArucoDetector`` (default) or pupil-apriltags. Thermal images are decoded in both polarities, with and
   without flattening; the better polarity is kept.
3. **Refine** every corner at *full resolution* (``refine``: :func:`refine_corners`; ``edges``,
   ``template``), from the decoder's corners: ``"edges"`` samples intensity profiles across the tag's outer
   border where the black region is at least two cells deep, takes the centroid of the derivative
   (unbiased under symmetric blur and a linear background), fits a line per side and intersects
   neighbouring sides; ``"template"`` fits a blurred model of the whole tag (its known code) with side
   bows for lens distortion, which stays accurate on small, blurred thermal tags. ``"auto"`` uses edges,
   and the template where cells are small against the blur. Measured on the synthetic rig (RGB 2400×1800,
   thermal 640×512): decoder corners 0.72 / 0.76 px RMS, cornerSubPix 0.25 / 0.44, OpenCV's AprilTag
   refinement 0.14 / 0.23, edges 0.07 / 0.29, template 0.06 / 0.08, auto 0.07 / 0.08.
4. **Recover** (``recovery``) board tags the decoder missed, where their decoded neighbours say they must
   be: predicted by a homography of the nearest found neighbours, re-placed by matching the tag's known
   pattern in a locally rectified patch (strong fisheye distortion puts predictions a cell or more off),
   fitted with the template until it settles, and kept only if its code then reads right (<= 3 wrong bits
   of 36, or up to 15% while no other code in any rotation is as near: these positions are predicted, so a
   read may be harder than the decoder's own limit). Tags found feed the next round's predictions; the
   best reads go first. Measured on Kalibr's grazing TUM-VI views: right 32 -> 36 of 36, top 32 -> 36.
5. **Explain** (``explain``): every :class:`Detections` (``result``) carries ``reason`` (why nothing /
   little was found, in plain words) and ``info`` (scale, polarity, preprocessing, counts per variant,
   estimated blur, timing).
6. **Bound** (``geometry``, and the caps next to the code they bound): every buffer sized from corner
   coordinates has a hard cap (template-fit windows and batches, edge profiles, model grids and blur,
   rectified patches, enlargement before decoding), and degenerate hypotheses (non-finite or absurdly
   large corners, self-intersecting quads, slivers: ``geometry.sane_quads``) are dropped before anything
   is sized from them (``info["degenerate_dropped"]``; :func:`refine_corners` returns them unrefined in
   ``info["degenerate"]``).

Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)) in the full-resolution input.
pupil-apriltags puts that centre at (0.5, 0.5), and OpenCV's own ``CORNER_REFINE_APRILTAG`` returns
corners in that convention too; both are converted in ``backends``.

Also here: ``duplicates`` (a tag decoded twice, a second board in view), ``tags`` (the board's codes),
``points`` (chessboards, circle grids, ChArUco), ``files`` (reading and detecting files and folders) and
``debug`` (pictures of what the decoder saw).
"""

from rgbt.detect.backends import BACKENDS
from rgbt.detect.debug import draw_detections
from rgbt.detect.detector import detect
from rgbt.detect.files import detect_file, detect_files, image_paths, read_for_detection
from rgbt.detect.points import detect_pattern
from rgbt.detect.preprocess import flatten_background, normalize_to_uint8, preprocess_thermal, to_gray
from rgbt.detect.refine import REFINE_METHODS, refine_corners
from rgbt.detect.result import Detections

__all__ = [
    "BACKENDS",
    "REFINE_METHODS",
    "Detections",
    "detect",
    "detect_file",
    "detect_files",
    "detect_pattern",
    "draw_detections",
    "flatten_background",
    "image_paths",
    "normalize_to_uint8",
    "preprocess_thermal",
    "read_for_detection",
    "refine_corners",
    "to_gray",
]
