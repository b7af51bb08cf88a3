"""False-colour ("palette") thermal images: known palettes, palettes inferred from an image, and the scalar
a palette image encodes (by projecting each colour onto the palette's colour curve).

Luminance would not do: iron and rainbow palettes are not monotonic in brightness.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from rgbt.errors import PaletteError

__all__ = [
    "KNOWN_PALETTE_TOL",
    "OFF_PALETTE_TOL",
    "PALETTES",
    "infer_palette",
    "palette_lut",
    "palette_to_scalar",
]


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
# logos, a colour bar's frame); a known palette is accepted when the median pixel is within KNOWN_PALETTE_TOL.
OFF_PALETTE_TOL = 30.0
KNOWN_PALETTE_TOL = 8.0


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

    Raises:
        PaletteError: the image has fewer than two distinct colours, or its colours form no curve.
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
        raise PaletteError("the image has fewer than two distinct colours; no palette to infer")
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
        raise PaletteError("the image's colours do not form a curve; no palette to infer")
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
        if best[0] <= KNOWN_PALETTE_TOL:
            name = best[1]
            t, r, med = fit(PALETTES[name])
        else:
            name = "inferred"
            inferred = infer_palette(rgb)
            t, r, med = fit(inferred)
            # An inferred curve is oriented by luminance; where a known palette is close in shape, take
            # its orientation instead (it knows black-hot from white-hot).
            if best[0] <= 3 * OFF_PALETTE_TOL:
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
        "off_palette_fraction": round(float(np.mean(resid > OFF_PALETTE_TOL)), 5),
    }
    if name_hint is not None:
        info["nearest_known_palette"] = name_hint
    return scalar, info
