"""The dispatcher: :func:`detect` finds a board's tags (or a point target's keypoints) in one image.

Decoding runs at a detection scale chosen from the image (reduced for very large RGB frames, whose decoder
size thresholds are set for that scale; enlarged for tiny thermal sensors; retried finer when tags that
should be in view are missing), over preprocessing variants (thermal: both polarities, with and without
flattening; the better polarity is kept). Corners are then refined at full resolution, missed tags
recovered from their neighbours, degenerate hypotheses dropped, and the result explained in plain words.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.board import Board
from rgbt.detect.backends import BACKENDS, decode
from rgbt.detect.debug import write_debug
from rgbt.detect.duplicates import Found, resolve_duplicates
from rgbt.detect.explain import explain_found, explain_none
from rgbt.detect.geometry import resize_image, sane_quads, to_full
from rgbt.detect.points.find import detect_pattern
from rgbt.detect.preprocess import prepare, resolve_camera, to_gray
from rgbt.detect.recovery import expected_in_view, recover_missing
from rgbt.detect.refine import REFINE_METHODS, refine_corners
from rgbt.detect.result import Detections, quad_centres
from rgbt.detect.tags import n_cells
from rgbt.errors import DetectionError

__all__ = ["detect", "detect_points", "detect_scale"]

_MAX_DETECT_UPSCALE = 4  # enlargement of a small image before decoding (a hard bound, like rgbt.detect.geometry's)


def detect(image: np.ndarray, board: Board, *, camera: str = "auto", backend: str = "opencv",
           refine: str = "auto", polarity: str = "auto", flatten: bool | str = "auto",
           max_detect_px: int = 2600, min_detect_px: int = 600, centres: str = "auto",
           keep_duplicates: bool = False, recover: bool = True, path: str | Path | None = None,
           debug_dir: str | Path | None = None) -> Detections:
    """Detect a board's tags in one image.

    Args:
        image: (H, W) grey (uint8, uint16 or float counts) or (H, W, 3) RGB, full resolution.
        board: the board; non-AprilTag boards (chessboard, circles, charuco) are handed to
            ``rgbt.detect.points.detect_pattern`` after the same thermal preprocessing.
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
    cam, gray = _checked_input(image, camera, backend, refine, polarity, path)
    h, w = gray.shape
    size = (w, h)
    path_s = None if path is None else str(path)
    if board.type != "apriltag_grid":
        return detect_points(gray, board, cam, polarity, flatten, path_s, debug_dir, t0)

    pols, flats = _variants(cam, polarity, flatten)
    s0 = detect_scale(size, max_detect_px, min_detect_px)
    search = _TagSearch(gray, board, cam, backend, refine, pols, flats, keep_images=debug_dir is not None)
    best = search.search(polarity, s0)
    f = search.found[best]
    ids, quads, main_scale = search.merged(best, s0)
    info: dict[str, Any] = {
        "backend": backend, "polarity": best, "scale": round(main_scale, 4),
        "preprocess": "raw" if cam == "rgb" and gray.dtype == np.uint8 else "percentile stretch",
        "counts": {k: v for p in pols for k, v in search.found[p].counts.items()},
    }
    if f.foreign:  # decoded ids the board file does not have: evidence for a wrong board file
        info["foreign_ids"] = sorted(f.foreign)
    if cam == "thermal" and len(flats) > 1:
        info["flatten"] = "both"
    elif flats[0]:
        info["flatten"] = True
    ids, quads, dup_note = _drop_duplicates(ids, quads, board, keep_duplicates, info)
    order = np.argsort(ids, kind="stable")
    ids, quads = ids[order], quads[order]
    ids, quads, ctrs = _refine_and_recover(gray, board, ids, quads, info, refine=refine, centres=centres,
                                           recover=recover, dark_tags=best == "normal", rejected=f.rejected)
    ids, quads, ctrs = _drop_degenerate(ids, quads, ctrs, board, size, f.degenerate, info)
    if len(ids) == 0:
        reason = explain_none(search.found, board, cam, gray, search.prepared[(pols[0], flats[0])], pols)
    else:
        reason = explain_found(board, ids, quads, size, info, dup_note, cam, best)
    info["time_s"] = round(time.perf_counter() - t0, 4)
    det = Detections(ids, quads, ctrs, size, path=path_s, camera=cam, reason=reason, info=info)
    if debug_dir is not None:
        shown = search.det_images.get((best, flats[0], main_scale))
        if shown is None:
            shown = next(iter(search.det_images.values()))
        write_debug(debug_dir, det, shown, [q for p in pols for q in search.found[p].rejected])
    return det


