"""Edge refinement of tag corners: line fits to the outer border's edges, intersected at the corners.

Intensity profiles across the tag's outer border are sampled where the black region is at least two
cells deep; the centroid of each profile's derivative is unbiased under symmetric blur and a linear
background. A line per side is fitted to those edge points and neighbouring sides are intersected.
"""

from __future__ import annotations

import math

import numpy as np

from rgbt.detect.geometry import MAX_BLUR_PX, homographies_from_corners
from rgbt.utils import bilinear

__all__ = ["MAX_PROFILE_HALF_PX", "MAX_PROFILE_SAMPLES", "black_depth", "refine_edges"]

MAX_PROFILE_HALF_PX = 24.0  # half-length of one edge-refinement intensity profile
MAX_PROFILE_SAMPLES = 1_500_000  # intensity samples one edge pass takes at once (~20 arrays of them)

def black_depth(cells: np.ndarray) -> np.ndarray:
    """(4, n): for each side (TL→TR, TR→BR, BR→BL, BL→TL) and cell along it, how many cells deep the black
    region reaches inward from the outer edge."""
    n = cells.shape[0]
    out = np.zeros((4, n), np.int64)
    for s in range(4):
        r = np.rot90(cells, s)  # row 0 of r is side s, read in the side's direction
        white = ~r
        first_white = np.where(white.any(axis=0), white.argmax(axis=0), n)
        out[s] = first_white
    return out


