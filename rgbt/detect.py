"""Tag detection in RGB and thermal images: preprocessing, decoding, sub-pixel corners, plain-words reasons.

Data flow, top to bottom in this module:

1. **Preprocess** (:func:`to_gray`, :func:`normalize_to_uint8`, :func:`flatten_background`,
   :func:`preprocess_thermal`): grey, percentile stretch of 8/16-bit or float counts, optional background
   flattening (image minus a wide blur, for unevenly heated boards) and inversion (thermal boards show
   tags bright on a dark plate).
2. **Decode** at a detection scale chosen from the image: reduced for very large RGB frames (the decoder's
   size thresholds are set for that scale), enlarged for tiny thermal sensors, and retried finer when tags
   that should be in view are missing. OpenCV's ``ArucoDetector`` (default) or pupil-apriltags. Thermal
   images are decoded in both polarities, with and without flattening; the better polarity is kept.
3. **Refine** every corner at *full resolution* (:func:`refine_corners`), from the decoder's corners:
   ``"edges"`` samples intensity profiles across the tag's outer border where the black region is at
   least two cells deep, takes the centroid of the derivative (unbiased under symmetric blur and a linear
   background), fits a line per side and intersects neighbouring sides; ``"template"`` fits a blurred
   model of the whole tag (its known code) with side bows for lens distortion, which stays accurate on
   small, blurred thermal tags. ``"auto"`` uses edges, and the template where cells are small against
   the blur. Measured on the synthetic rig (RGB 2400×1800, thermal 640×512): decoder corners 0.72 / 0.76 px
   RMS, cornerSubPix 0.25 / 0.44, OpenCV's AprilTag refinement 0.14 / 0.23, edges 0.07 / 0.29,
   template 0.06 / 0.08, auto 0.07 / 0.08.
4. **Recover** board tags the decoder missed, where their decoded neighbours say they must be: predicted by
   a homography of the nearest found neighbours, re-placed by matching the tag's known pattern in a
   locally rectified patch (strong fisheye distortion puts predictions a cell or more off), fitted with
   the template until it settles, and kept only if its code then reads right (<= 3 wrong bits of 36, or
   up to 15% while no other code in any rotation is as near: these positions are predicted, so a read may
   be harder than the decoder's own limit). Tags found feed the next round's predictions; the best reads
   go first. Measured on Kalibr's grazing TUM-VI views: right 32 -> 36 of 36, top 32 -> 36 of 36.
5. **Explain**: every :class:`Detections` carries ``reason`` (why nothing / little was found, in plain
   words) and ``info`` (scale, polarity, preprocessing, counts per variant, estimated blur, timing).
6. **Bound**: every buffer sized from corner coordinates has a hard cap (template-fit windows and
   batches, edge profiles, model grids and blur, rectified patches, enlargement before decoding), and
   degenerate hypotheses (non-finite or absurdly large corners, self-intersecting quads, slivers:
   :func:`_sane_quads`) are dropped before anything is sized from them (``info["degenerate_dropped"]``;
   :func:`refine_corners` returns them unrefined in ``info["degenerate"]``).

Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)) in the full-resolution input.
pupil-apriltags puts that centre at (0.5, 0.5), and OpenCV's own ``CORNER_REFINE_APRILTAG`` returns
corners in that convention too; both are converted here.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.board import APRILTAG_DICTIONARIES, Board
from rgbt.calibration import jsonable
from rgbt.io import IMAGE_SUFFIXES, ImageReadError, read_image

__all__ = [
    "Detections",
    "detect",
    "detect_file",
    "detect_files",
    "draw_detections",
    "flatten_background",
    "image_paths",
    "normalize_to_uint8",
    "preprocess_thermal",
    "refine_corners",
    "to_gray",
    "BACKENDS",
    "REFINE_METHODS",
]

BACKENDS = ("opencv", "pupil")
REFINE_METHODS = ("auto", "edges", "template", "subpix", "apriltag", "none")

# Below this many pixels per tag cell the decoders rarely read a code.
_MIN_PX_PER_CELL = 2.0

# Hard bounds on every buffer whose size follows from corner coordinates. A tag hypothesis is only
# worked on when _sane_quads() accepts it; past that, these caps hold whatever its corners say.
_MIN_TAG_SIDE_PX = 2.0  # a shorter side cannot carry a code
_MAX_TAG_WINDOW_PX = 160_000  # template-fit window of one tag (~400 px across; larger tags: edges alone)
_MAX_TEMPLATE_BATCH_PX = 2_000_000  # pixels one template fit works on at once (measured ~0.4 GB resident)
_MAX_PROFILE_HALF_PX = 24.0  # half-length of one edge-refinement intensity profile
_MAX_BLUR_PX = 20.0  # blur sigma used to size profiles and model grids
_MAX_DETECT_UPSCALE = 4  # enlargement of a small image before decoding
_PATCH_PPC = 8  # locally rectified patch for predicted tags: pixels per tag cell ...
_PATCH_MARGIN = 5  # ... and cells of search margin around the tag: (n + 10) * 8 px square, fixed


def _sane_quads(quads: np.ndarray, size: tuple[int, int], shape: bool = True) -> np.ndarray:
    """(N,) True where a quad can be a tag seen in an image of ``size`` = (w, h).

    A sane quad has finite corners within the image (a quarter-image margin) and no side longer than the
    image diagonal; with ``shape`` also every side at least ``_MIN_TAG_SIDE_PX``, convex (not
    self-intersecting) and not a sliver (area at least 2% of its longest side squared). Anything else is a
    degenerate hypothesis: it is dropped (decoder output, predictions) or left unrefined
    (``refine_corners`` input), never used to size a buffer.
    """
    q = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    if len(q) == 0:
        return np.zeros(0, bool)
    w, h = float(size[0]), float(size[1])
    finite = np.isfinite(q).all(axis=(1, 2))
    q = np.where(np.isfinite(q), q, 0.0)
    mx, my = 0.25 * w + 2.0, 0.25 * h + 2.0
    inside = ((q[..., 0] >= -mx) & (q[..., 0] <= w - 1 + mx) & (q[..., 1] >= -my) & (q[..., 1] <= h - 1 + my)).all(1)
    e = np.roll(q, -1, axis=1) - q
    L = np.linalg.norm(e, axis=2)
    ok = finite & inside & (L.max(axis=1) <= math.hypot(w, h))
    if not shape:
        return ok
    e2 = np.roll(e, -1, axis=1)
    cross = e[..., 0] * e2[..., 1] - e[..., 1] * e2[..., 0]
    convex = (cross > 0).all(axis=1) | (cross < 0).all(axis=1)
    area = 0.5 * np.abs((q[:, :, 0] * np.roll(q[:, :, 1], -1, axis=1) - np.roll(q[:, :, 0], -1, axis=1) * q[:, :, 1])
                        .sum(axis=1))
    return ok & (L.min(axis=1) >= _MIN_TAG_SIDE_PX) & convex & (area >= 0.02 * L.max(axis=1) ** 2)


# =============================================================================================== result
@dataclass
class Detections:
    """What was found in one image.

    Attributes:
        ids: (N,) tag ids (for point targets: corner or circle indices), ascending.
        corners: (N, 4, 2) float64 corners TL, TR, BR, BL of each tag in its own orientation; (N, 0, 2)
            for point targets (chessboard corners, circle centres).
        centres: (N, 2) tag centres (the tag model's centre where the template fit ran, which follows lens
            distortion; otherwise the intersection of the diagonals) or, for point targets, the points.
        image_size: (width, height) of the full-resolution input.
        path: file the image came from, if any.
        camera: ``"rgb"`` or ``"thermal"``: which preprocessing was used.
        reason: plain-words explanation when nothing or little was found; ``""`` when fine.
        info: scale used, polarity, preprocessing, counts per variant, estimated blur, timing.
    """

    ids: np.ndarray
    corners: np.ndarray
    centres: np.ndarray
    image_size: tuple[int, int]
    path: str | None = None
    camera: str = "rgb"
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        n = len(self.ids)
        c = np.asarray(self.corners, dtype=np.float64)
        self.corners = c.reshape(n, -1, 2) if c.size else np.zeros((n, c.shape[1] if c.ndim == 3 else 4, 2))
        self.centres = np.asarray(self.centres, dtype=np.float64).reshape(n, 2)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if self.path is not None:
            self.path = str(self.path)

    @classmethod
    def empty(cls, image_size: tuple[int, int], *, points: bool = False, **kw: Any) -> Detections:
        """No detections (``points=True``: the point-target layout, corners (0, 0, 2))."""
        return cls(np.zeros(0, np.int64), np.zeros((0, 0 if points else 4, 2)), np.zeros((0, 2)), image_size, **kw)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def is_points(self) -> bool:
        """True for point targets (chessboard / circles / charuco), whose ``corners`` are empty."""
        return self.corners.shape[1] == 0

    def keypoints(self, include_centres: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Flatten to keypoint keys and pixels: ``(keys (M,), uv (M, 2))``.

        AprilTag grids: key = 5 * id + k, k = 0..3 the corners TL, TR, BR, BL and k = 4 the centre.
        Point targets: key = id, uv = the point. Order: by detection (ids ascending for :func:`detect`).
        """
        if self.is_points:
            return self.ids.copy(), self.centres.copy()
        k = np.arange(5 if include_centres else 4)
        keys = (5 * self.ids[:, None] + k[None, :]).reshape(-1)
        pts = np.concatenate([self.corners, self.centres[:, None, :]], axis=1) if include_centres else self.corners
        return keys, pts.reshape(-1, 2).copy()

    def select(self, keep: np.ndarray) -> Detections:
        """A copy with only the detections where the boolean mask ``keep`` (N,) is true."""
        keep = np.asarray(keep, dtype=bool)
        return replace(self, ids=self.ids[keep], corners=self.corners[keep], centres=self.centres[keep],
                       info=dict(self.info))

    def summary(self, full_path: bool = False) -> str:
        """One line: what was found, and why not when nothing / little was."""
        name = (self.path if full_path else Path(self.path).name) if self.path else "image"
        what = "points" if self.is_points else "tags"
        bits = []
        if "polarity" in self.info:
            bits.append(f"{self.info['polarity']} polarity")
        if self.info.get("scale", 1.0) != 1.0:
            bits.append(f"detected at scale {self.info['scale']:.3g}")
        extra = f" ({', '.join(bits)})" if bits and len(self) else ""
        line = f"{name}: {len(self)} {what}{extra}"
        return f"{line}: {self.reason}" if self.reason else line

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict: path, ids, corners (per feature: 4 tag corners, or the one point for
        point targets), centres, image_size, camera, reason, info."""
        corners = self.centres[:, None, :] if self.is_points else self.corners
        return {
            "path": self.path,
            "ids": self.ids.tolist(),
            "corners": np.round(corners, 4).tolist(),
            "centres": np.round(self.centres, 4).tolist(),
            "image_size": list(self.image_size),
            "camera": self.camera,
            "reason": self.reason,
            "info": jsonable(self.info),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Detections:
        """Inverse of :meth:`to_json` (point targets come back with corners (N, 0, 2))."""
        ids = np.asarray(d["ids"], dtype=np.int64)
        corners = np.asarray(d["corners"], dtype=np.float64).reshape(len(ids), -1, 2)
        centres = d.get("centres")
        if corners.shape[1] == 1:  # point target: each feature's one point
            centres = corners[:, 0] if centres is None else centres
            corners = np.zeros((len(ids), 0, 2))
        elif centres is None:
            centres = _centres(corners)
        return cls(ids, corners, np.asarray(centres, float).reshape(-1, 2), tuple(d["image_size"]),
                   path=d.get("path"), camera=d.get("camera", "rgb"), reason=d.get("reason", ""),
                   info=dict(d.get("info", {})))


def _centres(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals TL-BR and TR-BL, (N, 2)."""
    if corners.shape[1] != 4:
        return np.zeros((len(corners), 2))
    p0, p1, p2, p3 = (corners[:, k] for k in range(4))
    d1, d2 = p2 - p0, p3 - p1
    den = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    r = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (r[:, 0] * d2[:, 1] - r[:, 1] * d2[:, 0]) / den
    out = p0 + s[:, None] * d1
    bad = ~np.isfinite(out).all(axis=1)
    out[bad] = corners[bad].mean(axis=1)
    return out


