"""Thermal image files as the most faithful scalar array they hold: raw counts, grey levels or palette positions.

Thermal cameras hand their data over in several shapes: 8-bit grey (already tone-mapped by the camera),
16-bit grey PGM/PNG/TIFF (raw counts), float TIFF, radiometric JPEGs (:mod:`rgbt.io.radiometric`) and
false-colour images (:mod:`rgbt.io.palettes`). ``read_thermal(path, mode)`` picks among these and says in
its ``info`` dict what it did.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.errors import ImageReadError, PaletteError
from rgbt.io.budget import check_pixel_budget
from rgbt.io.images import decode_image, read_file_bytes
from rgbt.io.palettes import OFF_PALETTE_TOL, palette_to_scalar
from rgbt.io.radiometric import radiometric_from_bytes

__all__ = ["THERMAL_MODES", "read_thermal"]

THERMAL_MODES = ("auto", "raw", "palette", "grey")


def _pnm_maxval(data: bytes) -> int | None:
    """The maxval of a PGM header (P2/P5), or None for any other file."""
    if data[:2] not in (b"P2", b"P5"):
        return None
    tokens: list[bytes] = []
    for line in data[:512].split(b"\n"):
        line = line.split(b"#", 1)[0]
        tokens += line.split()
        if len(tokens) >= 4:
            break
    try:
        return int(tokens[3])
    except (IndexError, ValueError):
        return None


def _is_grey_rgb(rgb: np.ndarray) -> bool:
    """True when an RGB image is grey saved as colour (channels equal up to JPEG noise)."""
    sub = rgb[:: max(1, rgb.shape[0] // 256), :: max(1, rgb.shape[1] // 256)].astype(np.int16)
    spread = sub.max(axis=2) - sub.min(axis=2)
    return float(np.percentile(spread, 99)) <= 6.0


def _stats(a: np.ndarray) -> dict[str, Any]:
    """Observed min and max (finite values only; None for an all-NaN image), as JSON numbers."""
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
    if finite.size == 0:
        return {"min": None, "max": None}
    lo, hi = finite.min(), finite.max()
    cast = float if a.dtype.kind == "f" else int
    return {"min": cast(lo), "max": cast(hi)}


def read_thermal(
    path: str | Path, mode: str = "auto", *, palette: str | np.ndarray = "auto", max_pixels: float | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """Read a thermal image as the most faithful scalar (H, W) array the file holds.

    Modes:
        - ``"auto"``: raw counts from a radiometric JPEG (DJI APP3, FLIR APP1) when present; else a
          grey file as stored (uint8, uint16 or float); else a false-colour image through its palette
          (float32 in [0, 1]); a grey image saved as RGB is returned as uint8 grey.
        - ``"raw"``: raw counts only: a radiometric JPEG's raw array, or a 16-bit / float grey file.
          Raises for 8-bit and false-colour files, which hold no raw counts.
        - ``"palette"``: the palette scalar of a colour image (float32 in [0, 1]); a grey image is read
          as white-hot, i.e. grey / max of its dtype.
        - ``"grey"``: what the file shows as grey: grey files as stored, colour files as luminance
          (uint8). For an R-JPEG that is the visible (palette) picture, not the raw counts.

    Args:
        path: image file.
        mode: one of "auto", "raw", "palette", "grey".
        palette: for colour images, a palette name, "auto", "inferred" or an (L, 3) curve (see
            ``palette_to_scalar``).
        max_pixels: the pixel limit (default 250 MP, see :func:`rgbt.io.max_image_pixels`), checked on the
            file's header and on an embedded raw image before anything is decoded.

    Returns:
        ``(array, info)``. ``info`` (JSON-friendly) holds ``path``, ``mode``, ``source`` ("dji_rjpeg",
        "flir_rjpeg", "grey", "palette", "luminance"), ``dtype``, ``shape`` [H, W], ``units`` ("raw
        counts", "grey levels", "palette position 0..1"), ``value_range`` (the nominal range to scale
        by: [0, 255], [0, maxval], [0, 1], or the observed [min, max] for raw counts and floats),
        ``min``/``max`` observed, and per source: ``camera``, ``palette``, ``residual_median``,
        ``off_palette_fraction``, ``maxval`` (PGM), ``visible_size`` (R-JPEG).

    Raises:
        ImageBudgetError: the file claims more pixels than the limit, or more than its data can fill.
        ImageReadError: missing/undecodable file, or ``mode="raw"`` on a file without raw counts.
        ValueError: unknown mode or palette.
        PaletteError: a colour image whose palette cannot be inferred (fewer than two colours).
    """
    if mode not in THERMAL_MODES:
        raise ValueError(f"unknown thermal read mode {mode!r}; expected one of {', '.join(THERMAL_MODES)}")
    p = Path(path)
    check_pixel_budget(p, max_pixels)  # from the header on disk, before the file is read whole
    data = read_file_bytes(p)
    info: dict[str, Any] = {"path": str(p), "mode": mode}

    if mode in ("auto", "raw"):
        rad = radiometric_from_bytes(data, p, max_pixels=max_pixels)
        if rad is not None:
            raw, extra = rad
            info.update(extra)
            info.update(units="raw counts", dtype=str(raw.dtype), shape=list(raw.shape), **_stats(raw))
            info["value_range"] = [info["min"], info["max"]]
            return raw, info

    img = decode_image(data, p, max_pixels=max_pixels)
    maxval = _pnm_maxval(data)
    if maxval is not None:
        info["maxval"] = maxval
    if img.ndim == 3 and _is_grey_rgb(img):
        img = np.ascontiguousarray(img[..., 1])
        info["stored_as"] = "rgb"
    if img.ndim == 2:
        return _grey_thermal(img, mode, maxval, info, p)
    return _colour_thermal(img, mode, palette, info, p)


def _grey_thermal(img: np.ndarray, mode: str, maxval: int | None, info: dict[str, Any],
                  p: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """:func:`read_thermal` of a decoded grey (H, W) image; fills ``info`` in place."""
    if mode == "raw" and img.dtype == np.uint8:
        raise ImageReadError(
            f"{p}: 8-bit grey image, no raw counts in it (read it with mode='grey' or 'auto')"
        )
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * 255
    if mode == "palette":
        full = float(maxval or (np.iinfo(img.dtype).max if img.dtype.kind in "ui" else 1.0))
        out = (img.astype(np.float32) / full).astype(np.float32)
        info.update(source="palette", palette="white_hot", units="palette position 0..1",
                    value_range=[0.0, 1.0])
    else:
        out = img
        if img.dtype == np.uint8:
            info.update(source="grey", units="grey levels", value_range=[0, 255])
        elif img.dtype.kind in "ui":
            info.update(source="grey", units="raw counts")
        else:
            info.update(source="grey", units="float values")
    info.update(dtype=str(out.dtype), shape=list(out.shape), **_stats(out))
    if "value_range" not in info:
        info["value_range"] = [0, maxval] if maxval else [info["min"], info["max"]]
    return out, info


def _colour_thermal(img: np.ndarray, mode: str, palette: str | np.ndarray, info: dict[str, Any],
                    p: Path) -> tuple[np.ndarray, dict[str, Any]]:
    """:func:`read_thermal` of a decoded colour (H, W, 3) image; fills ``info`` in place."""
    if mode == "raw":
        raise ImageReadError(
            f"{p}: false-colour image without radiometric data, no raw counts in it "
            "(read it with mode='palette' to recover the scalar from its palette)"
        )
    rgb = img if img.dtype == np.uint8 else (img >> 8).astype(np.uint8)
    if mode == "grey":
        out = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        info.update(source="luminance", units="grey levels", value_range=[0, 255])
    else:
        try:
            out, pinfo = palette_to_scalar(rgb, palette)
        except PaletteError as e:
            raise PaletteError(f"{p}: {e}") from None
        info.update(pinfo)
        info.update(source="palette", units="palette position 0..1", value_range=[0.0, 1.0])
        if mode == "auto" and pinfo["residual_median"] > OFF_PALETTE_TOL / 2:
            # The colours do not lie on one curve: probably not a false-colour thermal image.
            out = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            info.update(source="luminance", units="grey levels", value_range=[0, 255],
                        warning=f"colours do not follow one palette curve (median distance "
                                f"{pinfo['residual_median']:.1f} RGB units); used luminance")
    info.update(dtype=str(out.dtype), shape=list(out.shape), **_stats(out))
    return out, info
