"""The pixel budget: every image file's claimed size is checked from its header before a pixel is decoded.

Two refusals, each an :class:`~rgbt.errors.ImageBudgetError` (an ``ImageReadError``) naming the file, the size
it claims and the limit it breaks:

- **too many pixels**: more than the limit, 250 megapixels by default (above any camera rgbt targets);
- **too few bytes**: less data than any valid file of its format and size holds (a 1 KB JPEG claiming
  30000x22500, a truncated file). The bound is the best case of the format's coder
  (:mod:`rgbt.io.headers`), so a genuine image, however flat, never falls below it: a flat 30000x30000
  PNG of 0.9 MB is above it and is refused by the pixel limit instead.

The limit, first found wins: the ``max_pixels=`` argument of the reading functions, the value given to
:func:`set_max_image_pixels`, the environment variable ``RGBT_MAX_IMAGE_PIXELS`` (read on every call, so
DataLoader workers and subprocesses see it), then :data:`DEFAULT_MAX_PIXELS`. ``math.inf`` lifts the limit
(the byte bound still holds).
"""

from __future__ import annotations

import math
import numbers
import os
import warnings
from pathlib import Path

from PIL import Image, JpegImagePlugin

from rgbt.errors import ImageBudgetError, ImageReadError, UserError
from rgbt.io.headers import ImageHeader, read_header

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "MAX_PIXELS_ENV",
    "check_header",
    "check_pixel_budget",
    "image_size",
    "max_image_pixels",
    "open_pillow",
    "set_max_image_pixels",
]

#: Default pixel limit: 250 megapixels (a 16-bit RGB image of that size is 1.5 GB decoded).
DEFAULT_MAX_PIXELS = 250_000_000
#: Environment variable that sets the limit (a number of pixels, e.g. ``400000000`` or ``4e8``).
MAX_PIXELS_ENV = "RGBT_MAX_IMAGE_PIXELS"

_limit: float | None = None  # set_max_image_pixels()