def _checked_input(image: np.ndarray, camera: str, backend: str, refine: str, polarity: str,
                   path: str | Path | None) -> tuple[str, np.ndarray]:
    """The camera (``"rgb"`` / ``"thermal"``) and the (H, W) grey image detection works on (uint8, uint16 or
    float32 with non-finite pixels replaced by the median); settings checked first."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.size == 0:
        raise DetectionError(f"{path or 'image'}: expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if backend not in BACKENDS:
        raise DetectionError(f"unknown detection backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if refine not in REFINE_METHODS:
        raise DetectionError(f"unknown corner refinement {refine!r}; expected one of {', '.join(REFINE_METHODS)}")
    if polarity not in ("auto", "normal", "inverted"):
        raise DetectionError(f"polarity must be 'auto', 'normal' or 'inverted', got {polarity!r}")
    cam = resolve_camera(img, camera)
    gray = to_gray(img)
    if gray.dtype.kind == "f":
        finite = np.isfinite(gray)
        if not finite.all():
            gray = np.where(finite, gray, np.median(gray[finite]) if finite.any() else 0).astype(np.float32)
    elif gray.dtype not in (np.uint8, np.uint16):
        gray = gray.astype(np.float32)
    return cam, gray


def _variants(cam: str, polarity: str, flatten: bool | str) -> tuple[list[str], list[bool]]:
    """Polarities and flattening settings to decode with, in the order they are tried."""
    if polarity == "auto":
        pols = ["inverted", "normal"] if cam == "thermal" else ["normal", "inverted"]
    else:
        pols = [polarity]
    if flatten == "auto":
        flats = [False, True] if cam == "thermal" else [False]
    else:
        flats = [bool(flatten)]
    return pols, flats


def detect_scale(size: tuple[int, int], max_detect_px: int, min_detect_px: int) -> float:
    """Detection scale for an image of ``size`` = (w, h): reduced above ``max_detect_px``, enlarged by an
    integer factor (at most 4x, never beyond ``max_detect_px``) below ``min_detect_px``."""
    m = max(size)
    if m > max_detect_px:
        return max_detect_px / m
    if m < min_detect_px:
        # never enlarged beyond max_detect_px (whatever min_detect_px asks for), nor more than 4x
        up = min(_MAX_DETECT_UPSCALE, math.ceil(min_detect_px / m), max(1, int(max_detect_px // m)))
        return float(max(1, up))
    return 1.0


class _TagSearch:
    """Decoding over preprocessing variants (polarity, flattening) and scales; decodes merged per polarity.

    ``found[polarity]`` holds the tags decoded in that polarity (full-resolution corners), ``prepared`` the
    full-resolution uint8 image of each (polarity, flatten) variant, ``det_images`` (with ``keep_images``)
    each image the decoder saw, by (polarity, flatten, scale).
    """

    def __init__(self, gray: np.ndarray, board: Board, cam: str, backend: str, refine: str, pols: list[str],
                 flats: list[bool], keep_images: bool) -> None:
        self.gray, self.board, self.cam, self.backend, self.refine = gray, board, cam, backend, refine
        self.pols, self.flats, self.keep_images = pols, flats, keep_images
        self.size = (gray.shape[1], gray.shape[0])
        self.allowed = set(int(i) for i in board.tag_ids)
        self.found: dict[str, Found] = {p: Found() for p in pols}
        self.prepared: dict[tuple[str, bool], np.ndarray] = {}
        self.det_images: dict[tuple[str, bool, float], np.ndarray] = {}

    def run(self, pol: str, flat: bool, scale: float) -> None:
        """Decode one variant at one scale and merge what it found into ``found[pol]``."""
        size = self.size
        key = (pol, flat)
        if key not in self.prepared:
            self.prepared[key] = prepare(self.gray, self.cam, pol == "inverted", flat)
        u8 = resize_image(self.prepared[key], scale)
        if self.keep_images:
            self.det_images[(pol, flat, scale)] = u8
        raw = decode(u8, self.board, self.backend, self.refine)
        f = self.found[pol]
        full = to_full(raw.corners, raw.size, size)
        sane = sane_quads(full, size)
        n_ok = 0
        for i, q, ok in zip(raw.ids, full, sane, strict=True):
            if not ok:  # a degenerate hypothesis (non-finite, absurd size, self-intersecting): never used
                f.degenerate += 1
            elif int(i) in self.allowed:
                f.add(int(i), q, scale)
                n_ok += 1
            else:
                f.foreign.add(int(i))
        rej = to_full(raw.rejected, raw.size, size)
        f.rejected.extend(rej[sane_quads(rej, size, shape=False)])  # tiny ones tell "too small"
        f.counts[f"{pol}{'+flat' if flat else ''}@{scale:.3g}"] = n_ok

    def best(self) -> str:
        """The polarity that found the most tags (ties: the first tried)."""
        return max(self.pols, key=lambda p: len(self.found[p]))

    def search(self, polarity: str, s0: float) -> str:
        """Decode every variant at ``s0``, then finer while tags that should be in view are missing and small;
        returns the polarity kept."""
        # RGB tries the inverted polarity only when the normal one finds nothing
        for pol in self.pols:
            for flat in self.flats:
                self.run(pol, flat, s0)
            if self.cam == "rgb" and polarity == "auto" and len(self.found[pol]):
                break
        best = self.best()
        # Retry at a finer scale when tags that should be in view are missing and are small at this scale.
        scale = s0
        for _ in range(3):
            finer = self._finer(best, scale, s0)
            if finer is None:
                break
            scale = finer
            for pol in ([best] if len(self.found[best]) else self.pols):
                for flat in self.flats:
                    self.run(pol, flat, scale)
            best = self.best()
        return best

    def _finer(self, best: str, scale: float, s0: float) -> float | None:
        """The next finer detection scale when one is needed and possible, else None."""
        f = self.found[best]
        size = self.size
        ids_now = np.array(f.ids, np.int64)
        if len(ids_now):
            exp_ids, exp_cell = expected_in_view(self.board, ids_now, np.array(f.corners), size)
            missing = ~np.isin(exp_ids, ids_now)
            need = missing.sum() >= max(2, 0.2 * len(exp_ids)) and np.median(exp_cell[missing]) * scale < 4.0
        else:
            need = True
        if scale < 1:
            finer = min(1.0, 2 * scale)
        elif self.cam == "thermal" and 2 * scale <= max(4.0, s0) and max(size) * 2 * scale <= 1600:
            finer = 2 * scale  # small thermal tags: enlarge (up to 4x, 1600 px) before decoding
        else:
            finer = scale
        if not need or finer == scale:
            return None
        return finer

    def merged(self, best: str, s0: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Ids (N,) and full-resolution quads (N, 4, 2) of polarity ``best``, and the scale most were decoded at."""
        f = self.found[best]
        ids = np.array(f.ids, np.int64)
        quads = np.array(f.corners, np.float64).reshape(-1, 4, 2)
        used, n_used = np.unique(np.array(f.scale if f.scale else [s0]), return_counts=True)
        return ids, quads, float(used[np.argmax(n_used)])  # the scale most tags were decoded at


