"""Detection on image files: reading them the way detection wants (bit depth kept, thermal palettes and
R-JPEGs decoded to their scalar), one file, many files and folders (unreadable ones reported, not fatal)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rgbt.board import Board
from rgbt.detect.detector import detect
from rgbt.detect.preprocess import resolve_camera
from rgbt.detect.result import Detections
from rgbt.io import ImageReadError, read_image, read_thermal
from rgbt.utils import list_images

__all__ = ["detect_file", "detect_files", "image_paths", "read_for_detection"]

# Colour images up to this size may be false-colour thermal frames (palette images, R-JPEG previews).
_MAX_PALETTE_PX = 1280


def read_for_detection(path: str | Path, camera: str = "auto") -> tuple[np.ndarray, str, dict[str, Any]]:
    """Read an image the way detection wants it; returns ``(image, camera, thermal_info)``.

    Thermal files go through :func:`rgbt.io.read_thermal`: raw counts from DJI/FLIR R-JPEGs and the
    palette scalar of false-colour images (their luminance is not monotonic in temperature). With
    ``camera="auto"`` a small colour image is taken as thermal only when its colours follow one
    palette curve; anything else is read as it is stored (:func:`rgbt.io.read_image`).
    """
    if camera == "thermal":
        arr, info = read_thermal(path, "auto")
        return arr, "thermal", info
    img = read_image(path)
    if camera == "auto" and img.ndim == 3 and max(img.shape[:2]) <= _MAX_PALETTE_PX \
            and resolve_camera(img, "auto") == "rgb":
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
    """Expand folders to the image files inside them (sorted; ``rgbt.utils.list_images``: hidden files
    skipped); files are kept as given."""
    out: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out.extend(list_images(p))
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
    files = image_paths(paths)
    dets: list[Detections] = []
    bad: list[tuple[str, str]] = []
    for p in tqdm(files, desc="detecting tags", unit="image", disable=not progress, leave=False):
        try:
            dets.append(detect_file(p, board, **kwargs))
        except ImageReadError as e:
            bad.append((str(p), str(e)))
    return dets, bad