def _side_samples(n: int, per_cell: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions u along a side (cell units) and their points in tag cell coordinates, (4, P, 2)."""
    frac = (np.arange(per_cell) + 0.5) / per_cell
    u = (np.arange(n)[:, None] + frac[None, :]).reshape(-1)
    z, f = np.zeros_like(u), np.full_like(u, n)
    pts = np.stack([np.stack([u, z], 1), np.stack([f, u], 1), np.stack([n - u, f], 1), np.stack([z, n - u], 1)])
    return u, pts


def refine_edges(gray: np.ndarray, corners: np.ndarray, depth: np.ndarray, n: int, gap_cells: float,
                 sign: float, sigma: float) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`_refine_edges_once` on groups of tags whose profiles stay within ``MAX_PROFILE_SAMPLES``
    samples (all at once for any usual board); the blur estimate is the median of the groups'."""
    reach = min(2.5 * sigma + 2.5, MAX_PROFILE_HALF_PX)
    per_tag = 4 * n * 5 * (2 * math.ceil(reach / 0.25) + 1)  # sides x profiles per side x samples, at most
    step = max(1, MAX_PROFILE_SAMPLES // per_tag)
    if len(corners) <= step:
        return _refine_edges_once(gray, corners, depth, n, gap_cells, sign, sigma)
    parts = [_refine_edges_once(gray, corners[a:a + step], depth[a:a + step], n, gap_cells, sign, sigma)
             for a in range(0, len(corners), step)]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            float(np.median([p[2] for p in parts])))


def _refine_edges_once(gray: np.ndarray, corners: np.ndarray, depth: np.ndarray, n: int, gap_cells: float,
                       sign: float, sigma: float) -> tuple[np.ndarray, np.ndarray, float]:
    """One pass of edge-based refinement, vectorized over tags and sides.

    Returns (corners (N, 4, 2), ok (N,), blur sigma estimate in px).
    """
    N = len(corners)
    A = corners
    B = np.roll(corners, -1, axis=1)
    L = np.linalg.norm(B - A, axis=2)  # (N, 4) side lengths
    e = (B - A) / np.maximum(L, 1e-9)[..., None]
    nrm = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    flip = np.einsum("nsi,nsi->ns", nrm, 0.5 * (A + B) - corners.mean(axis=1)[:, None, :]) < 0
    nrm[flip] *= -1  # outward
    bit = L / n  # px per cell along each side

    per_cell = int(np.clip(np.ceil(np.median(bit) / 2), 2, 5))  # a profile every ~2 px along the side
    u, cell_pts = _side_samples(n, per_cell)
    H = homographies_from_corners(corners, n)
    hom = np.concatenate([cell_pts, np.ones(cell_pts.shape[:2] + (1,))], axis=2)
    img_pts = np.einsum("nij,spj->nspi", H, hom)
    base = img_pts[..., :2] / img_pts[..., 2:3]  # (N, 4, P, 2)

    # How far the black region reaches inward, taking the minimum over the cells within a blur width
    # along the side (a shallower neighbour's inner edge bleeds in sideways).
    lat = (sigma + 0.25) / np.maximum(bit, 1e-9)  # (N, 4) cells
    ui = u[None, None, :]
    cells_at = [np.clip(np.floor(ui + d * lat[..., None]), 0, n - 1).astype(np.intp) for d in (-1, 0, 1)]
    nn, ss = np.meshgrid(np.arange(N), np.arange(4), indexing="ij")
    deff = np.minimum.reduce([depth[nn[..., None], ss[..., None], c] for c in cells_at])  # (N, 4, P)
    h_fin = max(1.0, 1.5 * sigma)
    clean_in = deff * bit[..., None] - 2.0 * sigma
    clean_out = gap_cells * bit[..., None] - 2.0 * sigma
    clean = np.minimum(clean_in, clean_out)
    usable = clean >= h_fin
    end = (sigma + 0.5) / np.maximum(bit, 1e-9)  # near a corner the perpendicular side blurs in
    usable &= (ui > end[..., None]) & (ui < n - end[..., None])
    h0 = np.minimum(2.5 * sigma + 1.5, clean)  # first window: wide enough to catch a ~1.5 px error
    # profiles never longer than 2 * MAX_PROFILE_HALF_PX, whatever the blur or the tag's size
    h0 = np.minimum(h0, MAX_PROFILE_HALF_PX - 1.0)
    reach = np.minimum(np.minimum(clean, h0 + 1.0), MAX_PROFILE_HALF_PX)
    usable &= h_fin <= reach

    step = 0.25
    ni, si, pi = np.nonzero(usable)
    if len(ni) == 0:
        return corners.copy(), np.zeros(N, bool), sigma
    K = int(np.ceil(float(reach[ni, si, pi].max()) / step))
    offs = np.arange(-K, K + 1) * step
    b = base[ni, si, pi]
    nv = nrm[ni, si]
    prof = bilinear(gray, b[:, None, 0] + offs[None, :] * nv[:, None, 0],
                    b[:, None, 1] + offs[None, :] * nv[:, None, 1])
    g = sign * np.diff(prof, axis=1)  # derivative at midpoints: positive across dark→bright (outward)
    gm = 0.5 * (offs[1:] + offs[:-1])
    rq = reach[ni, si, pi][:, None]
    inside = np.abs(gm)[None, :] <= rq
    c = np.zeros(len(b))
    hq0 = h0[ni, si, pi]
    for it in range(7):
        # window shrinks from the wide start to its final half-width; the centroid of the derivative
        # inside a window centred on the edge is unbiased for symmetric blur and any linear background
        hq = np.maximum(h_fin, hq0 * (0.5 ** it))[:, None] if it < 4 else np.full((len(b), 1), h_fin)
        w = np.clip((hq + step / 2 - np.abs(gm[None, :] - c[:, None])) / step, 0.0, 1.0) * inside
        sw = (w * g).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c_new = (w * g * gm[None, :]).sum(axis=1) / sw
        c_new = np.where(np.isfinite(c_new), np.clip(c_new, -rq[:, 0], rq[:, 0]), 0.0)
        done = it >= 4 and np.max(np.abs(c_new - c)) < 1e-3
        c = c_new
        if done:
            break
    hq = np.full((len(b), 1), h_fin)
    w = np.clip((hq + step / 2 - np.abs(gm[None, :] - c[:, None])) / step, 0.0, 1.0) * inside
    sw = (w * g).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = (w * g * (gm[None, :] - c[:, None]) ** 2).sum(axis=1) / sw
    good = sw > 0
    if good.any():
        good &= sw > 0.3 * np.median(sw[good])
    good &= np.abs(c) < rq[:, 0] - 0.25
    sig_est = _blur_from_variance(var, good, h_fin, sigma)

    # Per side: edge offset d(t) along the side, t in [0, 1]; a straight line, outliers dropped twice.
    # (Parabolas, to follow lens distortion, measured no better here: 0.071 against 0.066 px RMS on the
    # synthetic RGB views; the template fit carries side bows where tags are small and distortion strong.)
    sid = ni * 4 + si
    t = np.einsum("qi,qi->q", b - A[ni, si], e[ni, si]) / np.maximum(L[ni, si], 1e-9)
    keep = good.copy()
    for _ in range(2):
        coef, okfit = _fit_lines(sid, t, c, keep, 4 * N)
        res = c - coef[sid, 0] * t - coef[sid, 1]
        n_keep = np.maximum(np.bincount(sid[keep], minlength=4 * N), 1)
        r2 = np.bincount(sid[keep], res[keep] ** 2, minlength=4 * N) / n_keep
        thr = np.maximum(3.0 * np.sqrt(r2), 0.15)
        keep = good & (np.abs(res) <= thr[sid])
    coef, okfit = _fit_lines(sid, t, c, keep, 4 * N)
    coef = coef.reshape(N, 4, 2)
    ok = okfit.reshape(N, 4).all(axis=1)

    out, ok = _intersect_sides(corners, nrm, e, L, coef, ok, bit)
    return out, ok, sig_est


def _blur_from_variance(var: np.ndarray, good: np.ndarray, h_fin: float, sigma: float) -> float:
    """Blur sigma (px) from the variances of the edge profiles' derivatives in windows of half-width
    ``h_fin``; ``sigma`` when fewer than 8 profiles are good."""
    # truncating a Gaussian derivative at +-h shrinks its variance; undo that for the blur estimate
    sig_est = sigma
    if good.sum() >= 8:
        v = float(np.median(var[good]))
        sig_est = float(np.sqrt(max(v, 0.01)))
        for _ in range(5):
            a = h_fin / sig_est
            shrink = 1 - 2 * a * math.exp(-a * a / 2) / (math.sqrt(2 * math.pi) * math.erf(a / math.sqrt(2)))
            sig_est = float(np.sqrt(max(v / max(shrink, 0.2), 0.01)))
        sig_est = min(sig_est, MAX_BLUR_PX) if math.isfinite(sig_est) else sigma
    return sig_est


def _intersect_sides(corners: np.ndarray, nrm: np.ndarray, e: np.ndarray, L: np.ndarray, coef: np.ndarray,
                     ok: np.ndarray, bit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners (N, 4, 2) where neighbouring fitted side lines meet, and ok (N,); corners that are not finite
    or moved too far keep their input position.

    ``nrm``, ``e``: (N, 4, 2) outward normals and unit directions of the sides (side s from corner s);
    ``L``, ``bit``: (N, 4) side lengths and px per cell; ``coef``: (N, 4, 2) fitted offsets (c1, c0).
    """
    A = corners
    # Each side's edge is the line {X : a.X = beta} with a = n - (c1 / L) e (the fitted offset d = c1 t + c0
    # from the chord, t = e.(X - A) / L); corner s is where side s-1 meets side s.
    c1, c0 = coef[..., 0], coef[..., 1]
    a_vec = nrm - (c1 / np.maximum(L, 1e-9))[..., None] * e  # (N, 4, 2)
    beta = c0 + np.einsum("nsi,nsi->ns", a_vec, A)
    a1, b1 = np.roll(a_vec, 1, axis=1), np.roll(beta, 1, axis=1)  # side s-1 for every corner s
    det = a1[..., 0] * a_vec[..., 1] - a1[..., 1] * a_vec[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([(b1 * a_vec[..., 1] - a1[..., 1] * beta) / det,
                        (a1[..., 0] * beta - b1 * a_vec[..., 0]) / det], axis=-1)
    ok &= np.isfinite(out).all(axis=(1, 2))
    move = np.linalg.norm(np.nan_to_num(out - corners, nan=1e9), axis=2).max(axis=1)
    ok &= move <= np.maximum(3.0, bit.min(axis=1))  # the decoder can be off by ~3 px on Kalibr grids
    out[~ok] = corners[~ok]
    return out, ok


def _fit_lines(sid: np.ndarray, t: np.ndarray, d: np.ndarray, keep: np.ndarray, n_sides: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line d = c1 t + c0 per side. Returns (coefficients (S, 2) as (c1, c0), ok (S,))."""
    s, tt, dd = sid[keep], t[keep], d[keep]
    n = np.bincount(s, minlength=n_sides).astype(np.float64)
    st, stt = np.bincount(s, tt, n_sides), np.bincount(s, tt * tt, n_sides)
    sd, std = np.bincount(s, dd, n_sides), np.bincount(s, tt * dd, n_sides)
    det = n * stt - st * st
    ok = (n >= 3) & (np.abs(det) > 1e-9 * np.maximum(n * n, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        c1 = np.where(ok, (n * std - st * sd) / det, 0.0)
        c0 = np.where(ok, (sd - c1 * st) / np.maximum(n, 1), 0.0)
    return np.column_stack([c1, c0]), ok