# ======================================================================================== preprocessing
def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) view of an image: grey input is returned as is, RGB (H, W, 3) as luminance in its own dtype."""
    img = np.asarray(image)
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        rgb = img[..., :3]
        if rgb.dtype in (np.uint8, np.uint16, np.float32):
            return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        return (rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])).astype(np.float32)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")


def _percentiles(img: np.ndarray, pcts: Sequence[float], mask: np.ndarray | None = None) -> np.ndarray:
    """Percentiles of an image on a sub-sampled grid (a million samples at most), ignoring NaNs."""
    step = max(1, int(math.sqrt(img.size / 1.0e6)))
    sub = img[::step, ::step]
    if mask is not None:
        sub = sub[mask[::step, ::step]]
    sub = np.asarray(sub, dtype=np.float64).reshape(-1)
    sub = sub[np.isfinite(sub)]
    if sub.size == 0:
        return np.zeros(len(pcts))
    return np.percentile(sub, pcts)


def normalize_to_uint8(img: np.ndarray, low_pct: float = 0.5, high_pct: float = 99.5, *,
                       mask: np.ndarray | None = None, invert: bool = False) -> np.ndarray:
    """Percentile stretch to uint8: ``low_pct`` → 0, ``high_pct`` → 255 (clipped); works for any dtype.

    Args:
        img: (H, W) uint8, uint16 or float image (NaNs are mapped to the low end).
        low_pct, high_pct: percentiles mapped to 0 and 255.
        mask: optional (H, W) bool; percentiles are taken over these pixels only.
        invert: map ``low_pct`` → 255 instead (for thermal boards whose tags read bright).

    Example:
        >>> normalize_to_uint8(np.array([[1000, 1100], [1200, 1300]], np.uint16), 0, 100).tolist()
        [[0, 85], [170, 255]]
    """
    img = to_gray(img)
    lo, hi = _percentiles(img, (low_pct, high_pct), mask)
    if not hi > lo:
        return np.full(img.shape, 0 if not invert else 255, np.uint8)
    scale = 255.0 / (hi - lo)
    out = (np.asarray(img, dtype=np.float32) - np.float32(lo)) * np.float32(scale)
    out = np.clip(np.nan_to_num(out, nan=0.0) + 0.5, 0, 255).astype(np.uint8)
    return 255 - out if invert else out


def flatten_background(img: np.ndarray, sigma_px: float | None = None) -> np.ndarray:
    """Image minus a wide Gaussian blur of itself (float32): removes uneven heating and vignetting.

    ``sigma_px`` defaults to 8% of the image's larger side, wide against any tag that fits in the frame
    several times. The blur is computed at reduced resolution (it is smooth by construction).
    """
    g = np.asarray(to_gray(img), dtype=np.float32)
    g = np.where(np.isfinite(g), g, np.nanmedian(g) if np.isfinite(g).any() else 0.0).astype(np.float32)
    h, w = g.shape
    sigma = float(sigma_px) if sigma_px else 0.08 * max(h, w)
    f = max(1, int(sigma // 4))
    small = cv2.resize(g, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA) if f > 1 else g
    # odd reflection at the borders keeps a linear trend linear under the blur (a plain mirror bends it,
    # which would leave a bright or dark frame around the image)
    pad = min(int(3 * sigma / f) + 1, max(small.shape) - 1)
    padded = np.pad(small, pad, mode="reflect", reflect_type="odd") if min(small.shape) > 1 else small
    bg = cv2.GaussianBlur(padded, (0, 0), sigma / f, borderType=cv2.BORDER_REPLICATE)
    if padded is not small:
        bg = bg[pad:pad + small.shape[0], pad:pad + small.shape[1]]
    if f > 1:
        bg = cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR)
    return g - bg


def preprocess_thermal(img: np.ndarray, *, invert: bool = False, flatten: bool | float = False,
                       low_pct: float = 0.5, high_pct: float = 99.5) -> np.ndarray:
    """Thermal (or any grey) image → uint8 ready for a detector.

    Args:
        img: (H, W) uint8 / uint16 / float counts, or (H, W, 3) (converted to luminance).
        invert: flip polarity (thermal AprilTag boards show bright tags on a dark plate).
        flatten: subtract a wide blur first (``True`` for the default width, or a sigma in pixels);
            helps unevenly heated boards and vignetting.
        low_pct, high_pct: percentile stretch range.

    Returns:
        (H, W) uint8 at the input's resolution.
    """
    g = to_gray(img)
    if flatten:
        g = flatten_background(g, None if flatten is True else float(flatten))
    return normalize_to_uint8(g, low_pct, high_pct, invert=invert)


def _resize(img: np.ndarray, scale: float) -> np.ndarray:
    if scale == 1.0:
        return img
    h, w = img.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    return cv2.resize(img, size, interpolation=interp)


def _to_full(pts: np.ndarray, det_size: tuple[int, int], full_size: tuple[int, int]) -> np.ndarray:
    """Pixels in a resized image → pixels in the full image (OpenCV centre convention, per axis)."""
    sx, sy = full_size[0] / det_size[0], full_size[1] / det_size[1]
    out = np.array(pts, dtype=np.float64, copy=True)
    out[..., 0] = (out[..., 0] + 0.5) * sx - 0.5
    out[..., 1] = (out[..., 1] + 0.5) * sy - 0.5
    return out


def _to_det(pts: np.ndarray, det_size: tuple[int, int], full_size: tuple[int, int]) -> np.ndarray:
    return _to_full(pts, full_size, det_size)


# =============================================================================================== decode
@dataclass
class _Raw:
    """Decoder output in detection-image pixels (OpenCV convention)."""

    ids: np.ndarray  # (K,)
    corners: np.ndarray  # (K, 4, 2)
    rejected: np.ndarray  # (R, 4, 2) quads that looked like tags but did not decode
    size: tuple[int, int]  # detection image (w, h)


def _aruco_dictionary(family: str) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(APRILTAG_DICTIONARIES[family])


def _aruco_params(board: Board, det_size: tuple[int, int], refine: str) -> cv2.aruco.DetectorParameters:
    p = cv2.aruco.DetectorParameters()
    p.markerBorderBits = int(board.border_bits)
    # The default minimum perimeter (3% of the larger side) hides tags below ~60 px in an 8000 px frame;
    # the limit that matters is how many pixels a cell gets, so set it from the tag's cell count.
    n_cells = _n_cells(board)
    min_side = max(8.0, _MIN_PX_PER_CELL * n_cells)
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


def _decode_opencv(img_u8: np.ndarray, board: Board, refine: str) -> _Raw:
    h, w = img_u8.shape
    det = cv2.aruco.ArucoDetector(_aruco_dictionary(board.family), _aruco_params(board, (w, h), refine))
    corners, ids, rejected = det.detectMarkers(img_u8)
    ids = np.zeros(0, np.int64) if ids is None else ids.reshape(-1).astype(np.int64)
    c = np.asarray(corners, dtype=np.float64).reshape(len(ids), 4, 2) if len(ids) else np.zeros((0, 4, 2))
    if refine == "apriltag" and len(ids):
        c = c - 0.5  # OpenCV's AprilTag refinement reports corners in the AprilTag (+0.5) convention
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2) if len(rejected) else np.zeros((0, 4, 2))
    return _Raw(ids, c, rej, (w, h))


@functools.lru_cache(maxsize=4)
def _pupil_detector(family: str, decimate: float) -> Any:
    try:
        import pupil_apriltags
    except ImportError as e:
        raise ImportError(
            "backend='pupil' needs the optional package pupil-apriltags: pip install 'rgbt[apriltags]' "
            "(or pip install pupil-apriltags), or use backend='opencv'"
        ) from e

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


def _decode_pupil(img_u8: np.ndarray, board: Board, refine: str) -> _Raw:
    h, w = img_u8.shape
    if board.border_bits != 1:
        raise ValueError(
            f"pupil-apriltags cannot decode tags with a {board.border_bits}-bit border (Kalibr AprilGrid); "
            "use backend='opencv'"
        )
    det = _pupil_detector(board.family, 1.0)
    res = det.detect(np.ascontiguousarray(img_u8))
    ids = np.array([r.tag_id for r in res], dtype=np.int64)
    c = np.array([np.asarray(r.corners, float)[_PUPIL_ORDER] for r in res]).reshape(-1, 4, 2)
    c = c - 0.5  # AprilTag's pixel centres are at +0.5
    return _Raw(ids, c, np.zeros((0, 4, 2)), (w, h))


def _decode(img_u8: np.ndarray, board: Board, backend: str, refine: str) -> _Raw:
    if backend == "opencv":
        return _decode_opencv(img_u8, board, refine)
    if backend == "pupil":
        return _decode_pupil(img_u8, board, refine)
    raise ValueError(f"unknown detection backend {backend!r}; expected one of {', '.join(BACKENDS)}")


def _n_cells(board: Board) -> int:
    """Cells across a tag including its black border (8 for tag36h11 with a 1-cell border)."""
    return int(_aruco_dictionary(board.family).markerSize + 2 * board.border_bits)


@functools.lru_cache(maxsize=4096)
def _tag_cells(family: str, border_bits: int, tag_id: int) -> np.ndarray:
    d = _aruco_dictionary(family)
    n = d.markerSize + 2 * border_bits
    img = cv2.aruco.generateImageMarker(d, int(tag_id), n, borderBits=border_bits)
    return img < 128


# ============================================================================================ refinement
def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 2-D array of any dtype at float positions (clamped to the image), float64."""
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    a = img[y0, x0].astype(np.float64)
    b = img[y0, x0 + 1].astype(np.float64)
    c = img[y0 + 1, x0].astype(np.float64)
    d = img[y0 + 1, x0 + 1].astype(np.float64)
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _black_depth(cells: np.ndarray) -> np.ndarray:
    """(4, n): for each side (TL→TR, TR→BR, BR→BL, BL→TL) and cell along it, how many cells deep the black
    region reaches inward from the outer edge."""
    n = cells.shape[0]
    out = np.zeros((4, n), np.int64)
    for s in range(4):
        r = np.rot90(cells, s)  # row 0 of r is side s, read in the side's direction
        white = ~r
        first_white = np.where(white.any(axis=0), white.argmax(axis=0), n)
        out[s] = first_white
    return out


