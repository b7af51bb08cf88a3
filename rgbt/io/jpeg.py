"""The JPEG container, read without decoding: marker segments, the frame size, the XMP camera name."""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Iterator

__all__ = ["SOF_MARKERS", "jpeg_markers", "jpeg_segments", "jpeg_size", "xmp_camera"]

# start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the image size
SOF_MARKERS = (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF)


def _next_ff(read: Callable[[int, int], bytes], i: int, n: int) -> int | None:
    """Offset of the next 0xFF byte at or after ``i``, or None."""
    while i < n:
        chunk = read(i, 65536)
        if not chunk:
            return None
        k = chunk.find(b"\xff")
        if k >= 0:
            return i + k
        i += len(chunk)
    return None


def jpeg_markers(read: Callable[[int, int], bytes], n: int, *,
                 resync: bool = False) -> Iterator[tuple[int, int, int]]:
    """(marker, payload offset, payload length) of every JPEG marker segment up to and including the
    start of scan; nothing for a non-JPEG.

    ``read(offset, count)`` returns the file's bytes there (fewer at its end) and ``n`` is its length, so
    a file on disk is walked without reading its metadata segments or its entropy-coded data. The walk
    stops at bytes that are not a marker, or with ``resync=True`` skips them as libjpeg does.
    """
    if read(0, 2) != b"\xff\xd8":
        return
    i = 2
    while i + 4 <= n:
        head = read(i, 4)
        if len(head) < 4:
            break
        if head[0] != 0xFF:
            j = _next_ff(read, i, n) if resync else None
            if j is None:
                break
            i = j
            continue
        marker = head[1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if marker == 0xD9:
            break
        (length,) = struct.unpack(">H", head[2:4])
        if length < 2 or i + 2 + length > n:
            break
        yield marker, i + 4, length - 2
        if marker == 0xDA:  # start of scan: entropy-coded data follows
            break
        i += 2 + length


def jpeg_segments(data: bytes) -> list[tuple[int, bytes]]:
    """(marker, payload) of every JPEG marker segment before the scan starts ([] for a non-JPEG)."""
    return [(marker, data[off : off + length])
            for marker, off, length in jpeg_markers(lambda o, k: data[o : o + k], len(data))]


def jpeg_size(segments: list[tuple[int, bytes]]) -> tuple[int, int] | None:
    """(width, height) from the start-of-frame segment, or None."""
    for marker, payload in segments:
        if marker in SOF_MARKERS:
            if len(payload) >= 5:
                h, w = struct.unpack(">HH", payload[1:5])
                return int(w), int(h)
    return None


def xmp_camera(segments: list[tuple[int, bytes]]) -> str:
    """The camera's "Make Model" from the XMP packet (APP1), or an empty string when there is none."""
    for marker, payload in segments:
        if marker == 0xE1 and payload.startswith(b"http://ns.adobe.com/xap/1.0/"):
            text = payload.decode("latin-1")
            make = re.search(r'tiff:Make="([^"]*)"', text)
            model = re.search(r'tiff:Model="([^"]*)"', text)
            return " ".join(m.group(1) for m in (make, model) if m)
    return ""
