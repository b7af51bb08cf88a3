"""Radiometric JPEGs: the raw thermal counts DJI and FLIR cameras hide in a JPEG's metadata segments.

- DJI R-JPEG (e.g. Mavic 2 Enterprise Advanced): the APP3 segments concatenated are the raw uint16 image.
- FLIR R-JPEG: the APP1 ``FLIR`` segments hold an ``FFF`` record stream whose RawData record is a PNG
  (words byte-swapped), a TIFF or raw uint16.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.errors import ImageBudgetError, ImageReadError
from rgbt.io.budget import check_pixel_budget, max_image_pixels
from rgbt.io.images import imdecode, read_file_bytes
from rgbt.io.jpeg import jpeg_segments, jpeg_size, xmp_camera

__all__ = ["radiometric_from_bytes", "read_radiometric_jpeg"]

# Raw sensor sizes seen in DJI R-JPEGs; used only when the visible JPEG's own size does not match
# the APP3 payload.
_DJI_RAW_SIZES = ((640, 512), (640, 480), (320, 256), (336, 256), (160, 120), (1280, 1024), (384, 288))


def _within_budget(w: int, h: int, name: str, max_pixels: float | None) -> None:
    limit = max_image_pixels(max_pixels)
    if w * h > limit:
        raise ImageBudgetError(f"{name}: image claims {w}x{h} pixels, over the limit of {int(limit)} pixels")


def _dji_raw(segments: list[tuple[int, bytes]], p: Path,
             max_pixels: float | None = None) -> tuple[np.ndarray, dict[str, Any]] | None:
    app3 = [payload for marker, payload in segments if marker == 0xE3]
    if not app3:
        return None
    payload = b"".join(app3)
    n_px = len(payload) // 2
    candidates = []
    size = jpeg_size(segments)
    if size is not None:
        candidates.append(size)
    candidates += [s for s in _DJI_RAW_SIZES if s not in candidates]
    for w, h in candidates:
        if w * h == n_px and len(payload) == 2 * n_px:
            _within_budget(w, h, f"{p} (DJI raw thermal image)", max_pixels)
            raw = np.frombuffer(payload, dtype="<u2").reshape(h, w).copy()
            return raw, {
                "source": "dji_rjpeg",
                "segments": len(app3),
                "byte_order": "little",
                "visible_size": list(size) if size else None,
            }
    raise ImageReadError(
        f"{p}: DJI-style APP3 segments hold {len(payload)} bytes, which is no known raw thermal size "
        "(newer DJI models encode their raw data differently; convert with the DJI Thermal SDK first)"
    )


def _flir_raw(segments: list[tuple[int, bytes]], p: Path,
              max_pixels: float | None = None) -> tuple[np.ndarray, dict[str, Any]] | None:
    # FLIR APP1 segments: b"FLIR\0", 0x01, segment index, last index, then a slice of the FFF stream.
    parts = [(payload[6], payload[8:]) for marker, payload in segments
             if marker == 0xE1 and payload.startswith(b"FLIR\x00") and len(payload) > 8]
    if not parts:
        return None
    fff = b"".join(chunk for _, chunk in sorted(parts, key=lambda t: t[0]))
    if fff[:4] not in (b"FFF\x00", b"AFF\x00") or len(fff) < 0x40:
        raise ImageReadError(f"{p}: FLIR segments found but they do not hold an FFF record stream")
    bo = ">"
    (version,) = struct.unpack(">I", fff[0x14:0x18])
    if not 100 <= version < 200:
        bo = "<"
    dir_off, n_entries = struct.unpack(bo + "II", fff[0x18:0x20])
    for k in range(n_entries):
        e = fff[dir_off + 32 * k : dir_off + 32 * (k + 1)]
        if len(e) < 32:
            break
        rtype, _sub, _ver, _idx, off, length = struct.unpack(bo + "HHIIII", e[:20])
        if rtype != 1:  # 1 = RawData
            continue
        rec = fff[off : off + length]
        rbo = bo
        (marker,) = struct.unpack(rbo + "H", rec[0:2])
        if marker != 2:  # the first word is 2 in the record's own byte order
            rbo = "<" if bo == ">" else ">"
        w, h = struct.unpack(rbo + "HH", rec[2:6])
        body = rec[32:]
        if body[:8] == b"\x89PNG\r\n\x1a\n":
            img = imdecode(body, f"{p} (FLIR raw thermal PNG)", max_pixels=max_pixels)
            if img is None:
                raise ImageReadError(f"{p}: FLIR raw thermal PNG cannot be decoded")
            # FLIR writes little-endian words into a (big-endian) 16-bit PNG: swap them back.
            raw = img.astype(np.uint16).byteswap()
            fmt = "png"
        elif body[:2] in (b"II", b"MM"):
            img = imdecode(body, f"{p} (FLIR raw thermal TIFF)", max_pixels=max_pixels)
            if img is None:
                raise ImageReadError(f"{p}: FLIR raw thermal TIFF cannot be decoded")
            raw = img.astype(np.uint16)
            fmt = "tiff"
        else:
            _within_budget(w, h, f"{p} (FLIR raw thermal record)", max_pixels)
            if len(body) < 2 * w * h:
                raise ImageReadError(f"{p}: FLIR raw thermal record is truncated ({len(body)} B for {w}x{h})")
            raw = np.frombuffer(body[: 2 * w * h], dtype=rbo + "u2").reshape(h, w).astype(np.uint16)
            fmt = "raw"
        if raw.shape != (h, w):
            raise ImageReadError(f"{p}: FLIR raw thermal image is {raw.shape[1]}x{raw.shape[0]}, header says {w}x{h}")
        size = jpeg_size(segments)
        return raw, {"source": "flir_rjpeg", "raw_format": fmt, "visible_size": list(size) if size else None}
    raise ImageReadError(f"{p}: FLIR segments found but no raw thermal record in them")


def read_radiometric_jpeg(path: str | Path, *, max_pixels: float | None = None
                          ) -> tuple[np.ndarray, dict[str, Any]] | None:
    """The raw thermal array of a radiometric JPEG, or None when the file holds none.

    DJI R-JPEG (Mavic 2 Enterprise Advanced and others): the APP3 segments concatenated are the raw
    uint16 little-endian image (640×512 on the M2EA). FLIR R-JPEG: the APP1 ``FLIR`` segments hold an
    FFF stream whose RawData record is a PNG (words byte-swapped), a TIFF or raw uint16.

    The file's and an embedded PNG/TIFF's claimed sizes are checked against the pixel budget
    (``max_pixels``, see :func:`rgbt.io.max_image_pixels`) before anything is decoded.

    Returns:
        ``(raw (H, W) uint16, info)`` with ``info["source"]`` "dji_rjpeg" or "flir_rjpeg", or None.

    Raises:
        ImageBudgetError: the file or its embedded raw image claims too many pixels, or more than its data fills.
        ImageReadError: missing file, or radiometric segments that cannot be decoded.
    """
    p = Path(path)
    check_pixel_budget(p, max_pixels)
    data = read_file_bytes(p)
    return radiometric_from_bytes(data, p, max_pixels=max_pixels)


def radiometric_from_bytes(data: bytes, p: Path, *, max_pixels: float | None = None
                           ) -> tuple[np.ndarray, dict[str, Any]] | None:
    """:func:`read_radiometric_jpeg` of a file's bytes already read (``p`` names it in errors)."""
    segments = jpeg_segments(data)
    if not segments:
        return None
    for reader in (_dji_raw, _flir_raw):
        got = reader(segments, p, max_pixels)
        if got is not None:
            raw, info = got
            cam = xmp_camera(segments)
            if cam:
                info["camera"] = cam
            return raw, info
    return None
