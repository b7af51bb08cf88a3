"""Image headers read without decoding: the size a file claims and the fewest bytes that can hold it.

Every format rgbt reads (``IMAGE_SUFFIXES``: PNG, JPEG, TIFF, PGM/PPM/PNM/PAM/PFM, BMP, WebP) is parsed here
from its header alone; anything else goes through Pillow's lazy ``Image.open`` (header only, its
``DecompressionBombWarning`` turned into an error). A file on disk is read only where the parser looks.

``min_bytes`` is the least data any valid file of that format and size holds, from the format's coder
(the best case of its compression, not a statistic of photos), so no genuine image falls below it:

- PNG: deflate's best case is a 258-byte match coded in 2 bits (a 1-bit length and a 1-bit distance
  code), so the compressed stream is at least 1/1032 of the raw pixel bytes.
- Huffman-coded JPEG (baseline, extended, progressive): each 8x8 block of the full-resolution component
  carries a DC code of at least 1 bit (a Huffman code is never shorter), so >= 1 bit per block;
  lossless JPEG: >= 1 bit per pixel. Counted over the bytes after the first start-of-scan.
- TIFF: uncompressed strips hold every raw byte; PackBits packs at most 128 bytes into 2 (1/64);
  LZW emits one code of >= 9 bits per string of <= 4096 bytes (1/4096); deflate 1/1032.
- PNM/PAM/PFM binary: every raw byte; ASCII: at least one character per sample. BMP (uncompressed):
  every padded row.
- No bound (0): arithmetic-coded and hierarchical JPEG, CCITT/JPEG/LZMA/ZSTD/WebP-in-TIFF, RLE BMP,
  WebP (a one-symbol Huffman code costs 0 bits in VP8L) and Pillow's other formats: for those only the
  pixel limit applies.
"""

from __future__ import annotations

import io
import math
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from PIL import Image

from rgbt.errors import ImageBudgetError, ImageReadError
from rgbt.io.jpeg import SOF_MARKERS, jpeg_markers

__all__ = ["ImageHeader", "read_header"]

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_DEFLATE = 1032  # deflate's largest possible compression ratio
_TIFF_RATIO = {1: (1, "uncompressed TIFF strips hold every raw byte"),
               32773: (64, "PackBits packs at most 128 bytes into 2"),
               5: (4096, "LZW codes (>= 9 bits) stand for at most 4096 bytes each"),
               8: (_DEFLATE, "deflate compresses at most 1032:1"),
               32946: (_DEFLATE, "deflate compresses at most 1032:1")}
_TIFF_TYPES = {1: "B", 3: "H", 4: "I", 16: "Q"}  # BYTE, SHORT, LONG, LONG8


class _BadHeader(Exception):
    """The file is of a known format but its header is broken (becomes ImageReadError naming the file)."""


@dataclass(frozen=True)
class ImageHeader:
    """What an image file says about itself before it is decoded.

    Attributes:
        format: "png", "jpeg", "tiff", "pnm", "bmp", "webp", or Pillow's (lower-cased) name of another format.
        width, height: the claimed size in pixels.
        data_bytes: the bytes that can hold pixel data (the file's length; for a JPEG, from its first scan on).
        min_bytes: the fewest data bytes any valid file of this format and size holds (0: no bound known).
        bound: why, in words.
    """

    format: str
    width: int
    height: int
    data_bytes: int
    min_bytes: int = 0
    bound: str = "this format's compression has no useful bound"

    @property
    def pixels(self) -> int:
        return self.width * self.height


class _Source:
    """Random access to a file's bytes, in memory or on disk (a disk file is read only where asked)."""

    def __init__(self, data: bytes | None = None, fh: BinaryIO | None = None) -> None:
        self.data = data
        self.fh = fh
        self.size = len(data) if data is not None else os.fstat(fh.fileno()).st_size  # type: ignore[union-attr]

    def read(self, offset: int, n: int) -> bytes:
        if offset < 0 or n <= 0:
            return b""
        if self.data is not None:
            return self.data[offset : offset + n]
        assert self.fh is not None
        self.fh.seek(offset)
        return self.fh.read(n)