def _as_limit(value: object) -> float | None:
    """A pixel limit as a number >= 1 (``inf``: no limit), or None when ``value`` is not one."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    v = float(value)
    if math.isnan(v) or v < 1:
        return None
    return v if math.isinf(v) else float(int(v))


def set_max_image_pixels(max_pixels: float | None) -> float | None:
    """Set the process-wide pixel limit (None: back to ``RGBT_MAX_IMAGE_PIXELS`` or the default).

    Returns the previous setting (None when there was none), so a caller can restore it. DataLoader workers
    started with ``spawn`` do not inherit it; the environment variable reaches them.
    """
    global _limit
    if max_pixels is not None and _as_limit(max_pixels) is None:
        raise ValueError(f"max_pixels must be a number >= 1 (or math.inf), got {max_pixels!r}")
    previous = _limit
    _limit = None if max_pixels is None else _as_limit(max_pixels)
    return previous


def max_image_pixels(max_pixels: float | None = None) -> float:
    """The pixel limit in force: ``max_pixels`` if given, else the setter's, the environment's or the default.

    Raises:
        ValueError: ``max_pixels`` is not a number >= 1.
        UserError: ``RGBT_MAX_IMAGE_PIXELS`` is set to something that is not a number >= 1.
    """
    if max_pixels is not None:
        v = _as_limit(max_pixels)
        if v is None:
            raise ValueError(f"max_pixels must be a number >= 1 (or math.inf), got {max_pixels!r}")
        return v
    if _limit is not None:
        return _limit
    env = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if env:
        try:
            v = _as_limit(float(env.replace("_", "")))
        except ValueError:
            v = None
        if v is None:
            raise UserError(f"{MAX_PIXELS_ENV}={env!r}: expected a number of pixels >= 1 (e.g. 400000000 or 4e8)")
        return v
    return float(DEFAULT_MAX_PIXELS)


def _mp(n: float) -> str:
    return f"{n / 1e6:.1f} MP"


def check_header(hdr: ImageHeader, name: str | Path, max_pixels: float | None = None) -> None:
    """Refuse a header over the pixel limit or with less data than its size needs (``ImageBudgetError``)."""
    limit = max_image_pixels(max_pixels)
    w, h = hdr.width, hdr.height
    if hdr.pixels > limit:
        raise ImageBudgetError(
            f"{name}: image claims {w}x{h} pixels ({_mp(hdr.pixels)}), over the limit of {int(limit)} pixels "
            f"({_mp(limit)}); refused before decoding (raise the limit with max_pixels=, "
            f"rgbt.io.set_max_image_pixels() or {MAX_PIXELS_ENV})")
    if hdr.data_bytes < hdr.min_bytes:
        raise ImageBudgetError(
            f"{name}: image claims {w}x{h} pixels but holds only {hdr.data_bytes} bytes of image data; "
            f"{hdr.bound}, so a {hdr.format.upper()} of that size needs at least {hdr.min_bytes} bytes: "
            "truncated, or a decompression bomb (refused before decoding)")


def check_pixel_budget(source: str | Path | bytes, max_pixels: float | None = None, *,
                       name: str | Path | None = None) -> tuple[int, int]:
    """Check an image file's claimed size against the pixel budget, from its header only.

    Call it before any decoder that does not go through :mod:`rgbt.io` (e.g. Pillow's ``draft``); the
    readers of :mod:`rgbt.io` (``read_image``, ``decode_image``, ``read_thermal``) call it themselves.

    Args:
        source: the file's path (only its header is read) or its bytes.
        max_pixels: the pixel limit (default: see :func:`max_image_pixels`).
        name: names the file in errors (default: the path).

    Returns:
        ``(width, height)`` the file claims.

    Raises:
        ImageBudgetError: over the limit, or less data than the claimed size needs.
        ImageReadError: missing, unreadable, or no readable size in the header.
    """
    hdr = read_header(source, name)
    check_header(hdr, name or (source if isinstance(source, (str, Path)) else "<bytes>"), max_pixels)
    return hdr.width, hdr.height


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` an image file claims, from its header only (nothing is decoded, no budget applied).

    Raises:
        ImageReadError: missing, unreadable, or no readable size in the header.
    """
    hdr = read_header(path)
    return hdr.width, hdr.height


def open_pillow(path: str | Path, max_pixels: float | None = None) -> Image.Image:
    """Open an image lazily with Pillow once its header passed :func:`check_pixel_budget`.

    For reduced decodes Pillow does well (``im.draft("RGB", size)`` for JPEG DCT scaling). For a JPEG
    Pillow's own bomb check (warning at 89 MP, error at 179 MP) is replaced by rgbt's, so one limit holds on
    every path; other formats go through ``Image.open`` with its ``DecompressionBombWarning`` as an error.
    Use it as a context manager::

        with open_pillow(path) as im:
            im.draft("RGB", (w // 4, h // 4))
            im.load()

    Raises:
        ImageBudgetError: over the pixel limit or too few bytes for the claimed size.
        ImageReadError: missing, unreadable or not an image Pillow can open (names the file).
    """
    p = Path(path)
    hdr = read_header(p)
    check_header(hdr, p, max_pixels)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = JpegImagePlugin.JpegImageFile(p) if hdr.format == "jpeg" else Image.open(p)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ImageBudgetError(f"{p}: image claims {hdr.width}x{hdr.height} pixels, refused by Pillow's "
                               f"limit ({e})") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageReadError(f"{p}: cannot decode image (corrupt or unsupported format: {e})") from None
    if im.size != (hdr.width, hdr.height):
        im.close()
        raise ImageReadError(f"{p}: Pillow reads a {im.size[0]}x{im.size[1]} image where the header says "
                             f"{hdr.width}x{hdr.height}")
    return im
