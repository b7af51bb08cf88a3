"""Plain-words reasons: why nothing or little was found in an image (contrast, size, blur, wrong board)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board
from rgbt.detect.duplicates import Found
from rgbt.detect.recovery import expected_in_view
from rgbt.detect.tags import n_cells
from rgbt.utils import percentiles

__all__ = ["blur_estimate", "explain_found", "explain_none", "image_quality", "quality_words"]

def blur_estimate(u8: np.ndarray) -> float:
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


def explain_none(found: dict[str, Found], board: Board, camera: str, gray: np.ndarray,
                 prepared: np.ndarray, polarities: list[str]) -> str:
    """Why no tag was found, in plain words: foreign ids, no contrast, no squares, too small, blurred, wrong family."""
    foreign = sorted(set().union(*(f.foreign for f in found.values())))
    which = "in either polarity" if len(polarities) > 1 else f"({polarities[0]} polarity)"
    if foreign:
        shown = ", ".join(map(str, foreign[:8])) + (", ..." if len(foreign) > 8 else "")
        return (f"no tag of this board found {which}, but tags {shown} were decoded: they are not on this "
                f"board (ids {_id_range(board)}); wrong board file, first_id or family?")
    lo, hi = percentiles(gray, (0.5, 99.5))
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
    n = n_cells(board)
    if not rejected:
        return f"no board found {which}: nothing in the image looks like a tag's square border"
    rej = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2)
    side = np.linalg.norm(rej - np.roll(rej, -1, axis=1), axis=2).mean(axis=1)
    big = side[side >= np.percentile(side, 75)]
    cell = float(np.median(big)) / n
    blur = blur_estimate(prepared)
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


def explain_found(board: Board, ids: np.ndarray, quads: np.ndarray, size: tuple[int, int], info: dict[str, Any],
                  dup_note: str, cam: str, polarity: str) -> str:
    """Why fewer tags were found than should be in view (``""`` when all were), with the notes on duplicate
    ids and on RGB tags found only inverted. Records ``info["expected_in_view"]``."""
    reason = ""
    exp_ids, exp_cell = expected_in_view(board, ids, quads, size)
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
    if cam == "rgb" and polarity == "inverted":
        note = "tags were found only with inverted polarity (light tags on a dark plate)"
        reason = f"{reason}; {note}" if reason else note
    return reason


# ------------------------------------------------------------------------------------------- point targets
def image_quality(gray: np.ndarray) -> dict[str, float]:
    """Contrast (1–99 % range, grey levels) and sharpness (Laplacian spread per grey level) of a grey image."""
    lo, hi = np.percentile(gray[:: max(1, gray.shape[0] // 300), :: max(1, gray.shape[1] // 300)], (1, 99))
    lap = cv2.Laplacian(gray, cv2.CV_32F)
    sharp = float(np.std(lap)) / max(float(hi - lo), 1.0)
    return {"contrast": float(hi - lo), "sharpness": sharp}


def quality_words(q: dict[str, float]) -> str:
    """Plain words for poor contrast or blur in :func:`image_quality`'s numbers; ``""`` when neither."""
    bits = []
    if q["contrast"] < 20:
        bits.append(f"very low contrast (1–99 % range {q['contrast']:.0f} grey levels)")
    if q["sharpness"] < 0.02:
        bits.append("the image looks blurred")
    return "; ".join(bits)