def _side_samples(n: int, per_cell: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions u along a side (cell units) and their points in tag cell coordinates, (4, P, 2)."""
    frac = (np.arange(per_cell) + 0.5) / per_cell
    u = (np.arange(n)[:, None] + frac[None, :]).reshape(-1)
    z, f = np.zeros_like(u), np.full_like(u, n)
    pts = np.stack([np.stack([u, z], 1), np.stack([f, u], 1), np.stack([n - u, f], 1), np.stack([z, n - u], 1)])
    return u, pts


_MAX_PROFILE_SAMPLES = 1_500_000  # intensity samples one edge pass takes at once (~20 arrays of them)


def _refine_edges(gray: np.ndarray, corners: np.ndarray, depth: np.ndarray, n: int, gap_cells: float,
                  sign: float, sigma: float) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`_refine_edges_once` on groups of tags whose profiles stay within ``_MAX_PROFILE_SAMPLES``
    samples (all at once for any usual board); the blur estimate is the median of the groups'."""
    reach = min(2.5 * sigma + 2.5, _MAX_PROFILE_HALF_PX)
    per_tag = 4 * n * 5 * (2 * math.ceil(reach / 0.25) + 1)  # sides x profiles per side x samples, at most
    step = max(1, _MAX_PROFILE_SAMPLES // per_tag)
    if len(corners) <= step:
        return _refine_edges_once(gray, corners, depth, n, gap_cells, sign, sigma)
    parts = [_refine_edges_once(gray, corners[a:a + step], depth[a:a + step], n, gap_cells, sign, sigma)
             for a in range(0, len(corners), step)]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            float(np.median([p[2] for p in parts])))


def _refine_edges_once(gray: np.ndarray, corners: np.ndarray, depth: np.ndarray, n: int, gap_cells: float,
                       sign: float, sigma: float) -> tuple[np.ndarray, np.ndarray, float]:
    """One pass of edge-based refinement, vectorized over tags and sides.

    Returns (corners (N, 4, 2), ok (N,), blur sigma estimate in px).
    """
    N = len(corners)
    A = corners
    B = np.roll(corners, -1, axis=1)
    L = np.linalg.norm(B - A, axis=2)  # (N, 4) side lengths
    e = (B - A) / np.maximum(L, 1e-9)[..., None]
    nrm = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    flip = np.einsum("nsi,nsi->ns", nrm, 0.5 * (A + B) - corners.mean(axis=1)[:, None, :]) < 0
    nrm[flip] *= -1  # outward
    bit = L / n  # px per cell along each side

    per_cell = int(np.clip(np.ceil(np.median(bit) / 2), 2, 5))  # a profile every ~2 px along the side
    u, cell_pts = _side_samples(n, per_cell)
    H = _homographies_from_corners(corners, n)
    hom = np.concatenate([cell_pts, np.ones(cell_pts.shape[:2] + (1,))], axis=2)
    img_pts = np.einsum("nij,spj->nspi", H, hom)
    base = img_pts[..., :2] / img_pts[..., 2:3]  # (N, 4, P, 2)

    # How far the black region reaches inward, taking the minimum over the cells within a blur width
    # along the side (a shallower neighbour's inner edge bleeds in sideways).
    lat = (sigma + 0.25) / np.maximum(bit, 1e-9)  # (N, 4) cells
    ui = u[None, None, :]
    cells_at = [np.clip(np.floor(ui + d * lat[..., None]), 0, n - 1).astype(np.intp) for d in (-1, 0, 1)]
    nn, ss = np.meshgrid(np.arange(N), np.arange(4), indexing="ij")
    deff = np.minimum.reduce([depth[nn[..., None], ss[..., None], c] for c in cells_at])  # (N, 4, P)
    h_fin = max(1.0, 1.5 * sigma)
    clean_in = deff * bit[..., None] - 2.0 * sigma
    clean_out = gap_cells * bit[..., None] - 2.0 * sigma
    clean = np.minimum(clean_in, clean_out)
    usable = clean >= h_fin
    end = (sigma + 0.5) / np.maximum(bit, 1e-9)  # near a corner the perpendicular side blurs in
    usable &= (ui > end[..., None]) & (ui < n - end[..., None])
    h0 = np.minimum(2.5 * sigma + 1.5, clean)  # first window: wide enough to catch a ~1.5 px error
    # profiles never longer than 2 * _MAX_PROFILE_HALF_PX, whatever the blur or the tag's size
    h0 = np.minimum(h0, _MAX_PROFILE_HALF_PX - 1.0)
    reach = np.minimum(np.minimum(clean, h0 + 1.0), _MAX_PROFILE_HALF_PX)
    usable &= h_fin <= reach

    step = 0.25
    ni, si, pi = np.nonzero(usable)
    if len(ni) == 0:
        return corners.copy(), np.zeros(N, bool), sigma
    K = int(np.ceil(float(reach[ni, si, pi].max()) / step))
    offs = np.arange(-K, K + 1) * step
    b = base[ni, si, pi]
    nv = nrm[ni, si]
    prof = _bilinear(gray, b[:, None, 0] + offs[None, :] * nv[:, None, 0],
                     b[:, None, 1] + offs[None, :] * nv[:, None, 1])
    g = sign * np.diff(prof, axis=1)  # derivative at midpoints: positive across dark→bright (outward)
    gm = 0.5 * (offs[1:] + offs[:-1])
    rq = reach[ni, si, pi][:, None]
    inside = np.abs(gm)[None, :] <= rq
    c = np.zeros(len(b))
    hq0 = h0[ni, si, pi]
    for it in range(7):
        # window shrinks from the wide start to its final half-width; the centroid of the derivative
        # inside a window centred on the edge is unbiased for symmetric blur and any linear background
        hq = np.maximum(h_fin, hq0 * (0.5 ** it))[:, None] if it < 4 else np.full((len(b), 1), h_fin)
        w = np.clip((hq + step / 2 - np.abs(gm[None, :] - c[:, None])) / step, 0.0, 1.0) * inside
        sw = (w * g).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c_new = (w * g * gm[None, :]).sum(axis=1) / sw
        c_new = np.where(np.isfinite(c_new), np.clip(c_new, -rq[:, 0], rq[:, 0]), 0.0)
        done = it >= 4 and np.max(np.abs(c_new - c)) < 1e-3
        c = c_new
        if done:
            break
    hq = np.full((len(b), 1), h_fin)
    w = np.clip((hq + step / 2 - np.abs(gm[None, :] - c[:, None])) / step, 0.0, 1.0) * inside
    sw = (w * g).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = (w * g * (gm[None, :] - c[:, None]) ** 2).sum(axis=1) / sw
    good = sw > 0
    if good.any():
        good &= sw > 0.3 * np.median(sw[good])
    good &= np.abs(c) < rq[:, 0] - 0.25
    # truncating a Gaussian derivative at +-h shrinks its variance; undo that for the blur estimate
    sig_est = sigma
    if good.sum() >= 8:
        v = float(np.median(var[good]))
        sig_est = float(np.sqrt(max(v, 0.01)))
        for _ in range(5):
            a = h_fin / sig_est
            shrink = 1 - 2 * a * math.exp(-a * a / 2) / (math.sqrt(2 * math.pi) * math.erf(a / math.sqrt(2)))
            sig_est = float(np.sqrt(max(v / max(shrink, 0.2), 0.01)))
        sig_est = min(sig_est, _MAX_BLUR_PX) if math.isfinite(sig_est) else sigma

    # Per side: edge offset d(t) along the side, t in [0, 1]; a straight line, outliers dropped twice.
    # (Parabolas, to follow lens distortion, measured no better here: 0.071 against 0.066 px RMS on the
    # synthetic RGB views; the template fit carries side bows where tags are small and distortion strong.)
    sid = ni * 4 + si
    t = np.einsum("qi,qi->q", b - A[ni, si], e[ni, si]) / np.maximum(L[ni, si], 1e-9)
    keep = good.copy()
    for _ in range(2):
        coef, okfit = _fit_lines(sid, t, c, keep, 4 * N)
        res = c - coef[sid, 0] * t - coef[sid, 1]
        n_keep = np.maximum(np.bincount(sid[keep], minlength=4 * N), 1)
        r2 = np.bincount(sid[keep], res[keep] ** 2, minlength=4 * N) / n_keep
        thr = np.maximum(3.0 * np.sqrt(r2), 0.15)
        keep = good & (np.abs(res) <= thr[sid])
    coef, okfit = _fit_lines(sid, t, c, keep, 4 * N)
    coef = coef.reshape(N, 4, 2)
    ok = okfit.reshape(N, 4).all(axis=1)

    # Each side's edge is the line {X : a.X = beta} with a = n - (c1 / L) e (the fitted offset d = c1 t + c0
    # from the chord, t = e.(X - A) / L); corner s is where side s-1 meets side s.
    c1, c0 = coef[..., 0], coef[..., 1]
    a_vec = nrm - (c1 / np.maximum(L, 1e-9))[..., None] * e  # (N, 4, 2)
    beta = c0 + np.einsum("nsi,nsi->ns", a_vec, A)
    a1, b1 = np.roll(a_vec, 1, axis=1), np.roll(beta, 1, axis=1)  # side s-1 for every corner s
    det = a1[..., 0] * a_vec[..., 1] - a1[..., 1] * a_vec[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([(b1 * a_vec[..., 1] - a1[..., 1] * beta) / det,
                        (a1[..., 0] * beta - b1 * a_vec[..., 0]) / det], axis=-1)
    ok &= np.isfinite(out).all(axis=(1, 2))
    move = np.linalg.norm(np.nan_to_num(out - corners, nan=1e9), axis=2).max(axis=1)
    ok &= move <= np.maximum(3.0, bit.min(axis=1))  # the decoder can be off by ~3 px on Kalibr grids
    out[~ok] = corners[~ok]
    return out, ok, sig_est


def _fit_lines(sid: np.ndarray, t: np.ndarray, d: np.ndarray, keep: np.ndarray, n_sides: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line d = c1 t + c0 per side. Returns (coefficients (S, 2) as (c1, c0), ok (S,))."""
    s, tt, dd = sid[keep], t[keep], d[keep]
    n = np.bincount(s, minlength=n_sides).astype(np.float64)
    st, stt = np.bincount(s, tt, n_sides), np.bincount(s, tt * tt, n_sides)
    sd, std = np.bincount(s, dd, n_sides), np.bincount(s, tt * dd, n_sides)
    det = n * stt - st * st
    ok = (n >= 3) & (np.abs(det) > 1e-9 * np.maximum(n * n, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        c1 = np.where(ok, (n * std - st * sd) / det, 0.0)
        c0 = np.where(ok, (sd - c1 * st) / np.maximum(n, 1), 0.0)
    return np.column_stack([c1, c0]), ok


def _refine_subpix(gray: np.ndarray, corners: np.ndarray, n: int) -> np.ndarray:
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


_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)


def _ncdf(z: np.ndarray) -> np.ndarray:
    """Standard normal CDF (Abramowitz & Stegun 7.1.26 erf, |error| < 1.5e-7): numpy has no erf."""
    x = np.abs(z) * (1.0 / _SQRT2)
    t = 1.0 / (1.0 + 0.3275911 * x)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    half = 0.5 * poly * np.exp(-x * x)  # = 1 - Phi(|z|)
    return np.where(z >= 0, 1.0 - half, half)


def _project(Hi: np.ndarray, x: np.ndarray, y: np.ndarray, grads: bool = False) -> tuple[np.ndarray, ...]:
    """Tag cell coordinates (pu, pv) of pixels; with ``grads`` also the lengths of their image gradients.

    Hi: (9, P) inverse tag homography entries (row-major) per pixel; x, y: (P,).
    """
    den = Hi[6] * x + Hi[7] * y + Hi[8]
    pu = (Hi[0] * x + Hi[1] * y + Hi[2]) / den
    pv = (Hi[3] * x + Hi[4] * y + Hi[5]) / den
    if not grads:
        return pu, pv
    gu = np.hypot(Hi[0] - pu * Hi[6], Hi[1] - pu * Hi[7]) / np.abs(den)
    gv = np.hypot(Hi[3] - pv * Hi[6], Hi[4] - pv * Hi[7]) / np.abs(den)
    return pu, pv, gu, gv


def _homographies_from_corners(q: np.ndarray, n: int) -> np.ndarray:
    """(T, 3, 3) homographies tag cells → image from corner arrays (T, 4, 2)."""
    src = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32)
    return np.stack([cv2.getPerspectiveTransform(src, qq.astype(np.float32)) for qq in q]).astype(np.float64)


class _TagModel:
    """Blurred coverage of tags' known cell patterns, rendered per tag on a fine grid in tag coordinates.

    Each tag's pattern is drawn at ``R`` samples per cell with a ``margin`` of white cells around it and
    blurred with that tag's blur expressed in cells (per axis, from the local image scale), so sampling
    the model at a pixel is a bilinear lookup; gradients and the blur derivative come from the grid.
    """

    def __init__(self, cells: np.ndarray, R: int, margin: int = 2) -> None:
        T, n, _ = cells.shape
        self.n, self.R, self.m = n, R, margin
        G = (n + 2 * margin) * R
        base = np.zeros((T, G, G), np.float32)
        big = np.kron(cells.astype(np.float32), np.ones((1, R, R), np.float32))
        base[:, margin * R:(margin + n) * R, margin * R:(margin + n) * R] = big
        self.base = base
        self._grids: np.ndarray | None = None
        self._su = self._sv = np.zeros(0)

    def render(self, su: np.ndarray, sv: np.ndarray) -> np.ndarray:
        """(T, G, G) blurred grids for per-tag blur widths in cells (su along u, sv along v).

        Tags whose blur changed by less than 0.2% since the last call keep their grid.
        """
        su, sv = np.asarray(su, np.float64), np.asarray(sv, np.float64)
        out = self._grids.copy() if self._grids is not None else np.empty_like(self.base)
        redo = np.ones(len(su), bool)
        if self._grids is not None:
            redo = (np.abs(su / self._su - 1) > 2e-3) | (np.abs(sv / self._sv - 1) > 2e-3)
        for k in np.nonzero(redo)[0]:
            lim = 0.5 * self.base.shape[1]
            sx = float(np.clip(su[k] * self.R, 0.3, lim)) if np.isfinite(su[k]) else lim
            sy = float(np.clip(sv[k] * self.R, 0.3, lim)) if np.isfinite(sv[k]) else lim
            out[k] = cv2.GaussianBlur(self.base[k], (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_CONSTANT)
        self._grids, self._su, self._sv = out, su.copy(), sv.copy()
        return out

    def sample(self, grids: np.ndarray, tag_of: np.ndarray, pu: np.ndarray, pv: np.ndarray,
               su: np.ndarray | None = None, sv: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """B at tag coordinates; with per-tag blur widths also dB/dpu, dB/dpv and dB/dlog(sigma)."""
        R, m = self.R, self.m
        G = grids.shape[1]
        gx = np.clip(np.nan_to_num((pu + m) * R - 0.5), 1.0, G - 2.01)  # float32-safe bound
        gy = np.clip(np.nan_to_num((pv + m) * R - 0.5), 1.0, G - 2.01)
        x0, y0 = gx.astype(np.intp), gy.astype(np.intp)
        fx, fy = gx - x0, gy - y0
        flat = grids.reshape(-1)
        idx = tag_of * (G * G) + y0 * G + x0
        a, b = flat[idx], flat[idx + 1]
        c, d = flat[idx + G], flat[idx + G + 1]
        top, bot = a + (b - a) * fx, c + (d - c) * fx
        B = top + (bot - top) * fy
        if su is None:
            return (B,)
        dBu = ((b - a) * (1 - fy) + (d - c) * fy) * R
        dBv = (bot - top) * R
        # heat equation: d/dlog(k) of a blur scaled by k is su^2 B_uu + sv^2 B_vv (grid second differences)
        l_, r_ = flat[idx - 1], flat[idx + 2]
        u_, w_ = flat[idx - G], flat[idx + 2 * G]
        Buu = 0.5 * ((l_ - 2 * a + b) + (a - 2 * b + r_)) * R * R
        Bvv = 0.5 * ((u_ - 2 * a + c) + (a - 2 * c + w_)) * R * R
        dBs = su[tag_of] ** 2 * Buu + sv[tag_of] ** 2 * Bvv
        return B, dBu, dBv, dBs


def _refine_template(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, gap_cells: float, sigma: float,
                     iterations: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fit a blurred model of each whole tag (its known code) to the image by Levenberg-Marquardt.

    Geometry per tag: a homography (updated compositionally in centred tag coordinates) plus a bow of each
    pair of opposite sides, ``x = H(p) + f(p_u) k1 + f(p_v) k2`` with ``f(s) = 4 s (n - s) / n^2`` (zero
    at the corners, 1 mid-side), which follows lens distortion across the tag. Photometry: plate level
    and tilt, contrast, blur. Every edge of the code contributes, so the fit stays accurate on small
    (2–4 px per cell), blurred tags where the border alone has few clean profiles.

    Memory is bounded whatever the corners say: degenerate quads (:func:`_sane_quads`) and tags whose window
    exceeds ``_MAX_TAG_WINDOW_PX`` are not fitted (``ok`` False), the model grid has at most 20 samples per
    cell, blur widths are clipped to the grid, and tags are fitted in batches of at most
    ``_MAX_TEMPLATE_BATCH_PX`` pixels.

    Returns (corners (T, 4, 2), centres (T, 2) = the model's tag centre, ok (T,), blur sigma px (T,)).
    """
    T, n = len(corners), cells.shape[1]
    sigma = float(np.clip(sigma, 0.2, _MAX_BLUR_PX)) if math.isfinite(sigma) else 1.0
    out = (corners.copy(), _centres(corners), np.zeros(T, bool), np.full(T, sigma))
    if T == 0:
        return out
    g_out = float(np.clip(0.5 * gap_cells, 0.25, 1.0))  # quiet zone outside the tag used, in cells
    win = _template_windows(corners, n, g_out, (gray.shape[1], gray.shape[0]))
    for batch in _template_batches(win):
        res = _refine_template_batch(gray, corners[batch], cells[batch], gap_cells, sigma, win[batch], iterations)
        for o, r in zip(out, res, strict=True):
            o[batch] = r
    return out


def _template_windows(corners: np.ndarray, n: int, g_out: float, size: tuple[int, int]) -> np.ndarray:
    """(T, 4) int pixel windows x0, y0, x1, y1 (inclusive) the template fit reads per tag; all -1 where it
    reads none: a degenerate quad, a window off the image, or one over ``_MAX_TAG_WINDOW_PX`` (a tag larger
    than ~400 px across is refined well by its edges alone). Bounds are clipped in floating point before any
    integer conversion, so huge or non-finite corners cannot overflow into a large window."""
    T = len(corners)
    w_img, h_img = size
    out = np.full((T, 4), -1, np.int64)
    sane = _sane_quads(corners, size)
    if not sane.any():
        return out
    ring = np.array([[-g_out, -g_out], [n + g_out, -g_out], [n + g_out, n + g_out], [-g_out, n + g_out]])
    H = _homographies_from_corners(corners[sane], n)
    hom = np.concatenate([ring, np.ones((4, 1))], axis=1)
    r = np.einsum("tij,cj->tci", H, hom)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = r[..., :2] / r[..., 2:]
    ok = np.isfinite(r).all(axis=(1, 2)) & (np.abs(r) < 1e7).all(axis=(1, 2))
    r = np.where(np.isfinite(r), r, 0.0)
    lo = np.clip(np.floor(r.min(axis=1)), 0, [w_img, h_img])
    hi = np.clip(np.ceil(r.max(axis=1)), -1, [w_img - 1, h_img - 1])
    area = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0) * np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    ok &= (hi >= lo).all(axis=1) & (area <= _MAX_TAG_WINDOW_PX)
    idx = np.nonzero(sane)[0][ok]
    out[idx] = np.concatenate([lo[ok], hi[ok]], axis=1).astype(np.int64)
    return out


def _template_batches(win: np.ndarray, budget: int | None = None) -> list[np.ndarray]:
    """Tags with a window, grouped in order so that no group reads more than ``budget`` pixels (default
    ``_MAX_TEMPLATE_BATCH_PX``; a single window is at most ``_MAX_TAG_WINDOW_PX``)."""
    budget = _MAX_TEMPLATE_BATCH_PX if budget is None else int(budget)
    area = np.where(win[:, 0] >= 0, (win[:, 2] - win[:, 0] + 1) * (win[:, 3] - win[:, 1] + 1), 0)
    batches: list[np.ndarray] = []
    cur: list[int] = []
    total = 0
    for k in np.nonzero(area > 0)[0]:
        if cur and total + area[k] > budget:
            batches.append(np.array(cur))
            cur, total = [], 0
        cur.append(int(k))
        total += int(area[k])
    if cur:
        batches.append(np.array(cur))
    return batches


def _refine_template_batch(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, gap_cells: float,
                           sigma: float, win: np.ndarray, iterations: int
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_refine_template` on tags that all have a window ``win`` (T, 4) within the pixel budget."""
    T, n = len(corners), cells.shape[1]
    half = n / 2.0
    g_out = float(np.clip(0.5 * gap_cells, 0.25, 1.0))  # quiet zone outside the tag used, in cells
    H = _homographies_from_corners(corners, n)
    bit = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).min(axis=1) / n
    xs_l, ys_l, tag_l = [], [], []
    for k in range(T):
        x0, y0, x1, y1 = (int(v) for v in win[k])
        yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        xs_l.append(xx.ravel())
        ys_l.append(yy.ravel())
        tag_l.append(np.full(xx.size, k))
    fail = (corners.copy(), _centres(corners), np.zeros(T, bool), np.full(T, sigma))
    if not xs_l:
        return fail
    xi, yi, tag_of = np.concatenate(xs_l), np.concatenate(ys_l), np.concatenate(tag_l)
    x, y = xi.astype(np.float64), yi.astype(np.float64)
    pu, pv, gu, gv = _project(np.ascontiguousarray(np.linalg.inv(H).reshape(T, 9)[tag_of].T), x, y, grads=True)
    out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)
    sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~(out_u & out_v)
    cnt0 = np.maximum(np.bincount(tag_of, minlength=T), 1)
    gu_t = np.bincount(tag_of, gu, T) / cnt0  # cells per pixel along u, per tag
    gv_t = np.bincount(tag_of, gv, T) / cnt0
    g_min = float(min(gu_t.min(), gv_t.min()))
    sig_cells = max(0.05, sigma * g_min) if math.isfinite(g_min) and g_min > 0 else 0.05
    R = int(np.clip(math.ceil(2.5 / sig_cells), 4, 20))  # model grid: (n + 4) * R <= 280 samples across
    model = _TagModel(cells, R, margin=2)
    # keep pixels the blurred pattern can reach (its edges), with room for the initial error
    s_sel = 1.5 * sigma + 1.0
    B_sel = model.sample(model.render(s_sel * gu_t, s_sel * gv_t), tag_of, pu, pv)[0]
    sel &= (B_sel > 0.002) & (B_sel < 0.998)
    xi, yi, tag_of, pu, pv = xi[sel], yi[sel], tag_of[sel], pu[sel], pv[sel]
    x, y = xi.astype(np.float32), yi.astype(np.float32)
    counts = np.bincount(tag_of, minlength=T)
    few = counts < 30
    ends = np.cumsum(counts)
    starts = ends - counts  # pixels are grouped by tag

    def rep(a: np.ndarray) -> np.ndarray:
        """Per-tag rows (T, k) → per-pixel rows (k, P), float32."""
        return np.repeat(a.T.astype(np.float32), counts, axis=1)

    obs = gray[yi, xi].astype(np.float32)
    xc = np.bincount(tag_of, x, T) / np.maximum(counts, 1)
    yc = np.bincount(tag_of, y, T) / np.maximum(counts, 1)
    sc = np.maximum(np.linalg.norm(corners[:, 0] - corners[:, 2], axis=1), 1.0)
    dx = ((x - xc[tag_of]) / sc[tag_of]).astype(np.float32)
    dy = ((y - yc[tag_of]) / sc[tag_of]).astype(np.float32)
    dxx, dxy, dyy = dx * dx, dx * dy, dy * dy
    NPHOT = 10
    NP = 12 + NPHOT

    # initial photometry from the initial geometry
    B0 = model.sample(model.render(sigma * gu_t, sigma * gv_t), tag_of, pu, pv)[0]
    wa, wb = np.bincount(tag_of, 1 - B0, T), np.bincount(tag_of, B0, T)
    a0 = np.bincount(tag_of, (1 - B0) * obs, T) / np.maximum(wa, 1e-9)
    d0 = np.bincount(tag_of, B0 * obs, T) / np.maximum(wb, 1e-9)
    bow = np.zeros((T, 4))
    # photometry: plate level a, its tilt (gx, gy), contrast b, log blur, then the plate's curvature
    # (qxx, qxy, qyy) and the contrast's tilt (bx, by): an unevenly heated board is not flat over a tag
    phot = np.zeros((T, NPHOT))
    phot[:, 0], phot[:, 3], phot[:, 4] = a0, a0 - d0, math.log(max(sigma, 0.3))
    log_sig_lo, log_sig_hi = math.log(0.2), np.log(np.maximum(1.0, bit))
    Nc = np.array([[1 / half, 0, -1.0], [0, 1 / half, -1.0], [0, 0, 1]])  # p -> centred p'
    Nc_inv = np.linalg.inv(Nc)

    def evaluate(H: np.ndarray, bow: np.ndarray, phot: np.ndarray, grads: bool):
        hi = rep(np.linalg.inv(H).reshape(T, 9))
        xx_, yy_ = x, y
        pu, pv = _project(hi, x, y)
        fu, fv = 4 * pu * (n - pu) / n**2, 4 * pv * (n - pv) / n**2
        if np.any(bow):
            kk = rep(bow)
            for _ in range(3):  # fixed point of H(p) = x - bow(p); the bow is a fraction of a pixel
                xx_, yy_ = x - fu * kk[0] - fv * kk[2], y - fu * kk[1] - fv * kk[3]
                pu, pv = _project(hi, xx_, yy_)
                fu, fv = 4 * pu * (n - pu) / n**2, 4 * pv * (n - pv) / n**2
        s = np.exp(phot[:, 4])
        su, sv = s * gu_t, s * gv_t
        grids = model.render(su, sv)
        res = model.sample(grids, tag_of, pu, pv, su if grads else None, sv)
        t = rep(phot)
        contrast = t[3] + t[8] * dx + t[9] * dy
        I = t[0] + t[1] * dx + t[2] * dy + t[5] * dxx + t[6] * dxy + t[7] * dyy - contrast * res[0]
        if not grads:
            return I, None
        _, dBu, dBv, dBs = res
        # dp/dx of the homography part (for the bow columns)
        den = hi[6] * xx_ + hi[7] * yy_ + hi[8]
        j00, j01 = (hi[0] - pu * hi[6]) / den, (hi[1] - pu * hi[7]) / den
        j10, j11 = (hi[3] - pv * hi[6]) / den, (hi[4] - pv * hi[7]) / den
        qu, qv = (pu - half) / half, (pv - half) / half
        # compositional homography increment in centred tag coordinates: dp/d(delta) = -half * dW/d(delta)
        gu_ = (contrast * half) * dBu
        gv_ = (contrast * half) * dBv
        J = np.empty((NP, len(x)), np.float32)
        J[0], J[1], J[2] = gu_ * qu, gu_ * qv, gu_
        J[3], J[4], J[5] = gv_ * qu, gv_ * qv, gv_
        J[6] = -(gu_ * qu + gv_ * qv) * qu
        J[7] = -(gu_ * qu + gv_ * qv) * qv
        gb = -contrast
        J[8] = -gb * (dBu * j00 + dBv * j10) * fu
        J[9] = -gb * (dBu * j01 + dBv * j11) * fu
        J[10] = -gb * (dBu * j00 + dBv * j10) * fv
        J[11] = -gb * (dBu * j01 + dBv * j11) * fv
        J[12] = 1.0
        J[13] = dx
        J[14] = dy
        J[15] = -res[0]
        J[16] = gb * dBs
        J[17], J[18], J[19] = dxx, dxy, dyy
        J[20], J[21] = -dx * res[0], -dy * res[0]
        return I, J

    def apply(H: np.ndarray, bow: np.ndarray, phot: np.ndarray, step: np.ndarray):
        d = step[:, :8]
        M = np.zeros((T, 3, 3))
        M[:, 0, 0], M[:, 0, 1], M[:, 0, 2] = 1 + d[:, 0], d[:, 1], d[:, 2]
        M[:, 1, 0], M[:, 1, 1], M[:, 1, 2] = d[:, 3], 1 + d[:, 4], d[:, 5]
        M[:, 2, 0], M[:, 2, 1], M[:, 2, 2] = d[:, 6], d[:, 7], 1.0
        Hn = H @ Nc_inv[None] @ M @ Nc[None]
        pn = phot + step[:, 12:]
        pn[:, 4] = np.clip(pn[:, 4], log_sig_lo, log_sig_hi)  # blur stays physical: 0.2 px to ~a cell
        return Hn / Hn[:, 2:3, 2:3], bow + step[:, 8:12], pn

    def tag_cost(I: np.ndarray) -> np.ndarray:
        r = obs - I
        return np.bincount(tag_of, r * r, T)

    csq = np.array([[0, 0, 1], [n, 0, 1], [n, n, 1], [0, n, 1]], np.float64)
    done = few.copy()

    def quad_of(Hm: np.ndarray) -> np.ndarray:
        p = np.einsum("tij,cj->tci", Hm, csq)
        return p[..., :2] / p[..., 2:]

    lam = np.full(T, 1e-3)
    I, J = evaluate(H, bow, phot, True)
    cost = tag_cost(I)
    eye = np.eye(NP)
    for _ in range(iterations):
        r = obs - I
        JtJ = np.stack([J[:, a:b] @ J[:, a:b].T for a, b in zip(starts, ends, strict=True)]).astype(np.float64)
        Jtr = np.stack([J[:, a:b] @ r[a:b] for a, b in zip(starts, ends, strict=True)]).astype(np.float64)
        D = np.einsum("tii->ti", JtJ) + 1e-12
        Amat = JtJ + lam[:, None, None] * D[:, :, None] * eye[None]
        Amat[few] = eye
        step = np.linalg.solve(Amat, Jtr[..., None])[..., 0]
        step[few] = 0.0
        Hn, bn, pn = apply(H, bow, phot, step)
        I_new, _ = evaluate(Hn, bn, pn, False)
        cost_new = tag_cost(I_new)
        # trust region: a step that moves a corner by more than ~0.4 cell is a jump to another basin
        jump = np.linalg.norm(quad_of(Hn) - quad_of(H), axis=2).max(axis=1)
        better = (cost_new < cost) & (jump <= np.maximum(1.0, 0.4 * bit)) & ~done
        H[better], bow[better], phot[better] = Hn[better], bn[better], pn[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
        # a tag is done once its corners stop moving, or when no step helps even with heavy damping
        done |= (better & (jump < 5e-3)) | (~better & (lam > 1e6))
        if done.all():
            break
        if better.any():
            I, J = evaluate(H, bow, phot, True)
            cost = tag_cost(I)
    src = np.array([[[0, 0], [n, 0], [n, n], [0, n], [half, half]]], np.float64)
    pts = np.stack([cv2.perspectiveTransform(src, H[k])[0] for k in range(T)])  # (T, 5, 2)
    out = pts[:, :4].copy()
    ctr = pts[:, 4] + bow[:, 0:2] + bow[:, 2:4]  # both bows are at full strength mid-tag
    move = np.linalg.norm(out - corners, axis=2).max(axis=1)
    ok = (np.isfinite(pts).all(axis=(1, 2)) & (move <= np.maximum(3.0, bit))
          & (phot[:, 3] * (a0 - d0) > 0) & ~few & (np.abs(bow).max(axis=1) < 0.1 * bit * n))
    out[~ok] = corners[~ok]
    ctr[~ok] = _centres(corners[~ok])
    return out, ctr, ok, np.exp(phot[:, 4])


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
        raise ValueError(f"unknown corner refinement {method!r}; expected auto, edges, template, subpix or none")
    n = _n_cells(board)
    N = len(ids)
    info: dict[str, Any] = {"methods": {}, "unrefined": []}
    if N == 0 or method == "none":
        return corners.copy(), _centres(corners), info
    sane = _sane_quads(corners, (gray.shape[1], gray.shape[0]))
    if not sane.all():
        # degenerate hypotheses (non-finite, absurdly large, self-intersecting) are returned as given and
        # listed; no window, profile or model is ever sized from their corners
        out, ctr = corners.copy(), np.full((N, 2), np.nan)
        if sane.any():
            out[sane], ctr[sane], info = refine_corners(gray, corners[sane], ids[sane], board, method=method,
                                                        dark_tags=dark_tags, sigma_px=sigma_px,
                                                        template_below=template_below)
        with np.errstate(invalid="ignore"):
            ctr[~sane] = _centres(corners[~sane])
        info["unrefined"] = sorted([*info.get("unrefined", []), *ids[~sane].tolist()])
        info["degenerate"] = ids[~sane].tolist()
        return out, ctr, info
    if method == "subpix":
        out = _refine_subpix(gray, corners, n)
        info["methods"] = {"subpix": N}
        return out, _centres(out), info
    gap_cells = board.tag_spacing_m / board.tag_size_m * n if board.tag_spacing_m > 0 else 1.0
    sigma = float(np.clip(sigma_px, 0.2, _MAX_BLUR_PX)) if math.isfinite(sigma_px) else 1.0
    cur = corners.copy()
    ok_e = np.zeros(N, bool)
    if method in ("auto", "edges"):
        depth = np.stack([_black_depth(_tag_cells(board.family, board.border_bits, int(i))) for i in ids])
        sign = 1.0 if dark_tags else -1.0
        cur, ok_e, sigma = _refine_edges(gray, cur, depth, n, gap_cells, sign, sigma)
        # a second pass re-samples around tags that moved (their profiles were laid out on the old sides)
        again = ~ok_e | (np.linalg.norm(cur - corners, axis=2).max(axis=1) > 0.2)
        if again.any():
            c2, ok2, _ = _refine_edges(gray, cur[again], depth[again], n, gap_cells, sign, sigma)
            cur[again], ok_e[again] = c2, ok2
    centres = _centres(cur)
    bit = np.linalg.norm(np.roll(cur, -1, axis=1) - cur, axis=2).min(axis=1) / n
    if method == "template":
        use_t = np.ones(N, bool)
    elif method == "auto":
        use_t = (bit < template_below * max(sigma, 0.3)) | ~ok_e
    else:
        use_t = np.zeros(N, bool)
    ok_t = np.zeros(N, bool)
    if use_t.any():
        cells = np.stack([_tag_cells(board.family, board.border_bits, int(i)) for i in ids[use_t]])
        ct, cc, okk, sig_t = _refine_template(gray, cur[use_t], cells, gap_cells, sigma)
        idx = np.nonzero(use_t)[0]
        cur[idx[okk]], centres[idx[okk]] = ct[okk], cc[okk]
        ok_t[idx[okk]] = True
        if okk.any() and not ok_e.any():
            sigma = float(np.median(sig_t[okk]))
    failed = ~(ok_e | ok_t)
    if method == "edges" and failed.any():
        # border too small or too blurred to measure: cornerSubPix is better than the decoder's corners
        cur[failed] = _refine_subpix(gray, corners[failed], n)
        centres[failed] = _centres(cur[failed])
    info["blur_px"] = round(float(sigma), 3)
    info["methods"] = {k: int(v) for k, v in (("edges", (ok_e & ~ok_t).sum()), ("template", ok_t.sum()),
                                              ("subpix" if method == "edges" else "none", failed.sum())) if v}
    info["unrefined"] = ids[failed].tolist()
    return cur, centres, info


# ============================================================================================ detection
def _resolve_camera(img: np.ndarray, camera: str) -> str:
    if camera in ("rgb", "thermal"):
        return camera
    if camera != "auto":
        raise ValueError(f"camera must be 'auto', 'rgb' or 'thermal', got {camera!r}")
    if img.ndim == 3 and img.shape[2] >= 3:
        sub = img[::7, ::7, :3].astype(np.int32)
        if np.abs(sub[..., 0] - sub[..., 1]).max() > 2 or np.abs(sub[..., 1] - sub[..., 2]).max() > 2:
            return "rgb"
    # grey: 16-bit / float counts are thermal; 8-bit grey up to SXGA is treated as thermal too (both
    # polarities are tried, which costs little and is harmless for a grey visible camera)
    h, w = img.shape[:2]
    if img.dtype != np.uint8 or max(h, w) <= 1280:
        return "thermal"
    return "rgb"


def _detect_scale(size: tuple[int, int], max_detect_px: int, min_detect_px: int) -> float:
    m = max(size)
    if m > max_detect_px:
        return max_detect_px / m
    if m < min_detect_px:
        # never enlarged beyond max_detect_px (whatever min_detect_px asks for), nor more than 4x
        up = min(_MAX_DETECT_UPSCALE, math.ceil(min_detect_px / m), max(1, int(max_detect_px // m)))
        return float(max(1, up))
    return 1.0


@dataclass
class _Found:
    """Decoded tags at full resolution, merged over preprocessing variants and scales."""

    ids: list[int] = field(default_factory=list)
    corners: list[np.ndarray] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    foreign: set[int] = field(default_factory=set)
    rejected: list[np.ndarray] = field(default_factory=list)  # full-res quads
    counts: dict[str, int] = field(default_factory=dict)
    degenerate: int = 0  # decoded quads dropped as degenerate (see _sane_quads)

    def add(self, tag_id: int, quad: np.ndarray, scale: float) -> None:
        side = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1).mean()
        c = quad.mean(axis=0)
        for k, (i, q) in enumerate(zip(self.ids, self.corners, strict=True)):
            if i == tag_id and np.linalg.norm(q.mean(axis=0) - c) < 0.5 * side:
                # the decode nearest full resolution is the better starting point (an enlarged image
                # shifts the decoder's corners by up to ~2 px on Kalibr grids)
                if abs(math.log(scale)) < abs(math.log(self.scale[k])):
                    self.corners[k], self.scale[k] = quad, scale
                return
        self.ids.append(int(tag_id))
        self.corners.append(quad)
        self.scale.append(scale)

    def __len__(self) -> int:
        return len(set(self.ids))


def _prepare(gray: np.ndarray, camera: str, invert: bool, flatten: bool) -> np.ndarray:
    """Full-resolution uint8 image for the decoder."""
    if camera == "rgb" and gray.dtype == np.uint8 and not flatten:
        return 255 - gray if invert else gray
    return preprocess_thermal(gray, invert=invert, flatten=flatten)


def _expected_in_view(board: Board, ids: np.ndarray, corners: np.ndarray, size: tuple[int, int]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Board tags that should be fully in view (homography from the found ones): (ids, px per cell)."""
    if len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    obj = board.tag_points(ids)[:, :4, :2].reshape(-1, 2)
    Hm, _ = cv2.findHomography(obj, corners.reshape(-1, 2), 0)
    if Hm is None:
        return np.zeros(0, np.int64), np.zeros(0)
    all_ids = board.tag_ids
    P = board.tag_points(all_ids)[:, :4, :2]
    proj = cv2.perspectiveTransform(P.reshape(1, -1, 2), Hm)[0].reshape(-1, 4, 2)
    n = _n_cells(board)
    cell = np.linalg.norm(proj - np.roll(proj, -1, axis=1), axis=2).mean(axis=1) / n
    w, h = size
    inside = ((proj[..., 0] > cell[:, None]) & (proj[..., 0] < w - 1 - cell[:, None])
              & (proj[..., 1] > cell[:, None]) & (proj[..., 1] < h - 1 - cell[:, None])).all(axis=1)
    return all_ids[inside], cell[inside]


def _resolve_duplicates(ids: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Keep one instance per id when an id was decoded more than once (a second board in view, or a
    false decode): the instances that agree with their neighbours on the main board. Returns a mask."""
    N = len(ids)
    uniq, cnt = np.unique(ids, return_counts=True)
    if (cnt <= 1).all():
        return np.ones(N, bool)
    rc = np.array([board.tag_grid_position(int(i)) for i in ids])
    P = board.tag_points(ids)[:, :4, :2]
    side = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2).mean(axis=1)
    adj = np.zeros((N, N), bool)
    for a in range(N):
        Ha = cv2.getPerspectiveTransform(P[a].astype(np.float32), corners[a].astype(np.float32))
        near = (np.abs(rc - rc[a]).max(axis=1) <= 2) & (ids != ids[a])
        for b in np.nonzero(near)[0]:
            pred = cv2.perspectiveTransform(P[b][None], Ha)[0]
            if np.linalg.norm(pred - corners[b], axis=1).max() < 0.3 * side[a]:
                adj[a, b] = adj[b, a] = True
    comp = -np.ones(N, int)
    for s in range(N):
        if comp[s] >= 0:
            continue
        stack, comp[s] = [s], s
        while stack:
            u = stack.pop()
            for v in np.nonzero(adj[u] & (comp < 0))[0]:
                comp[v] = s
                stack.append(v)
    sizes = np.bincount(comp, minlength=N)
    main = comp == np.argmax(sizes)
    dup = np.isin(ids, uniq[cnt > 1])
    dup_comp = np.unique(comp[dup])
    keep = main | (~dup & ~np.isin(comp, dup_comp))
    # an id twice even within the kept set: keep the instance with more consistent neighbours
    degree = adj.sum(axis=1)
    for i in np.unique(ids[keep]):
        k = np.nonzero(keep & (ids == i))[0]
        if len(k) > 1:
            keep[k] = False
            keep[k[np.argmax(degree[k])]] = True
    return keep


def _code_agreement(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, dark_tags: bool, border: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """How well the image inside each quad matches its expected cell pattern: a decode with a known id.

    Samples the inner half of every cell (3×3 points) and splits cells at the midpoint between the
    expected black and white groups. Returns (fraction of code bits read right (T,), fraction of border
    cells read black (T,), separation d' of the two groups (T,), the code bits read (T, m, m) bool, True =
    black). With tag36h11 (minimum Hamming distance 11) ≤ 3 wrong bits of 36 cannot be another code, and
    clutter reads ~50%.
    """
    T, n = len(corners), cells.shape[1]
    off = (np.arange(3) - 1) * 0.25
    sub = (np.arange(n)[:, None] + 0.5 + off[None, :]).reshape(-1)  # (3n,)
    uu, vv = np.meshgrid(sub, sub)
    src = np.stack([uu.ravel(), vv.ravel()], 1)[None]
    Hs = _homographies_from_corners(corners, n)
    inner = np.zeros((n, n), bool)
    inner[border:n - border, border:n - border] = True
    code, ring, sep = np.zeros(T), np.zeros(T), np.zeros(T)
    bits = np.zeros((T, n - 2 * border, n - 2 * border), bool)
    for k in range(T):
        pts = cv2.perspectiveTransform(src, Hs[k])[0]
        val = _bilinear(gray, pts[:, 0], pts[:, 1]).reshape(n, 3, n, 3).mean(axis=(1, 3))
        if not dark_tags:
            val = -val
        blk, wht = val[cells[k]], val[~cells[k]]
        if len(blk) == 0 or len(wht) == 0:
            continue
        mid = 0.5 * (np.median(blk) + np.median(wht))
        read = val < mid  # True = black
        code[k] = np.mean(read[inner] == cells[k][inner])
        ring[k] = np.mean(read[~inner])
        pooled = math.sqrt(0.5 * (blk.var() + wht.var())) + 1e-9
        sep[k] = (wht.mean() - blk.mean()) / pooled
        bits[k] = read[border:n - border, border:n - border]
    return code, ring, sep, bits


@functools.lru_cache(maxsize=8)
def _code_book(family: str) -> np.ndarray:
    """Every code of a family in its four rotations: (K, 4, m * m) bool, True = black."""
    d = _aruco_dictionary(family)
    m = int(d.markerSize)
    out = np.zeros((d.bytesList.shape[0], 4, m * m), bool)
    for i in range(d.bytesList.shape[0]):
        c = cv2.aruco.generateImageMarker(d, i, m + 2, borderBits=1)[1:-1, 1:-1] < 128
        for r in range(4):
            out[i, r] = np.rot90(c, r).reshape(-1)
    return out


def _nearest_other_code(bits: np.ndarray, family: str, tag_id: int) -> int:
    """Hamming distance from bits read (m, m) to the nearest code that is not ``tag_id`` upright: every other
    id in any rotation, and ``tag_id`` itself rotated."""
    book = _code_book(family)
    dist = (book != bits.reshape(1, 1, -1)).sum(axis=2)
    dist[tag_id, 0] = bits.size + 1
    return int(dist.min())


def _rectified_patch(gray: np.ndarray, quad: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The image around a tag hypothesis warped into that tag's own cell frame, float32.

    Patch pixel ``i`` (centre) is cell coordinate ``(i + 0.5) / _PATCH_PPC - _PATCH_MARGIN``; the patch is
    ``(n + 2 * _PATCH_MARGIN) * _PATCH_PPC`` pixels square, whatever the quad's size or position (a huge or
    far-off hypothesis cannot make it larger). Returns ``(patch, H patch px -> image px)``, or None for a
    degenerate quad.
    """
    if not _sane_quads(quad[None], (gray.shape[1], gray.shape[0]))[0]:
        return None
    ppc, m = _PATCH_PPC, _PATCH_MARGIN
    side = (n + 2 * m) * ppc
    Hq = _homographies_from_corners(quad[None], n)[0]
    A = np.array([[1.0 / ppc, 0, 0.5 / ppc - m], [0, 1.0 / ppc, 0.5 / ppc - m], [0, 0, 1]])
    Hp = Hq @ A
    if not np.isfinite(Hp).all():
        return None
    src = gray if gray.dtype in (np.uint8, np.uint16, np.float32) else gray.astype(np.float32)
    patch = cv2.warpPerspective(src, Hp, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
    return patch.astype(np.float32), Hp


@functools.lru_cache(maxsize=256)
def _pattern_template(family: str, border_bits: int, tag_id: int, px: int, blur: float, dark: bool
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A tag's pattern with a one-cell quiet ring, ``px`` square, blurred; and the match mask, which leaves out
    the ring's corner cells (Kalibr grids put black squares there)."""
    cells = _tag_cells(family, border_bits, tag_id)
    n = cells.shape[0]
    ind = np.zeros((n + 2, n + 2), np.float32)
    ind[1:-1, 1:-1] = cells
    big = np.kron(ind, np.ones((16, 16), np.float32))
    t = cv2.resize(big, (px, px), interpolation=cv2.INTER_AREA)
    t = 1.0 - t if dark else t
    if blur > 0.3:
        t = cv2.GaussianBlur(t, (0, 0), blur, borderType=cv2.BORDER_REPLICATE)
    mask = np.ones((px, px), np.float32)
    c = int(round(px / (n + 2)))
    for sl_y in (slice(0, c), slice(px - c, px)):
        for sl_x in (slice(0, c), slice(px - c, px)):
            mask[sl_y, sl_x] = 0.0
    return t, mask


def _align_predicted(gray: np.ndarray, quads: np.ndarray, board: Board, ids: Sequence[int], dark_tags: bool,
                     blur_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-place predicted tags by finding their known pattern in a locally rectified patch.

    A prediction from neighbours can be off by a cell or more where lens distortion is strong (the edge of
    a fisheye view), and the template fit then settles one cell off, where most of the 2-cell border still
    overlaps. Each prediction's neighbourhood is warped into the predicted tag's own cell frame
    (:func:`_rectified_patch`, fixed size), where the tag is close to square and upright; its expected
    pattern is matched there by normalised cross-correlation over shifts of up to ~4 cells and sizes
    0.8–1.25x; the best placement is mapped back to the image. Returns (quads (T, 4, 2), match score (T,),
    -1 where no patch could be made; the input quad is kept there).
    """
    n = _n_cells(board)
    ppc = _PATCH_PPC
    out = np.array(quads, dtype=np.float64, copy=True).reshape(-1, 4, 2)
    score = np.full(len(out), -1.0)
    for k, (q, tag_id) in enumerate(zip(out.copy(), ids, strict=True)):
        made = _rectified_patch(gray, q, n)
        if made is None:
            continue
        patch, Hp = made
        bit = float(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).min()) / n
        blur = float(np.clip(blur_px * ppc / max(bit, 1e-3), 0.0, ppc))
        best = (-2.0, 0.0, 0.0, 1.0)
        for s in (0.8, 0.9, 1.0, 1.12, 1.25):
            px = int(round((n + 2) * ppc * s))
            if px >= patch.shape[0] - 2:
                continue
            tmpl, mask = _pattern_template(board.family, board.border_bits, int(tag_id), px, round(blur * s, 1),
                                           dark_tags)
            res = np.nan_to_num(cv2.matchTemplate(patch, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask), nan=-1.0,
                                posinf=-1.0, neginf=-1.0)
            j, i = np.unravel_index(int(np.argmax(res)), res.shape)
            v = float(res[j, i])
            if v <= best[0]:
                continue
            dx = dy = 0.0  # sub-pixel peak (parabola through the neighbours)
            if 0 < i < res.shape[1] - 1:
                a, b, c = res[j, i - 1], v, res[j, i + 1]
                dx = float(np.clip(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5)) if a - 2 * b + c < 0 else 0.0
            if 0 < j < res.shape[0] - 1:
                a, b, c = res[j - 1, i], v, res[j + 1, i]
                dy = float(np.clip(0.5 * (a - c) / (a - 2 * b + c), -0.5, 0.5)) if a - 2 * b + c < 0 else 0.0
            best = (v, i + dx, j + dy, px / ((n + 2) * ppc))
        v, x, y, s_eff = best
        if v <= -1.0:
            continue
        # template pixel a lies on patch pixel x + a; the tag's outer corner is one ring cell in
        e0 = np.array([x + ppc * s_eff, y + ppc * s_eff])
        sq = e0[None] + n * ppc * s_eff * np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
        pts = np.concatenate([sq - 0.5, np.ones((4, 1))], axis=1) @ Hp.T  # patch edge coords -> centres -> image
        new = pts[:, :2] / pts[:, 2:]
        if _sane_quads(new[None], (gray.shape[1], gray.shape[0]))[0]:
            out[k], score[k] = new, v
    return out, score


def _recover_missing(gray: np.ndarray, board: Board, ids: np.ndarray, corners: np.ndarray, dark_tags: bool,
                     sigma: float, size: tuple[int, int], rejected: Sequence[np.ndarray] = (), rounds: int = 6
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Find board tags the decoder missed where the found neighbours say they must be.

    Each missing tag is predicted by a homography fitted to its found neighbours only (the 3x3 block of
    grid positions around it, else 5x5: local, so lens distortion matters little); a square the decoder
    saw but could not read (``rejected``) near the prediction is a better start when there is one. The
    prediction is then re-placed by matching the tag's known pattern in a locally rectified patch
    (:func:`_align_predicted`), fitted with the whole-tag template (again from where each fit got to, until
    the corners settle), and accepted only if the image then reads as the expected code: >= 90% of its bits
    and of its border, well separated, or up to 15% of the bits wrong while the read stays less than half-way
    to every other code in any rotation. Tags recovered in one round are neighbours in the next (while some
    read almost perfectly, only those are taken), and a tag that failed is tried again once new neighbours
    predict it. Returns (ids, corners, centres) of the recovered tags.
    """
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2)
    rej_c = rej.mean(axis=1)
    n = _n_cells(board)
    gap_cells = board.tag_spacing_m / board.tag_size_m * n if board.tag_spacing_m > 0 else 1.0
    known = {int(i): q for i, q in zip(ids, corners, strict=True)}
    rc = {int(i): board.tag_grid_position(int(i)) for i in board.tag_ids}
    out_ids: list[int] = []
    out_c: list[np.ndarray] = []
    out_ctr: list[np.ndarray] = []
    tried: dict[int, set[int]] = {}  # tag -> the neighbours that predicted it when it last failed
    w, h = size
    for rnd in range(rounds):
        cand, preds = [], []
        for m in board.tag_ids:
            m = int(m)
            if m in known:
                continue
            r0, c0 = rc[m]
            nb = [i for i in known if max(abs(rc[i][0] - r0), abs(rc[i][1] - c0)) <= 1]
            if len(nb) < 2:  # e.g. a corner of the board: reach one cell further
                nb = [i for i in known if max(abs(rc[i][0] - r0), abs(rc[i][1] - c0)) <= 2]
            if len(nb) < 2 or (m in tried and set(nb) <= tried[m]):
                continue  # too few neighbours, or none new since this tag last failed
            obj = board.tag_points(nb)[:, :4, :2].reshape(-1, 2)
            Hm, _ = cv2.findHomography(obj, np.array([known[i] for i in nb]).reshape(-1, 2), 0)
            if Hm is None or not np.isfinite(Hm).all():
                continue
            q = cv2.perspectiveTransform(board.tag_points([m])[:, :4, :2].reshape(1, -1, 2), Hm)[0]
            if not _sane_quads(q[None], size)[0]:
                continue
            sides = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
            nb_side = float(np.median([np.linalg.norm(known[i] - np.roll(known[i], -1, axis=0), axis=1)
                                       for i in nb]))
            cell = sides.min() / n
            if (cell < _MIN_PX_PER_CELL or sides.max() > 2 * nb_side
                    or sides.min() < 0.5 * nb_side or not cv2.isContourConvex(q.astype(np.float32))):
                continue
            if not ((q[:, 0] > cell) & (q[:, 0] < w - 1 - cell) & (q[:, 1] > cell) & (q[:, 1] < h - 1 - cell)).all():
                continue
            if len(rej):
                near = np.nonzero(np.linalg.norm(rej_c - q.mean(axis=0), axis=1) < 0.3 * sides.mean())[0]
                best_d, best_q = 0.35 * sides.mean(), None
                for r in near:
                    for rot in range(4):  # the rejected quad's corner order is arbitrary
                        rq = np.roll(rej[r], -rot, axis=0)
                        dist = np.linalg.norm(rq - q, axis=1).max()
                        if dist < best_d:
                            best_d, best_q = dist, rq
                if best_q is not None:
                    q = best_q
            cand.append(m)
            preds.append(q)
            tried[m] = set(nb)
        if not cand:
            break
        cells = np.stack([_tag_cells(board.family, board.border_bits, i) for i in cand])
        blur = max(1.5 * sigma, 1.0)
        pq, _ = _align_predicted(gray, np.array(preds), board, cand, dark_tags, sigma)
        ct, cc, ok, _ = _refine_template(gray, pq, cells, gap_cells, blur)
        # A fit reads only the pixels near its starting edges, so from a prediction a few px off it stops
        # part-way; fit again from where it got to until the corners settle (seen: 4 px -> 0.6 px).
        active = ok.copy()
        for _ in range(4):
            if not active.any():
                break
            idx = np.nonzero(active)[0]
            ct2, cc2, ok2, _ = _refine_template(gray, ct[idx], cells[idx], gap_cells, blur)
            moved = np.linalg.norm(ct2 - ct[idx], axis=2).max(axis=1)
            ct[idx[ok2]], cc[idx[ok2]] = ct2[ok2], cc2[ok2]
            active[idx] = ok2 & (moved > 0.05)
        code, ring, sep, bits = _code_agreement(gray, ct, cells, dark_tags, board.border_bits)
        n_bits = bits[0].size
        wrong = np.rint((1.0 - code) * n_bits).astype(int)
        good = ok & (code >= 0.9) & (ring >= 0.9) & (sep >= 2.5)
        # The neighbours put this tag here, so a read may have a couple more wrong bits than the decoder's
        # own limit (small, foreshortened cells blur out) if it stays unambiguous: within 15% of the
        # expected code and less than half-way to the nearest other code in any rotation (for tag36h11,
        # minimum distance 11: at most 5 wrong of 36, which no other code can explain as well).
        for k in np.nonzero(ok & ~good & (ring >= 0.9) & (sep >= 2.5) & (wrong <= 0.15 * n_bits))[0]:
            good[k] = 2 * wrong[k] < _nearest_other_code(bits[k], board.family, cand[k])
        # best evidence first: while some tags read (almost) perfectly, take only those; the others are
        # predicted again from them in the next round (a poor prediction can fit a sheared quad that
        # still reads 33 of 36 bits)
        strong = good & (code >= 0.97) & (ring >= 0.97) & (sep >= 4.0)
        if strong.any() and rnd < rounds - 1:
            for k in np.nonzero(good & ~strong)[0]:
                tried.pop(cand[k], None)  # deferred, not failed: predicted again next round
            good = strong
        for k in np.nonzero(good)[0]:
            known[cand[k]] = ct[k]
            out_ids.append(cand[k])
            out_c.append(ct[k])
            out_ctr.append(cc[k])
        if not good.any():
            break
    if not out_ids:
        return np.zeros(0, np.int64), np.zeros((0, 4, 2)), np.zeros((0, 2))
    return np.array(out_ids, np.int64), np.array(out_c), np.array(out_ctr)


def _blur_estimate(u8: np.ndarray) -> float:
    """Rough edge blur sigma (px) of an 8-bit image: contrast / (sqrt(2 pi) * strongest gradients)."""
    step = max(1, int(math.sqrt(u8.size / 4.0e6)))
    g = u8[::step, ::step].astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8
    mag = np.hypot(gx, gy)
    top = float(np.percentile(mag, 99.7))
    lo, hi = np.percentile(g, (1, 99))
    if top <= 0 or hi <= lo:
        return float("inf")
    return float((hi - lo) / (math.sqrt(2 * math.pi) * top)) * step


def _id_range(board: Board) -> str:
    ids = board.tag_ids
    return f"{ids.min()}–{ids.max()}" if len(ids) else "none"


def _explain_none(found: dict[str, _Found], board: Board, camera: str, gray: np.ndarray,
                  prepared: np.ndarray, polarities: list[str]) -> str:
    foreign = sorted(set().union(*(f.foreign for f in found.values())))
    which = "in either polarity" if len(polarities) > 1 else f"({polarities[0]} polarity)"
    if foreign:
        shown = ", ".join(map(str, foreign[:8])) + (", ..." if len(foreign) > 8 else "")
        return (f"no tag of this board found {which}, but tags {shown} were decoded: they are not on this "
                f"board (ids {_id_range(board)}); wrong board file, first_id or family?")
    lo, hi = _percentiles(gray, (0.5, 99.5))
    # flat: the whole range is within a few noise sigmas (pixel-to-pixel differences), or 8-bit and tiny
    step = max(1, int(math.sqrt(gray.size / 1.0e6)))
    sub = np.asarray(gray[::step, ::step], dtype=np.float64)
    noise = 1.4826 * float(np.median(np.abs(np.diff(sub, axis=1)))) / math.sqrt(2.0) if sub.shape[1] > 1 else 0.0
    too_flat = hi - lo <= 0 or hi - lo < 6.0 * noise or (gray.dtype == np.uint8 and hi - lo < 4)
    if too_flat:
        return (f"no board found: the image has almost no contrast above its pixel noise (0.5–99.5% range "
                f"{lo:.4g}–{hi:.4g}, noise about {noise:.2g}); is the board warmer or colder than its "
                "surroundings, and the lens cap off?")
    rejected = [q for f in found.values() for q in f.rejected]
    n = _n_cells(board)
    if not rejected:
        return f"no board found {which}: nothing in the image looks like a tag's square border"
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2)
    side = np.linalg.norm(rej - np.roll(rej, -1, axis=1), axis=2).mean(axis=1)
    big = side[side >= np.percentile(side, 75)]
    cell = float(np.median(big)) / n
    blur = _blur_estimate(prepared)
    if cell < 2.5:
        return (f"no board found {which}: square shapes were seen but they are too small to decode "
                f"(about {cell:.1f} px per tag cell; about 2 px per cell are needed): move closer or use "
                "the full-resolution image")
    if blur > 0.45 * cell:
        return (f"no board found {which}: square shapes were seen but the image is too blurred to read "
                f"their codes (edges about {2 * blur:.1f} px wide for {cell:.1f} px cells)")
    return (f"no board found {which}: {len(rej)} square shapes were seen but none decoded as {board.family} "
            f"with a {board.border_bits}-cell border: check the board's family and border_bits, or the image "
            "is too blurred / low in contrast")


def detect(image: np.ndarray, board: Board, *, camera: str = "auto", backend: str = "opencv",
           refine: str = "auto", polarity: str = "auto", flatten: bool | str = "auto",
           max_detect_px: int = 2600, min_detect_px: int = 600, centres: str = "auto",
           keep_duplicates: bool = False, recover: bool = True, path: str | Path | None = None,
           debug_dir: str | Path | None = None) -> Detections:
    """Detect a board's tags in one image.

    Args:
        image: (H, W) grey (uint8, uint16 or float counts) or (H, W, 3) RGB, full resolution.
        board: the board; non-AprilTag boards (chessboard, circles, charuco) are handed to
            ``rgbt.patterns.detect_pattern`` after the same thermal preprocessing.
        camera: ``"rgb"``, ``"thermal"`` or ``"auto"`` (colour → rgb; 16-bit, float or small grey →
            thermal). Thermal images get a percentile stretch and both polarities (and, with
            ``flatten="auto"``, both with and without background flattening) are tried; the better is kept.
        backend: ``"opencv"`` (``cv2.aruco.ArucoDetector``) or ``"pupil"`` (pupil-apriltags, optional).
        refine: corner refinement at full resolution: ``"auto"`` (default), ``"edges"``, ``"template"``,
            ``"subpix"``, ``"apriltag"`` (the decoder's own AprilTag refinement, at the detection scale) or
            ``"none"`` (see :func:`refine_corners`).
        polarity: ``"auto"``, ``"normal"`` (dark tags on a light plate) or ``"inverted"``.
        flatten: ``"auto"``, True or False: subtract a wide blur before stretching (uneven heating).
        max_detect_px: images whose larger side exceeds this are decoded at reduced scale (the decoder's
            size thresholds are set for that scale); corners are refined at full resolution.
        min_detect_px: smaller images are enlarged by an integer factor before decoding (160×120 → 4×).
        centres: ``"auto"`` (the template model's centre where it ran, else diagonals) or ``"diagonals"``
            (always the intersection of the refined corners' diagonals).
        keep_duplicates: keep every instance of an id seen more than once (default: keep the instances
            consistent with the main board).
        recover: look for board tags the decoder missed where their decoded neighbours say they must be;
            each is re-placed by a pattern match in a locally rectified patch, fitted with its whole-tag
            template and kept only if its code then matches (``info["recovered"]`` lists them).
        path: recorded in the result.
        debug_dir: write ``<name>.detect.png``: the preprocessed image the decoder saw, with detections
            (green), rejected candidates (red) and a summary line.

    Returns:
        :class:`Detections` in full-resolution OpenCV pixels, sorted by id; ``reason`` says why when
        nothing or little was found.
    """
    t0 = time.perf_counter()
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.size == 0:
        raise ValueError(f"{path or 'image'}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown detection backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if refine not in REFINE_METHODS:
        raise ValueError(f"unknown corner refinement {refine!r}; expected one of {', '.join(REFINE_METHODS)}")
    if polarity not in ("auto", "normal", "inverted"):
        raise ValueError(f"polarity must be 'auto', 'normal' or 'inverted', got {polarity!r}")
    cam = _resolve_camera(img, camera)
    gray = to_gray(img)
    if gray.dtype.kind == "f":
        finite = np.isfinite(gray)
        if not finite.all():
            gray = np.where(finite, gray, np.median(gray[finite]) if finite.any() else 0).astype(np.float32)
    elif gray.dtype not in (np.uint8, np.uint16):
        gray = gray.astype(np.float32)
    h, w = gray.shape
    size = (w, h)
    path_s = None if path is None else str(path)
    if board.type != "apriltag_grid":
        return _detect_points(gray, board, cam, polarity, flatten, path_s, debug_dir, t0)

    if polarity == "auto":
        pols = ["inverted", "normal"] if cam == "thermal" else ["normal", "inverted"]
    else:
        pols = [polarity]
    if flatten == "auto":
        flats = [False, True] if cam == "thermal" else [False]
    else:
        flats = [bool(flatten)]
    s0 = _detect_scale(size, max_detect_px, min_detect_px)
    allowed = set(int(i) for i in board.tag_ids)
    found: dict[str, _Found] = {p: _Found() for p in pols}
    prepared: dict[tuple[str, bool], np.ndarray] = {}
    det_images: dict[tuple[str, bool, float], np.ndarray] = {}

    def run(pol: str, flat: bool, scale: float) -> None:
        key = (pol, flat)
        if key not in prepared:
            prepared[key] = _prepare(gray, cam, pol == "inverted", flat)
        u8 = _resize(prepared[key], scale)
        if debug_dir is not None:
            det_images[(pol, flat, scale)] = u8
        raw = _decode(u8, board, backend, refine)
        f = found[pol]
        full = _to_full(raw.corners, raw.size, size)
        sane = _sane_quads(full, size)
        n_ok = 0
        for i, q, ok in zip(raw.ids, full, sane, strict=True):
            if not ok:  # a degenerate hypothesis (non-finite, absurd size, self-intersecting): never used
                f.degenerate += 1
            elif int(i) in allowed:
                f.add(int(i), q, scale)
                n_ok += 1
            else:
                f.foreign.add(int(i))
        rej = _to_full(raw.rejected, raw.size, size)
        f.rejected.extend(rej[_sane_quads(rej, size, shape=False)])  # tiny ones tell "too small"
        f.counts[f"{pol}{'+flat' if flat else ''}@{scale:.3g}"] = n_ok

    # RGB tries the inverted polarity only when the normal one finds nothing
    for pol in pols:
        for flat in flats:
            run(pol, flat, s0)
        if cam == "rgb" and polarity == "auto" and len(found[pol]):
            break
    best = max(pols, key=lambda p: len(found[p]))  # ties: the first tried

    # Retry at a finer scale when tags that should be in view are missing and are small at this scale.
    scale = s0
    for _ in range(3):
        f = found[best]
        ids_now = np.array(f.ids, np.int64)
        if len(ids_now):
            exp_ids, exp_cell = _expected_in_view(board, ids_now, np.array(f.corners), size)
            missing = ~np.isin(exp_ids, ids_now)
            need = missing.sum() >= max(2, 0.2 * len(exp_ids)) and np.median(exp_cell[missing]) * scale < 4.0
        else:
            need = True
        if scale < 1:
            finer = min(1.0, 2 * scale)
        elif cam == "thermal" and 2 * scale <= max(4.0, s0) and max(size) * 2 * scale <= 1600:
            finer = 2 * scale  # small thermal tags: enlarge (up to 4x, 1600 px) before decoding
        else:
            finer = scale
        if not need or finer == scale:
            break
        scale = finer
        for pol in ([best] if len(found[best]) else pols):
            for flat in flats:
                run(pol, flat, scale)
        best = max(pols, key=lambda p: len(found[p]))

    f = found[best]
    ids = np.array(f.ids, np.int64)
    quads = np.array(f.corners, np.float64).reshape(-1, 4, 2)
    used, n_used = np.unique(np.array(f.scale if f.scale else [s0]), return_counts=True)
    main_scale = float(used[np.argmax(n_used)])  # the scale most tags were decoded at
    info: dict[str, Any] = {
        "backend": backend, "polarity": best, "scale": round(main_scale, 4),
        "preprocess": "raw" if cam == "rgb" and gray.dtype == np.uint8 else "percentile stretch",
        "counts": {k: v for p in pols for k, v in found[p].counts.items()},
    }
    if cam == "thermal" and len(flats) > 1:
        info["flatten"] = "both"
    elif flats[0]:
        info["flatten"] = True
    dup_note = ""
    if len(ids) and not keep_duplicates and len(np.unique(ids)) < len(ids):
        keep = _resolve_duplicates(ids, quads, board)
        n_dup = int(len(ids) - len(np.unique(ids)))
        info["duplicates_dropped"] = int((~keep).sum())
        dup_note = (f"{n_dup} tag id(s) were seen more than once (a second board in view?); kept the "
                    f"{int(keep.sum())} tags consistent with the main board")
        ids, quads = ids[keep], quads[keep]
    order = np.argsort(ids, kind="stable")
    ids, quads = ids[order], quads[order]

    # full-resolution refinement
    ctrs = _centres(quads)
    if len(ids) and refine not in ("none", "apriltag"):
        quads, ctrs, rinfo = refine_corners(gray, quads, ids, board, method=refine, dark_tags=(best == "normal"))
        info["refine"] = rinfo
        if centres == "diagonals":
            ctrs = _centres(quads)
    else:
        info["refine"] = {"methods": {refine: int(len(ids))}} if len(ids) else {}
    if recover and len(ids) >= 2 and refine not in ("none", "apriltag", "subpix"):
        blur = float(info["refine"].get("blur_px", 1.0) or 1.0)
        r_ids, r_c, r_ctr = _recover_missing(gray, board, ids, quads, best == "normal", blur, size, f.rejected)
        if len(r_ids):
            info["recovered"] = r_ids.tolist()
            ids = np.concatenate([ids, r_ids])
            quads = np.concatenate([quads, r_c])
            ctrs = np.concatenate([ctrs, _centres(r_c) if centres == "diagonals" else r_ctr])
            order = np.argsort(ids, kind="stable")
            ids, quads, ctrs = ids[order], quads[order], ctrs[order]

    # last guard: nothing degenerate leaves detect(), whatever a refinement or a prediction produced
    sane = _sane_quads(quads, size) & np.isfinite(ctrs).all(axis=1)
    n_degenerate = f.degenerate + int((~sane).sum())
    if n_degenerate:
        info["degenerate_dropped"] = n_degenerate
        ids, quads, ctrs = ids[sane], quads[sane], ctrs[sane]
    if len(ids):
        # pixels per tag cell (shortest side): small tags carry larger corner errors; weight by it if needed
        info["cell_px"] = np.round(np.linalg.norm(quads - np.roll(quads, -1, axis=1), axis=2).min(axis=1)
                                   / _n_cells(board), 2).tolist()
    reason = ""
    if len(ids) == 0:
        reason = _explain_none(found, board, cam, gray, prepared[(pols[0], flats[0])], pols)
    else:
        exp_ids, exp_cell = _expected_in_view(board, ids, quads, size)
        missing = ~np.isin(exp_ids, ids)
        info["expected_in_view"] = int(len(exp_ids))
        if missing.sum() >= max(2, 0.2 * len(exp_ids)):
            cell = float(np.median(exp_cell[missing]))
            blur = float(info["refine"].get("blur_px", 0.0) or 0.0)
            why = (f"the missing tags are small (about {cell:.1f} px per cell)" if cell < 3.0 else
                   f"the image is blurred (edge sigma about {blur:.1f} px for {cell:.1f} px cells)"
                   if blur > 0.35 * cell else "the missing tags may be occluded, overexposed, unevenly lit or "
                   "out of focus")
            reason = f"found {len(ids)} of the about {len(exp_ids)} tags that should be in view; {why}"
        if dup_note:
            reason = f"{reason}; {dup_note}" if reason else dup_note
        if cam == "rgb" and best == "inverted":
            note = "tags were found only with inverted polarity (light tags on a dark plate)"
            reason = f"{reason}; {note}" if reason else note
    info["time_s"] = round(time.perf_counter() - t0, 4)
    det = Detections(ids, quads, ctrs, size, path=path_s, camera=cam, reason=reason, info=info)
    if debug_dir is not None:
        shown = det_images.get((best, flats[0], main_scale))
        if shown is None:
            shown = next(iter(det_images.values()))
        _write_debug(debug_dir, det, shown, [q for p in pols for q in found[p].rejected])
    return det


def _detect_points(gray: np.ndarray, board: Board, cam: str, polarity: str, flatten: bool | str,
                   path: str | None, debug_dir: str | Path | None, t0: float) -> Detections:
    """Chessboards, circle grids and ChArUco boards: shared preprocessing, detection in rgbt.patterns."""
    from rgbt.patterns import detect_pattern

    h, w = gray.shape
    if board.type == "charuco":
        expected = (board.rows - 1) * (board.cols - 1)
    else:
        expected = board.rows * board.cols
    pols = ["normal", "inverted"] if polarity == "auto" else [polarity]
    if flatten == "auto":
        flats = [True, False] if cam == "thermal" else [False]
    else:
        flats = [bool(flatten)]
    best: Detections | None = None
    best_key = (pols[0], flats[0])
    best_img = None
    counts: dict[str, int] = {}
    # A chessboard reads the same in both polarities and detect_pattern handles the circles' and ChArUco
    # markers' own polarity, so the inverted image is only a last resort when nothing was found.
    for pol in pols:
        if best is not None and len(best):
            break
        for flat in flats:
            u8 = _prepare(gray, cam, pol == "inverted", flat)
            d = detect_pattern(u8, board)
            counts[f"{pol}{'+flat' if flat else ''}"] = len(d)
            if best is None or len(d) > len(best):
                best, best_key, best_img = d, (pol, flat), u8
            if len(best) >= expected:
                break
    assert best is not None
    info = dict(best.info)
    info.update({"polarity": best_key[0], "flatten": best_key[1], "counts": counts, "scale": 1.0,
                 "preprocess": "percentile stretch" if cam == "thermal" else "grey"})
    reason = best.reason
    if len(best) == 0 and not reason:
        which = "in either polarity" if len(pols) > 1 else f"({pols[0]} polarity)"
        reason = f"no {board.type} board ({board.rows}x{board.cols}) found {which}"
    info["time_s"] = round(time.perf_counter() - t0, 4)
    det = replace(best, image_size=(w, h), path=path, camera=cam, reason=reason, info=info)
    if debug_dir is not None and best_img is not None:
        _write_debug(debug_dir, det, best_img, [])
    return det


# ================================================================================================ files
# Colour images up to this size may be false-colour thermal frames (palette images, R-JPEG previews).
_MAX_PALETTE_PX = 1280


def read_for_detection(path: str | Path, camera: str = "auto") -> tuple[np.ndarray, str, dict[str, Any]]:
    """Read an image the way detection wants it; returns ``(image, camera, thermal_info)``.

    Thermal files go through :func:`rgbt.io.read_thermal`: raw counts from DJI/FLIR R-JPEGs and the
    palette scalar of false-colour images (their luminance is not monotonic in temperature). With
    ``camera="auto"`` a small colour image is taken as thermal only when its colours follow one
    palette curve; anything else is read as it is stored (:func:`rgbt.io.read_image`).
    """
    from rgbt.io import read_thermal

    if camera == "thermal":
        arr, info = read_thermal(path, "auto")
        return arr, "thermal", info
    img = read_image(path)
    if camera == "auto" and img.ndim == 3 and max(img.shape[:2]) <= _MAX_PALETTE_PX \
            and _resolve_camera(img, "auto") == "rgb":
        arr, info = read_thermal(path, "auto")
        if info.get("source") in ("palette", "dji_rjpeg", "flir_rjpeg"):
            return arr, "thermal", info
    return img, camera, {}


def detect_file(path: str | Path, board: Board, **kwargs: Any) -> Detections:
    """Read an image (:func:`read_for_detection`: bit depth kept, thermal palettes and R-JPEGs decoded
    to their scalar) and :func:`detect` in it.

    Raises:
        ImageReadError: the file is missing or cannot be decoded (the message names it).
    """
    img, camera, tinfo = read_for_detection(path, kwargs.pop("camera", "auto"))
    det = detect(img, board, path=str(path), camera=camera, **kwargs)
    if tinfo:
        det.info["thermal_source"] = {k: tinfo[k] for k in ("source", "palette", "units") if k in tinfo}
    return det


def image_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Expand folders to the image files inside them (sorted); files are kept as given."""
    out: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out.extend(sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES))
        else:
            out.append(p)
    return out


def detect_files(paths: Iterable[str | Path], board: Board, *, progress: bool = True,
                 **kwargs: Any) -> tuple[list[Detections], list[tuple[str, str]]]:
    """Detect in many images; unreadable ones are skipped and reported, not fatal.

    Args:
        paths: image files (folders are expanded to the images inside them).
        board: the board.
        progress: show a tqdm progress bar (on stderr).
        **kwargs: passed to :func:`detect`.

    Returns:
        ``(detections, failures)``: one :class:`Detections` per readable image, in order, and
        ``(path, message)`` for each image that could not be read.
    """
    from tqdm import tqdm

    files = image_paths(paths)
    dets: list[Detections] = []
    bad: list[tuple[str, str]] = []
    for p in tqdm(files, desc="detecting tags", unit="image", disable=not progress, leave=False):
        try:
            dets.append(detect_file(p, board, **kwargs))
        except ImageReadError as e:
            bad.append((str(p), str(e)))
    return dets, bad


# ================================================================================================ debug
def draw_detections(image: np.ndarray, det: Detections, *, scale: float | None = None,
                    rejected: Sequence[np.ndarray] = ()) -> np.ndarray:
    """A BGR uint8 picture of ``image`` with the detections drawn (for ``cv2.imwrite``).

    ``image`` may be the full-resolution input or a resized copy (``scale`` = its size / the full size,
    inferred from the shapes when omitted). Detected tags: green outline, red TL corner, id in yellow;
    rejected candidates: thin red; point targets: green dots with their index.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = normalize_to_uint8(img)
    canvas = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    hh, ww = canvas.shape[:2]
    det_size = (ww, hh)
    if scale is not None:
        det_size = (max(1, round(det.image_size[0] * scale)), max(1, round(det.image_size[1] * scale)))
    lw = max(1, round(max(hh, ww) / 900))
    sh = 4  # fixed-point bits for sub-pixel drawing

    def pts(a: np.ndarray) -> np.ndarray:
        q = _to_det(np.asarray(a, float), det_size, det.image_size)
        return np.round(q * (1 << sh)).astype(np.int32)

    for q in rejected:
        cv2.polylines(canvas, [pts(q).reshape(-1, 1, 2)], True, (0, 0, 255), 1, cv2.LINE_AA, sh)
    if det.is_points:
        for i, c in zip(det.ids, det.centres, strict=True):
            p = pts(c[None])[0]
            cv2.circle(canvas, tuple(int(v) for v in p), 3 << sh, (0, 255, 0), lw, cv2.LINE_AA, sh)
            cv2.putText(canvas, str(int(i)), tuple(int(v) >> sh for v in p), cv2.FONT_HERSHEY_SIMPLEX,
                        0.3 * lw, (0, 255, 255), 1, cv2.LINE_AA)
    else:
        for i, q, c in zip(det.ids, det.corners, det.centres, strict=True):
            qq = pts(q)
            cv2.polylines(canvas, [qq.reshape(-1, 1, 2)], True, (0, 255, 0), lw, cv2.LINE_AA, sh)
            cv2.circle(canvas, tuple(int(v) for v in qq[0]), 3 << sh, (0, 0, 255), -1, cv2.LINE_AA, sh)
            cc = pts(c[None])[0] >> sh
            cv2.putText(canvas, str(int(i)), (int(cc[0]) - 6 * lw, int(cc[1]) + 4 * lw), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4 * lw, (0, 255, 255), lw, cv2.LINE_AA)
    cv2.putText(canvas, det.summary()[:160], (5, 15 * lw), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * lw, (255, 255, 0),
                lw, cv2.LINE_AA)
    return canvas


def _write_debug(debug_dir: str | Path, det: Detections, shown: np.ndarray, rejected: list[np.ndarray]) -> Path:
    out = Path(debug_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(det.path).stem if det.path else "image"
    target = out / f"{name}.detect.png"
    cv2.imwrite(str(target), draw_detections(shown, det, rejected=rejected))
    return target
