"""Helpers shared by several test files (a test file never imports another test file).

Import as ``from helpers import ...`` (pytest puts tests/ on sys.path through tests/conftest.py).
"""

from __future__ import annotations

import cv2
import numpy as np


# --- io/calibration
def thermal_field(h: int = 96, w: int = 128) -> np.ndarray:
    """A smooth scalar field in [0, 1] with a gradient, a hot blob and a cold blob."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = 0.5 * x / (w - 1) + 0.2 * y / (h - 1)
    f += 0.35 * np.exp(-((x - 0.7 * w) ** 2 + (y - 0.4 * h) ** 2) / (2 * (0.12 * w) ** 2))
    f -= 0.15 * np.exp(-((x - 0.25 * w) ** 2 + (y - 0.7 * h) ** 2) / (2 * (0.1 * w) ** 2))
    return (f - f.min()) / (f.max() - f.min())


def apply_palette(lut: np.ndarray, f: np.ndarray) -> np.ndarray:
    """False-colour uint8 RGB of a scalar field in [0, 1] through a (L, 3) palette curve (nearest entry)."""
    idx = np.clip(np.round(f * (len(lut) - 1)), 0, len(lut) - 1).astype(int)
    return np.clip(np.round(lut[idx]), 0, 255).astype(np.uint8)


def jpeg_bytes(rgb: np.ndarray, quality: int = 92) -> bytes:
    """An (H, W, 3) uint8 RGB image encoded as JPEG."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def rank_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two arrays of the same size."""
    ra = np.argsort(np.argsort(a.ravel())).astype(float)
    rb = np.argsort(np.argsort(b.ravel())).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


# --- hostile inputs: decompression bombs crafted byte by byte
def png_chunk(kind: bytes, payload: bytes) -> bytes:
    """One PNG chunk: length, type, payload and its CRC."""
    import struct
    import zlib

    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bomb(width: int = 60000, height: int = 60000, rows: int = 4) -> bytes:
    """A tiny 8-bit grey PNG whose IHDR claims ``width x height`` but whose data holds only ``rows`` rows."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * ((1 + width) * rows), 9)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", idat) + png_chunk(b"IEND", b"")


def flat_png(width: int, height: int, block_rows: int = 256) -> bytes:
    """A genuine all-black 8-bit grey PNG of any size, built without holding its pixels (a 30000x30000 one is
    ~0.9 MB and takes a second): blocks of rows are deflated once and repeated (after a full flush a deflate
    block refers to nothing before it), and the Adler-32 of all-zero data is computed in closed form."""
    import struct
    import zlib

    block_rows = max(1, min(block_rows, height))
    row = b"\x00" * (1 + width)  # filter byte 0, then the pixels
    n_blocks, rest = divmod(height, block_rows)
    c = zlib.compressobj(9)
    first = c.compress(row * block_rows) + c.flush(zlib.Z_FULL_FLUSH)
    again = c.compress(row * block_rows) + c.flush(zlib.Z_FULL_FLUSH)
    c2 = zlib.compressobj(9)
    c2.compress(row * block_rows)
    c2.flush(zlib.Z_FULL_FLUSH)
    assert c2.compress(row * block_rows) + c2.flush(zlib.Z_FULL_FLUSH) == again  # deterministic after a flush
    tail = (c.compress(row * rest) if rest else b"") + c.flush(zlib.Z_FINISH)
    n = (1 + width) * height
    adler = ((n % 65521) << 16) | 1  # Adler-32 of n zero bytes: a = 1, b = n mod 65521
    stream = first + again * (n_blocks - 1) + tail[:-4] + struct.pack(">I", adler)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", stream) + png_chunk(b"IEND", b"")


def jpeg_with_size(jpeg: bytes, width: int, height: int) -> bytes:
    """A JPEG with its start-of-frame header patched to claim ``width x height`` (the data stays as it was)."""
    import struct

    i = 2
    while i + 4 <= len(jpeg):
        marker = jpeg[i + 1]
        (length,) = struct.unpack(">H", jpeg[i + 2 : i + 4])
        if marker in (0xC0, 0xC1, 0xC2):
            return jpeg[: i + 5] + struct.pack(">HH", height, width) + jpeg[i + 9 :]
        i += 2 + length
    raise AssertionError("no SOF segment")
