"""Image reading: one place that turns a file into an array and names the file when it cannot.

Thermal cameras hand their data over in several shapes, and the calibration and the dataset each
need the most faithful scalar the file holds:

- 8-bit grey (already tone-mapped by the camera), 16-bit grey PGM/PNG/TIFF (raw counts), float TIFF;
- radiometric JPEGs: DJI R-JPEG (raw uint16 in the APP3 segments, e.g. Mavic 2 Enterprise Advanced)
  and FLIR R-JPEG (an ``FFF`` record stream in the APP1 ``FLIR`` segments holding a PNG or raw image);
- false-colour ("palette") images, where the scalar is recovered by projecting every pixel onto the
  palette's colour curve: a known palette (iron, rainbow, white-hot, black-hot, jet, ...) when the
  colours fit it, otherwise a curve inferred from the image's own colours. Luminance would not do:
  iron and rainbow palettes are not monotonic in brightness.

``read_thermal(path, mode)`` picks among these and says in its ``info`` dict what it did.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = [
    "IMAGE_SUFFIXES",
    "ImageReadError",
    "read_image",
    "read_thermal",
    "read_radiometric_jpeg",
    "palette_to_scalar",
    "infer_palette",
    "palette_lut",
    "PALETTES",
    "THERMAL_MODES",
]

THERMAL_MODES = ("auto", "raw", "palette", "grey")


# File name endings treated as images when a folder is listed (every one of them OpenCV decodes).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".bmp", ".webp")


class ImageReadError(OSError):
    """An image file is missing, unreadable or corrupt. The message names the file."""


def _read_bytes(p: Path) -> bytes:
    if not p.is_file():
        raise ImageReadError(f"{p}: no such image file")
    try:
        return p.read_bytes()
    except OSError as e:
        raise ImageReadError(f"{p}: cannot read image file ({e.strerror or e})") from None


def _decode(data: bytes, p: Path) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise ImageReadError(f"{p}: cannot decode image (corrupt or unsupported format)")
    if img.ndim == 3:
        img = img[..., :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.shape[2] == 3 else img[..., 0]
    return img


def read_image(path: str | Path, *, color: bool | None = None) -> np.ndarray:
    """Read an image without changing its bit depth.

    Returns (H, W) for grey images (uint8 or uint16) or (H, W, 3) RGB (channel order R, G, B).
    ``color=True`` converts grey to RGB, ``color=False`` converts colour to grey (luminance).

    Raises:
        ImageReadError: the file is missing, unreadable or not a decodable image.
    """
    p = Path(path)
    img = _decode(_read_bytes(p), p)
    if color is True and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif color is False and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img


# ------------------------------------------------------------------------------------------------
# Radiometric JPEGs
# ------------------------------------------------------------------------------------------------
# Raw sensor sizes seen in DJI R-JPEGs; used only when the visible JPEG's own size does not match
# the APP3 payload.
_DJI_RAW_SIZES = ((640, 512), (640, 480), (320, 256), (336, 256), (160, 120), (1280, 1024), (384, 288))


def _jpeg_segments(data: bytes) -> list[tuple[int, bytes]]:
    """(marker, payload) of every JPEG marker segment before the scan starts."""
    if data[:2] != b"\xff\xd8":
        return []
    out: list[tuple[int, bytes]] = []
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            break
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if marker == 0xD9:
            break
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if length < 2 or i + 2 + length > n:
            break
        out.append((marker, data[i + 4 : i + 2 + length]))
        if marker == 0xDA:  # start of scan: entropy-coded data follows
            break
        i += 2 + length
    return out


def _jpeg_size(segments: list[tuple[int, bytes]]) -> tuple[int, int] | None:
    for marker, payload in segments:
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            if len(payload) >= 5:
                h, w = struct.unpack(">HH", payload[1:5])
                return int(w), int(h)
    return None


def _xmp_camera(segments: list[tuple[int, bytes]]) -> str:
    for marker, payload in segments:
        if marker == 0xE1 and payload.startswith(b"http://ns.adobe.com/xap/1.0/"):
            text = payload.decode("latin-1")
            make = re.search(r'tiff:Make="([^"]*)"', text)
            model = re.search(r'tiff:Model="([^"]*)"', text)
            return " ".join(m.group(1) for m in (make, model) if m)
    return ""


def _dji_raw(segments: list[tuple[int, bytes]], p: Path) -> tuple[np.ndarray, dict[str, Any]] | None:
    app3 = [payload for marker, payload in segments if marker == 0xE3]
    if not app3:
        return None
    payload = b"".join(app3)
    n_px = len(payload) // 2
    candidates = []
    size = _jpeg_size(segments)
    if size is not None:
        candidates.append(size)
    candidates += [s for s in _DJI_RAW_SIZES if s not in candidates]
    for w, h in candidates:
        if w * h == n_px and len(payload) == 2 * n_px:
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


def _flir_raw(segments: list[tuple[int, bytes]], p: Path) -> tuple[np.ndarray, dict[str, Any]] | None:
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
            img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ImageReadError(f"{p}: FLIR raw thermal PNG cannot be decoded")
            # FLIR writes little-endian words into a (big-endian) 16-bit PNG: swap them back.
            raw = img.astype(np.uint16).byteswap()
            fmt = "png"
        elif body[:2] in (b"II", b"MM"):
            img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ImageReadError(f"{p}: FLIR raw thermal TIFF cannot be decoded")
            raw = img.astype(np.uint16)
            fmt = "tiff"
        else:
            if len(body) < 2 * w * h:
                raise ImageReadError(f"{p}: FLIR raw thermal record is truncated ({len(body)} B for {w}x{h})")
            raw = np.frombuffer(body[: 2 * w * h], dtype=rbo + "u2").reshape(h, w).astype(np.uint16)
            fmt = "raw"
        if raw.shape != (h, w):
            raise ImageReadError(f"{p}: FLIR raw thermal image is {raw.shape[1]}x{raw.shape[0]}, header says {w}x{h}")
        size = _jpeg_size(segments)
        return raw, {"source": "flir_rjpeg", "raw_format": fmt, "visible_size": list(size) if size else None}
    raise ImageReadError(f"{p}: FLIR segments found but no raw thermal record in them")


def read_radiometric_jpeg(path: str | Path) -> tuple[np.ndarray, dict[str, Any]] | None:
    """The raw thermal array of a radiometric JPEG, or None when the file holds none.

    DJI R-JPEG (Mavic 2 Enterprise Advanced and others): the APP3 segments concatenated are the raw
    uint16 little-endian image (640×512 on the M2EA). FLIR R-JPEG: the APP1 ``FLIR`` segments hold an
    FFF stream whose RawData record is a PNG (words byte-swapped), a TIFF or raw uint16.

    Returns:
        ``(raw (H, W) uint16, info)`` with ``info["source"]`` "dji_rjpeg" or "flir_rjpeg", or None.

    Raises:
        ImageReadError: missing file, or radiometric segments that cannot be decoded.
    """
    p = Path(path)
    data = _read_bytes(p)
    return _radiometric_from_bytes(data, p)


def _radiometric_from_bytes(data: bytes, p: Path) -> tuple[np.ndarray, dict[str, Any]] | None:
    segments = _jpeg_segments(data)
    if not segments:
        return None
    for reader in (_dji_raw, _flir_raw):
        got = reader(segments, p)
        if got is not None:
            raw, info = got
            cam = _xmp_camera(segments)
            if cam:
                info["camera"] = cam
            return raw, info
    return None


# ------------------------------------------------------------------------------------------------
# Palettes
# ------------------------------------------------------------------------------------------------
def _ramp(points: list[tuple[float, tuple[int, int, int]]], n: int = 256) -> np.ndarray:
    t = np.array([q for q, _ in points])
    c = np.array([rgb for _, rgb in points], dtype=np.float64)
    x = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(x, t, c[:, k]) for k in range(3)], axis=1)


def _cv_map(code: int, reverse: bool = False) -> np.ndarray:
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[None], code)[0][:, ::-1].astype(np.float64)
    return lut[::-1] if reverse else lut


def _build_palettes() -> dict[str, np.ndarray]:
    grey = np.repeat(np.arange(256, dtype=np.float64)[:, None], 3, axis=1)
    pal = {
        "white_hot": grey,
        "black_hot": grey[::-1].copy(),
        # FLIR-style "iron"/"ironbow": black -> indigo -> purple -> red -> orange -> yellow -> white.
        "iron": _ramp([
            (0.00, (0, 0, 0)), (0.10, (20, 0, 85)), (0.25, (85, 0, 150)), (0.38, (160, 10, 150)),
            (0.50, (215, 50, 80)), (0.63, (240, 105, 15)), (0.76, (252, 165, 0)),
            (0.89, (255, 220, 50)), (1.00, (255, 255, 240)),
        ]),
        # Thermal "rainbow": violet/blue cold, red hot (OpenCV's own map runs the other way).
        "rainbow": _cv_map(cv2.COLORMAP_RAINBOW, reverse=True),
        "jet": _cv_map(cv2.COLORMAP_JET),
        "turbo": _cv_map(cv2.COLORMAP_TURBO),
        "hot": _cv_map(cv2.COLORMAP_HOT),
        "inferno": _cv_map(cv2.COLORMAP_INFERNO),
        "magma": _cv_map(cv2.COLORMAP_MAGMA),
        "plasma": _cv_map(cv2.COLORMAP_PLASMA),
        "viridis": _cv_map(cv2.COLORMAP_VIRIDIS),
    }
    for lut in pal.values():
        lut.setflags(write=False)
    return pal


#: Known palettes, name -> (256, 3) float64 RGB, cold (index 0) to hot (index 255).
PALETTES: dict[str, np.ndarray] = _build_palettes()
_ALIASES = {"ironbow": "iron", "iron_red": "iron", "whitehot": "white_hot", "blackhot": "black_hot",
            "white-hot": "white_hot", "black-hot": "black_hot", "grey": "white_hot", "gray": "white_hot"}

# A pixel farther than this (RGB units, 0..255) from the palette curve is "off palette" (overlay text,
# logos, a colour bar's frame); a known palette is accepted when the median pixel is within _KNOWN_TOL.
_OFF_TOL = 30.0
_KNOWN_TOL = 8.0


def palette_lut(name: str) -> np.ndarray:
    """The (256, 3) RGB colour curve of a known palette, cold to hot (aliases: ironbow, whitehot, ...)."""
    key = _ALIASES.get(name.lower(), name.lower())
    if key not in PALETTES:
        raise ValueError(f"unknown palette {name!r}; known: {', '.join(PALETTES)} (or 'auto', 'inferred')")
    return PALETTES[key]


def _unique_colours(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    flat = rgb.reshape(-1, 3).astype(np.uint32)
    packed = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    uniq, inverse, counts = np.unique(packed, return_inverse=True, return_counts=True)
    cols = np.stack([(uniq >> 16) & 255, (uniq >> 8) & 255, uniq & 255], axis=1).astype(np.float64)
    return cols, inverse.reshape(-1), counts


def _project(cols: np.ndarray, curve: np.ndarray, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """Project colours (K, 3) onto a polyline (L, 3): parameter in [0, 1] and distance, each (K,).

    The nearest vertex is found with one matrix product, then the foot point is refined on the two
    segments that meet there (exact for the nearest segment unless the curve folds back on itself
    closer than its vertex spacing).
    """
    cols = np.asarray(cols, np.float64)
    curve = np.asarray(curve, np.float64)
    L = len(curve) - 1
    v2 = (curve * curve).sum(1)
    t_out = np.empty(len(cols))
    r_out = np.empty(len(cols))
    for s in range(0, len(cols), chunk):
        c = cols[s : s + chunk]
        # |v|^2 - 2 c.v ranks the vertices by distance to c (|c|^2 is the same for all of them)
        k = np.argmin(v2[None] - 2.0 * (c @ curve.T), axis=1)
        best_t = np.full(len(c), np.nan)
        best_r2 = np.full(len(c), np.inf)
        for j0 in (k - 1, k):  # segments [j0, j0 + 1] around the nearest vertex
            j = np.clip(j0, 0, L - 1)
            a, b = curve[j], curve[j + 1]
            d = b - a
            u = np.clip(((c - a) * d).sum(1) / np.maximum((d * d).sum(1), 1e-12), 0.0, 1.0)
            r2 = ((c - a - u[:, None] * d) ** 2).sum(1)
            better = r2 < best_r2
            best_r2[better] = r2[better]
            best_t[better] = (j + u)[better] / L
        t_out[s : s + chunk] = best_t
        r_out[s : s + chunk] = np.sqrt(best_r2)
    return t_out, r_out


def infer_palette(rgb: np.ndarray, n: int = 256, min_count: int | None = None) -> np.ndarray:
    """Infer a false-colour image's palette curve from its own colours.

    The colours of a palette image lie on a 1-D curve in RGB space. Colours are binned (5 bits per
    channel), rare bins dropped (JPEG fringes, overlays), a minimum spanning tree is built over the
    bins and its longest path is taken as the curve, smoothed and resampled to ``n`` points evenly
    spaced in arc length. The end with the higher luminance is taken as the hot end (true for iron,
    rainbow, jet, white-hot, inferno, ...; pass a known palette for black-hot).

    Args:
        rgb: (H, W, 3) uint8 RGB image.

    Returns:
        (n, 3) float64 RGB curve, cold to hot.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"infer_palette needs an (H, W, 3) RGB image, got shape {rgb.shape}")
    q = (rgb.reshape(-1, 3) >> 3).astype(np.int32)
    key = (q[:, 0] << 10) | (q[:, 1] << 5) | q[:, 2]
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, inv.reshape(-1), rgb.reshape(-1, 3).astype(np.float64))
    means = sums / counts[:, None]
    if min_count is None:
        min_count = max(3, int(2e-4 * rgb.shape[0] * rgb.shape[1]))
    keep = counts >= min_count
    if keep.sum() < 8:
        keep = counts >= 1
    nodes = means[keep]
    if len(nodes) > 2000:  # keep the most populated bins; the curve is well covered by them
        nodes = nodes[np.argsort(-counts[keep])[:2000]]
    if len(nodes) < 2:
        raise ValueError("the image has fewer than two distinct colours; no palette to infer")
    path = nodes[_mst_diameter_path(nodes)]
    # Smooth (the path zigzags inside the JPEG noise tube) and resample evenly in arc length.
    if len(path) >= 5:
        k = min(7, len(path) // 2 * 2 - 1)
        pad = np.pad(path, ((k // 2, k // 2), (0, 0)), mode="edge")
        kern = np.ones(k) / k
        path = np.stack([np.convolve(pad[:, c], kern, mode="valid") for c in range(3)], axis=1)
    seg = np.sqrt((np.diff(path, axis=0) ** 2).sum(1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise ValueError("the image's colours do not form a curve; no palette to infer")
    x = np.linspace(0.0, s[-1], n)
    curve = np.stack([np.interp(x, s, path[:, c]) for c in range(3)], axis=1)
    lum = curve @ np.array([0.299, 0.587, 0.114])
    if lum[: n // 10].mean() > lum[-(n // 10) :].mean():
        curve = curve[::-1].copy()
    return curve


def _mst_diameter_path(nodes: np.ndarray) -> np.ndarray:
    """Indices along the longest path of the Euclidean minimum spanning tree of ``nodes`` (K, 3)."""
    k = len(nodes)
    d = np.sqrt(((nodes[:, None, :] - nodes[None]) ** 2).sum(2))
    in_tree = np.zeros(k, bool)
    parent = np.full(k, -1)
    best = np.full(k, np.inf)
    best[0] = 0.0
    adj: list[list[tuple[int, float]]] = [[] for _ in range(k)]
    for _ in range(k):  # Prim, O(K^2) with numpy rows
        cand = np.where(in_tree, np.inf, best)
        i = int(np.argmin(cand))
        in_tree[i] = True
        if parent[i] >= 0:
            adj[i].append((int(parent[i]), float(d[i, parent[i]])))
            adj[int(parent[i])].append((i, float(d[i, parent[i]])))
        closer = (~in_tree) & (d[i] < best)
        best[closer] = d[i][closer]
        parent[closer] = i

    def farthest(src: int) -> tuple[int, np.ndarray]:
        dist = np.full(k, -1.0)
        prev = np.full(k, -1)
        dist[src] = 0.0
        stack = [src]
        while stack:
            u = stack.pop()
            for v, w in adj[u]:
                if dist[v] < 0:
                    dist[v] = dist[u] + w
                    prev[v] = u
                    stack.append(v)
        return int(np.argmax(dist)), prev

    a, _ = farthest(0)
    b, prev = farthest(a)
    path = [b]
    while path[-1] != a:
        path.append(int(prev[path[-1]]))
    return np.array(path[::-1])


def palette_to_scalar(rgb: np.ndarray, palette: str | np.ndarray = "auto") -> tuple[np.ndarray, dict[str, Any]]:
    """Recover the scalar a false-colour image encodes, by projection onto the palette's colour curve.

    Args:
        rgb: (H, W, 3) uint8 RGB false-colour image.
        palette: a known palette name (see ``PALETTES``; aliases like "ironbow"), "inferred" (fit the
            curve from the image's colours), "auto" (the known palette that fits the colours within a
            few RGB units, else an inferred curve), or a (L, 3) RGB curve, cold to hot.

    Returns:
        ``(scalar, info)``: scalar (H, W) float32 in [0, 1] (0 = the palette's cold end) and info
        with ``palette`` (name or "inferred"), ``residual_median`` / ``residual_p95`` (RGB distance of
        the pixels to the curve) and ``off_palette_fraction`` (pixels farther than 30 RGB units:
        overlays, text; their scalar is that of the nearest curve point).
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"palette_to_scalar needs an (H, W, 3) RGB image, got shape {rgb.shape}")
    rgb = np.ascontiguousarray(rgb[..., :3])
    if rgb.dtype != np.uint8:
        if rgb.dtype == np.uint16:
            rgb = (rgb >> 8).astype(np.uint8)
        else:
            rgb = np.clip(np.asarray(rgb, np.float64) * (255.0 if rgb.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    cols, inverse, counts = _unique_colours(rgb)
    weights = counts / counts.sum()

    def fit(curve: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        t, r = _project(cols, curve)
        order = np.argsort(r)
        med = float(r[order][np.searchsorted(np.cumsum(weights[order]), 0.5)])
        return t, r, med

    name: str
    name_hint: str | None = None
    if isinstance(palette, np.ndarray):
        curve = np.asarray(palette, np.float64)
        if curve.ndim != 2 or curve.shape[1] != 3 or len(curve) < 2:
            raise ValueError(f"palette curve must be (L, 3) RGB with L >= 2, got shape {curve.shape}")
        name = "custom"
        t, r, med = fit(curve)
    elif palette == "inferred":
        name = "inferred"
        t, r, med = fit(infer_palette(rgb))
    elif palette == "auto":
        # Rank the known palettes on a fixed sample of pixels; only the winner is fitted on all.
        flat = rgb.reshape(-1, 3)
        sample = flat[np.random.default_rng(0).integers(0, len(flat), min(len(flat), 5000))]
        best: tuple[float, str] | None = None
        for pname, lut in PALETTES.items():
            med_k = float(np.median(_project(sample, lut)[1]))
            if best is None or med_k < best[0]:
                best = (med_k, pname)
        assert best is not None
        if best[0] <= _KNOWN_TOL:
            name = best[1]
            t, r, med = fit(PALETTES[name])
        else:
            name = "inferred"
            inferred = infer_palette(rgb)
            t, r, med = fit(inferred)
            # An inferred curve is oriented by luminance; where a known palette is close in shape, take
            # its orientation instead (it knows black-hot from white-hot).
            if best[0] <= 3 * _OFF_TOL:
                lut = PALETTES[best[1]]
                t_ends, _ = _project(inferred[[0, -1]], lut)
                if t_ends[0] > t_ends[1]:
                    t = 1.0 - t
            name_hint = best[1]
    else:
        name = _ALIASES.get(palette.lower(), palette.lower())
        t, r, med = fit(palette_lut(name))
    scalar = t[inverse].reshape(rgb.shape[:2]).astype(np.float32)
    resid = r[inverse]
    info: dict[str, Any] = {
        "palette": name,
        "residual_median": round(med, 3),
        "residual_p95": round(float(np.percentile(resid, 95)), 3),
        "off_palette_fraction": round(float(np.mean(resid > _OFF_TOL)), 5),
    }
    if name_hint is not None:
        info["nearest_known_palette"] = name_hint
    return scalar, info


# ------------------------------------------------------------------------------------------------
# Thermal images
# ------------------------------------------------------------------------------------------------
def _pnm_maxval(data: bytes) -> int | None:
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
    finite = a[np.isfinite(a)] if a.dtype.kind == "f" else a
    if finite.size == 0:
        return {"min": None, "max": None}
    lo, hi = finite.min(), finite.max()
    cast = float if a.dtype.kind == "f" else int
    return {"min": cast(lo), "max": cast(hi)}


def read_thermal(
    path: str | Path, mode: str = "auto", *, palette: str | np.ndarray = "auto"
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

    Returns:
        ``(array, info)``. ``info`` (JSON-friendly) holds ``path``, ``mode``, ``source`` ("dji_rjpeg",
        "flir_rjpeg", "grey", "palette", "luminance"), ``dtype``, ``shape`` [H, W], ``units`` ("raw
        counts", "grey levels", "palette position 0..1"), ``value_range`` (the nominal range to scale
        by: [0, 255], [0, maxval], [0, 1], or the observed [min, max] for raw counts and floats),
        ``min``/``max`` observed, and per source: ``camera``, ``palette``, ``residual_median``,
        ``off_palette_fraction``, ``maxval`` (PGM), ``visible_size`` (R-JPEG).

    Raises:
        ImageReadError: missing/undecodable file, or ``mode="raw"`` on a file without raw counts.
        ValueError: unknown mode or palette.
    """
    if mode not in THERMAL_MODES:
        raise ValueError(f"unknown thermal read mode {mode!r}; expected one of {', '.join(THERMAL_MODES)}")
    p = Path(path)
    data = _read_bytes(p)
    info: dict[str, Any] = {"path": str(p), "mode": mode}

    if mode in ("auto", "raw"):
        rad = _radiometric_from_bytes(data, p)
        if rad is not None:
            raw, extra = rad
            info.update(extra)
            info.update(units="raw counts", dtype=str(raw.dtype), shape=list(raw.shape), **_stats(raw))
            info["value_range"] = [info["min"], info["max"]]
            return raw, info

    img = _decode(data, p)
    maxval = _pnm_maxval(data)
    if maxval is not None:
        info["maxval"] = maxval
    if img.ndim == 3 and _is_grey_rgb(img):
        img = np.ascontiguousarray(img[..., 1])
        info["stored_as"] = "rgb"

    if img.ndim == 2:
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

    # colour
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
        out, pinfo = palette_to_scalar(rgb, palette)
        info.update(pinfo)
        info.update(source="palette", units="palette position 0..1", value_range=[0.0, 1.0])
        if mode == "auto" and pinfo["residual_median"] > _OFF_TOL / 2:
            # The colours do not lie on one curve: probably not a false-colour thermal image.
            out = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            info.update(source="luminance", units="grey levels", value_range=[0, 255],
                        warning=f"colours do not follow one palette curve (median distance "
                                f"{pinfo['residual_median']:.1f} RGB units); used luminance")
    info.update(dtype=str(out.dtype), shape=list(out.shape), **_stats(out))
    return out, info