def _drop_duplicates(ids: np.ndarray, quads: np.ndarray, board: Board, keep_duplicates: bool,
                     info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, str]:
    """Ids seen more than once resolved to the main board (unless ``keep_duplicates``), and a note on it."""
    dup_note = ""
    if len(ids) and not keep_duplicates and len(np.unique(ids)) < len(ids):
        keep = resolve_duplicates(ids, quads, board)
        n_dup = int(len(ids) - len(np.unique(ids)))
        info["duplicates_dropped"] = int((~keep).sum())
        dup_note = (f"{n_dup} tag id(s) were seen more than once (a second board in view?); kept the "
                    f"{int(keep.sum())} tags consistent with the main board")
        ids, quads = ids[keep], quads[keep]
    return ids, quads, dup_note


def _refine_and_recover(gray: np.ndarray, board: Board, ids: np.ndarray, quads: np.ndarray, info: dict[str, Any],
                        *, refine: str, centres: str, recover: bool, dark_tags: bool, rejected: list[np.ndarray]
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full-resolution refinement of the decoded tags, then recovery of missed ones; (ids, quads, centres)
    sorted by id. Records ``info["refine"]`` and ``info["recovered"]``."""
    size = (gray.shape[1], gray.shape[0])
    ctrs = quad_centres(quads)
    if len(ids) and refine not in ("none", "apriltag"):
        quads, ctrs, rinfo = refine_corners(gray, quads, ids, board, method=refine, dark_tags=dark_tags)
        info["refine"] = rinfo
        if centres == "diagonals":
            ctrs = quad_centres(quads)
    else:
        info["refine"] = {"methods": {refine: int(len(ids))}} if len(ids) else {}
    if recover and len(ids) >= 2 and refine not in ("none", "apriltag", "subpix"):
        blur = float(info["refine"].get("blur_px", 1.0) or 1.0)
        r_ids, r_c, r_ctr = recover_missing(gray, board, ids, quads, dark_tags, blur, size, rejected)
        if len(r_ids):
            info["recovered"] = r_ids.tolist()
            ids = np.concatenate([ids, r_ids])
            quads = np.concatenate([quads, r_c])
            ctrs = np.concatenate([ctrs, quad_centres(r_c) if centres == "diagonals" else r_ctr])
            order = np.argsort(ids, kind="stable")
            ids, quads, ctrs = ids[order], quads[order], ctrs[order]
    return ids, quads, ctrs


def _drop_degenerate(ids: np.ndarray, quads: np.ndarray, ctrs: np.ndarray, board: Board, size: tuple[int, int],
                     n_decoded: int, info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The last guard: nothing degenerate leaves :func:`detect`, whatever a refinement or a prediction
    produced (``n_decoded``: degenerate decodes already dropped). Records ``info["degenerate_dropped"]``
    and ``info["cell_px"]``."""
    sane = sane_quads(quads, size) & np.isfinite(ctrs).all(axis=1)
    n_degenerate = n_decoded + int((~sane).sum())
    if n_degenerate:
        info["degenerate_dropped"] = n_degenerate
        ids, quads, ctrs = ids[sane], quads[sane], ctrs[sane]
    if len(ids):
        # pixels per tag cell (shortest side): small tags carry larger corner errors; weight by it if needed
        info["cell_px"] = np.round(np.linalg.norm(quads - np.roll(quads, -1, axis=1), axis=2).min(axis=1)
                                   / n_cells(board), 2).tolist()
    return ids, quads, ctrs


def detect_points(gray: np.ndarray, board: Board, cam: str, polarity: str, flatten: bool | str,
                  path: str | None, debug_dir: str | Path | None, t0: float) -> Detections:
    """Chessboards, circle grids and ChArUco boards: shared preprocessing, detection in rgbt.detect.points."""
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
            u8 = prepare(gray, cam, pol == "inverted", flat)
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
        write_debug(debug_dir, det, best_img, [])
    return det