# ---------------------------------------------------------------------------------------------- formats
def _png(src: _Source) -> ImageHeader:
    head = src.read(0, 29)
    if len(head) < 29 or head[12:16] != b"IHDR":
        raise _BadHeader("PNG without an IHDR header")
    w, h, depth, ctype = struct.unpack(">IIBB", head[16:26])
    raw = w * h * _PNG_CHANNELS.get(ctype, 1) * depth // 8
    return ImageHeader("png", w, h, src.size, raw // _DEFLATE, "deflate compresses at most 1032:1")


def _jpeg(src: _Source) -> ImageHeader:
    # Stray bytes between segments are skipped as libjpeg skips them. Scan data starts after the
    # start-of-scan header; where the walk ends before one, after the last segment read.
    sof = None
    scan_at = 2
    for marker, off, length in jpeg_markers(src.read, src.size, resync=True):
        if marker in SOF_MARKERS and sof is None:
            payload = src.read(off, 6)
            if len(payload) < 6:
                raise _BadHeader("JPEG frame header is truncated")
            _, h, w, _ = struct.unpack(">BHHB", payload)
            sof = (marker, w, h)
        scan_at = off + length
    if sof is None:
        raise _BadHeader("JPEG without a frame header (SOF) before its scan")
    marker, w, h = sof
    data = src.size - scan_at
    if marker in (0xC0, 0xC1, 0xC2):
        blocks = math.ceil(w / 8) * math.ceil(h / 8)
        return ImageHeader("jpeg", w, h, data, blocks // 8,
                           "a Huffman-coded JPEG spends at least 1 bit on every 8x8 block")
    if marker == 0xC3:
        return ImageHeader("jpeg", w, h, data, w * h // 8, "a lossless JPEG spends at least 1 bit per pixel")
    return ImageHeader("jpeg", w, h, data)  # arithmetic-coded or hierarchical: no useful bound


def _tiff(src: _Source) -> ImageHeader:
    head = src.read(0, 16)
    bo = "<" if head[:2] == b"II" else ">"
    (magic,) = struct.unpack(bo + "H", head[2:4])
    big = magic == 43
    if big:
        ifd = struct.unpack(bo + "Q", head[8:16])[0] if len(head) >= 16 else 0
        count_fmt, entry, head_fmt, off_fmt = "Q", 20, "HHQ", "Q"
    else:
        ifd = struct.unpack(bo + "I", head[4:8])[0]
        count_fmt, entry, head_fmt, off_fmt = "H", 12, "HHI", "I"
    raw_n = src.read(ifd, struct.calcsize(bo + count_fmt))
    if ifd < 8 or len(raw_n) < struct.calcsize(bo + count_fmt):
        raise _BadHeader("TIFF whose first directory lies outside the file")
    (n,) = struct.unpack(bo + count_fmt, raw_n)
    entries = src.read(ifd + len(raw_n), min(n, 4096) * entry)
    tags: dict[int, int] = {}
    for k in range(len(entries) // entry):
        e = entries[k * entry : (k + 1) * entry]
        tag, typ, count = struct.unpack(bo + head_fmt, e[: struct.calcsize(bo + head_fmt)])
        value = e[struct.calcsize(bo + head_fmt) :]
        if tag not in (256, 257, 258, 259, 277) or typ not in _TIFF_TYPES or count < 1:
            continue
        size = struct.calcsize(bo + _TIFF_TYPES[typ])
        if count * size > len(value):  # stored elsewhere: read the first value there
            value = src.read(struct.unpack(bo + off_fmt, value)[0], size)
        if len(value) >= size:
            tags[tag] = struct.unpack(bo + _TIFF_TYPES[typ], value[:size])[0]
    if 256 not in tags or 257 not in tags:
        raise _BadHeader("TIFF without ImageWidth/ImageLength")
    w, h = tags[256], tags[257]
    ratio, why = _TIFF_RATIO.get(tags.get(259, 1), (0, ""))
    if not ratio:
        return ImageHeader("tiff", w, h, src.size)
    raw = w * h * tags.get(277, 1) * tags.get(258, 1) // 8
    return ImageHeader("tiff", w, h, src.size, raw // ratio, why)


def _pnm_tokens(head: bytes, n: int) -> tuple[list[int], int]:
    """The first ``n`` integer header tokens after the 2-byte magic (``#`` comments skipped)."""
    tokens: list[int] = []
    i = 2
    while len(tokens) < n:
        while i < len(head) and head[i : i + 1] in (b" ", b"\t", b"\n", b"\r", b"\v", b"\f"):
            i += 1
        if head[i : i + 1] == b"#":
            j = head.find(b"\n", i)
            if j < 0:
                break
            i = j + 1
            continue
        j = i
        while j < len(head) and head[j : j + 1] not in (b" ", b"\t", b"\n", b"\r", b"\v", b"\f", b"#", b""):
            j += 1
        try:
            tokens.append(int(float(head[i:j])))  # PFM's scale is a float; sizes are integers
        except ValueError:
            raise _BadHeader("PNM header is malformed") from None
        i = j
    return tokens, i


def _pam(src: _Source, head: bytes) -> ImageHeader:
    fields: dict[str, int] = {}
    for line in head.split(b"\n")[1:]:
        parts = line.split(b"#", 1)[0].split()
        if parts[:1] == [b"ENDHDR"]:
            break
        if len(parts) == 2 and parts[0] in (b"WIDTH", b"HEIGHT", b"DEPTH", b"MAXVAL"):
            try:
                fields[parts[0].decode()] = int(parts[1])
            except ValueError:
                raise _BadHeader("PAM header is malformed") from None
    if "WIDTH" not in fields or "HEIGHT" not in fields:
        raise _BadHeader("PAM header without WIDTH/HEIGHT")
    w, h = fields["WIDTH"], fields["HEIGHT"]
    raw = w * h * fields.get("DEPTH", 1) * (2 if fields.get("MAXVAL", 255) > 255 else 1)
    return ImageHeader("pnm", w, h, src.size, raw, "binary PAM samples are stored raw")


def _pnm(src: _Source) -> ImageHeader:
    head = src.read(0, 65536)
    kind = head[1:2]
    if kind == b"7":
        return _pam(src, head)
    ascii_ = kind in (b"1", b"2", b"3")
    (w, h, *rest), _ = _pnm_tokens(head, 2 if kind in (b"1", b"4") else 3)
    channels = 3 if kind in (b"3", b"6", b"F") else 1
    if kind in (b"1", b"4"):
        raw = w * h if kind == b"1" else math.ceil(w / 8) * h
    elif kind in (b"f", b"F"):
        raw = w * h * channels * 4
    else:
        raw = w * h * channels * (1 if ascii_ or rest[0] < 256 else 2)
    why = "ASCII samples take at least one character each" if ascii_ else "binary samples are stored raw"
    return ImageHeader("pnm", w, h, src.size, raw, why)


def _bmp(src: _Source) -> ImageHeader:
    head = src.read(0, 34)
    if len(head) < 26:
        raise _BadHeader("BMP header is truncated")
    (dib,) = struct.unpack("<I", head[14:18])
    if dib == 12:
        w, h, _, bpp = struct.unpack("<HHHH", head[18:26])
        comp = 0
    elif dib >= 40 and len(head) >= 34:
        w, h, _, bpp, comp = struct.unpack("<iiHHI", head[18:34])
    else:
        raise _BadHeader("BMP header is malformed")
    if w < 0:
        raise _BadHeader(f"BMP with a negative width {w}")
    h = abs(h)  # negative: rows stored top-down
    if comp not in (0, 3, 6):  # RLE, JPEG or PNG inside: no bound
        return ImageHeader("bmp", w, h, src.size)
    return ImageHeader("bmp", w, h, src.size, (w * bpp + 31) // 32 * 4 * h, "uncompressed BMP rows are stored raw")


def _webp(src: _Source) -> ImageHeader:
    head = src.read(0, 30)
    fourcc = head[12:16]
    if fourcc == b"VP8X" and len(head) >= 30:
        w = 1 + int.from_bytes(head[24:27], "little")
        h = 1 + int.from_bytes(head[27:30], "little")
    elif fourcc == b"VP8L" and len(head) >= 25 and head[20] == 0x2F:
        (bits,) = struct.unpack("<I", head[21:25])
        w, h = (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    elif fourcc == b"VP8 " and len(head) >= 30 and head[23:26] == b"\x9d\x01\x2a":
        w, h = (v & 0x3FFF for v in struct.unpack("<HH", head[26:30]))
    else:
        raise _BadHeader("WebP without a VP8/VP8L/VP8X header")
    return ImageHeader("webp", w, h, src.size)


def _pillow(src: _Source, name: str) -> ImageHeader | None:
    """Another format: Pillow's lazy open reads its header (its bomb warning is an error here)."""
    fp: BinaryIO = io.BytesIO(src.data) if src.data is not None else src.fh  # type: ignore[assignment]
    fp.seek(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        try:
            with Image.open(fp) as im:
                w, h = im.size
                return ImageHeader(str(im.format or "unknown").lower(), w, h, src.size)
        except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
            raise ImageBudgetError(f"{name}: refused before decoding, too many pixels for Pillow ({e})") from None
        except (OSError, ValueError, SyntaxError, struct.error, IndexError, EOFError):
            return None


_FORMATS = (
    (lambda h: h.startswith(_PNG_SIG), _png),
    (lambda h: h[:2] == b"\xff\xd8", _jpeg),
    (lambda h: h[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"), _tiff),
    (lambda h: h[:1] == b"P" and h[1:2] in (b"1", b"2", b"3", b"4", b"5", b"6", b"7", b"f", b"F")
     and h[2:3] in (b" ", b"\t", b"\n", b"\r"), _pnm),
    (lambda h: h[:2] == b"BM", _bmp),
    (lambda h: h[:4] == b"RIFF" and h[8:12] == b"WEBP", _webp),
)


def _parse(src: _Source, name: str) -> ImageHeader:
    head = src.read(0, 16)
    try:
        for is_format, parse in _FORMATS:
            if is_format(head):
                return parse(src)
    except (_BadHeader, struct.error, ValueError) as e:
        detail = str(e) if isinstance(e, _BadHeader) else "its header is truncated"
        raise ImageReadError(f"{name}: cannot decode image (corrupt or unsupported format: {detail})") from None
    hdr = _pillow(src, name)
    if hdr is None:
        raise ImageReadError(f"{name}: cannot decode image (corrupt or unsupported format: no image size in "
                             "its header)")
    return hdr


def read_header(source: str | Path | bytes, name: str | Path | None = None) -> ImageHeader:
    """The size an image file claims and the least data that size needs, without decoding a pixel.

    Args:
        source: a file path (read only where the header lies) or the file's bytes.
        name: names the file in errors (default: the path, or ``"<bytes>"``).

    Raises:
        ImageReadError: missing or unreadable file, a broken header, or no format whose header gives a size.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        return _parse(_Source(data=bytes(source)), str(name or "<bytes>"))
    p = Path(source)
    label = str(name or p)
    if not p.is_file():
        raise ImageReadError(f"{label}: no such image file")
    try:
        with open(p, "rb") as fh:
            return _parse(_Source(fh=fh), label)
    except ImageReadError:
        raise
    except OSError as e:
        raise ImageReadError(f"{label}: cannot read image file ({e.strerror or e})") from None
