"""Template refinement of tag corners: a blurred model of each whole tag (its known code) fitted to the image.

Levenberg-Marquardt over a homography per tag (updated compositionally in centred tag coordinates), a bow
of each pair of opposite sides (lens distortion across the tag) and the photometry (plate level, tilt and
curvature, contrast and its tilt, blur). Every edge of the code contributes, so the fit stays accurate on
small (2–4 px per cell), blurred thermal tags where the border alone has few clean profiles.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from rgbt.detect.geometry import MAX_BLUR_PX, homographies_from_corners, sane_quads
from rgbt.detect.result import quad_centres

__all__ = ["MAX_TAG_WINDOW_PX", "MAX_TEMPLATE_BATCH_PX", "refine_template", "template_batches", "template_windows"]

MAX_TAG_WINDOW_PX = 160_000  # template-fit window of one tag (~400 px across; larger tags: edges alone)
MAX_TEMPLATE_BATCH_PX = 2_000_000  # pixels one template fit works on at once (measured ~0.4 GB resident)

def _project(Hi: np.ndarray, x: np.ndarray, y: np.ndarray, grads: bool = False) -> tuple[np.ndarray, ...]:
    """Tag cell coordinates (pu, pv) of pixels; with ``grads`` also the lengths of their image gradients.

    Hi: (9, P) inverse tag homography entries (row-major) per pixel; x, y: (P,).
    """
    den = Hi[6] * x + Hi[7] * y + Hi[8]
    pu = (Hi[0] * x + Hi[1] * y + Hi[2]) / den
    pv = (Hi[3] * x + Hi[4] * y + Hi[5]) / den
    if not grads:
        return pu, pv
    gu = np.hypot(Hi[0] - pu * Hi[6], Hi[1] - pu * Hi[7]) / np.abs(den)
    gv = np.hypot(Hi[3] - pv * Hi[6], Hi[4] - pv * Hi[7]) / np.abs(den)
    return pu, pv, gu, gv


class _TagModel:
    """Blurred coverage of tags' known cell patterns, rendered per tag on a fine grid in tag coordinates.

    Each tag's pattern is drawn at ``R`` samples per cell with a ``margin`` of white cells around it and
    blurred with that tag's blur expressed in cells (per axis, from the local image scale), so sampling
    the model at a pixel is a bilinear lookup; gradients and the blur derivative come from the grid.
    """

    def __init__(self, cells: np.ndarray, R: int, margin: int = 2) -> None:
        T, n, _ = cells.shape
        self.n, self.R, self.m = n, R, margin
        G = (n + 2 * margin) * R
        base = np.zeros((T, G, G), np.float32)
        big = np.kron(cells.astype(np.float32), np.ones((1, R, R), np.float32))
        base[:, margin * R:(margin + n) * R, margin * R:(margin + n) * R] = big
        self.base = base
        self._grids: np.ndarray | None = None
        self._su = self._sv = np.zeros(0)

    def render(self, su: np.ndarray, sv: np.ndarray, tags: np.ndarray | None = None) -> np.ndarray:
        """(T, G, G) blurred grids for per-tag blur widths in cells (su along u, sv along v).

        Tags whose blur is within 0.2% of the one their grid was rendered with keep their grid. With ``tags``
        (indices, after a first call for all tags), ``su`` and ``sv`` are those tags' widths and only their
        grids are brought up to date; the others are returned as they were.
        """
        su, sv = np.asarray(su, np.float64), np.asarray(sv, np.float64)
        if tags is not None and self._grids is None:
            raise ValueError("the first render is of every tag")
        out = self._grids.copy() if self._grids is not None else np.empty_like(self.base)
        at = np.arange(len(su)) if tags is None else np.asarray(tags)
        redo = np.ones(len(su), bool)
        if self._grids is not None:
            redo = (np.abs(su / self._su[at] - 1) > 2e-3) | (np.abs(sv / self._sv[at] - 1) > 2e-3)
        for j in np.nonzero(redo)[0]:
            lim = 0.5 * self.base.shape[1]
            sx = float(np.clip(su[j] * self.R, 0.3, lim)) if np.isfinite(su[j]) else lim
            sy = float(np.clip(sv[j] * self.R, 0.3, lim)) if np.isfinite(sv[j]) else lim
            k = at[j]
            out[k] = cv2.GaussianBlur(self.base[k], (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_CONSTANT)
        if self._grids is None:
            self._su, self._sv = su.copy(), sv.copy()
        else:  # the blur each grid was rendered with (not the last one asked for: small steps add up)
            self._su[at[redo]], self._sv[at[redo]] = su[redo], sv[redo]
        self._grids = out
        return out

    def sample(self, grids: np.ndarray, tag_of: np.ndarray, pu: np.ndarray, pv: np.ndarray,
               su: np.ndarray | None = None, sv: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """B at tag coordinates; with per-tag blur widths also dB/dpu, dB/dpv and dB/dlog(sigma)."""
        R, m = self.R, self.m
        G = grids.shape[1]
        gx = np.clip(np.nan_to_num((pu + m) * R - 0.5), 1.0, G - 2.01)  # float32-safe bound
        gy = np.clip(np.nan_to_num((pv + m) * R - 0.5), 1.0, G - 2.01)
        x0, y0 = gx.astype(np.intp), gy.astype(np.intp)
        fx, fy = gx - x0, gy - y0
        flat = grids.reshape(-1)
        idx = tag_of * (G * G) + y0 * G + x0
        a, b = flat[idx], flat[idx + 1]
        c, d = flat[idx + G], flat[idx + G + 1]
        top, bot = a + (b - a) * fx, c + (d - c) * fx
        B = top + (bot - top) * fy
        if su is None:
            return (B,)
        dBu = ((b - a) * (1 - fy) + (d - c) * fy) * R
        dBv = (bot - top) * R
        # heat equation: d/dlog(k) of a blur scaled by k is su^2 B_uu + sv^2 B_vv (grid second differences)
        l_, r_ = flat[idx - 1], flat[idx + 2]
        u_, w_ = flat[idx - G], flat[idx + 2 * G]
        Buu = 0.5 * ((l_ - 2 * a + b) + (a - 2 * b + r_)) * R * R
        Bvv = 0.5 * ((u_ - 2 * a + c) + (a - 2 * c + w_)) * R * R
        dBs = su[tag_of] ** 2 * Buu + sv[tag_of] ** 2 * Bvv
        return B, dBu, dBv, dBs


def refine_template(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, gap_cells: float, sigma: float,
                    iterations: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fit a blurred model of each whole tag (its known code) to the image by Levenberg-Marquardt.

    Geometry per tag: a homography (updated compositionally in centred tag coordinates) plus a bow of each
    pair of opposite sides, ``x = H(p) + f(p_u) k1 + f(p_v) k2`` with ``f(s) = 4 s (n - s) / n^2`` (zero
    at the corners, 1 mid-side), which follows lens distortion across the tag. Photometry: plate level
    and tilt, contrast, blur. Every edge of the code contributes, so the fit stays accurate on small
    (2–4 px per cell), blurred tags where the border alone has few clean profiles.

    Memory is bounded whatever the corners say: degenerate quads (:func:`sane_quads`) and tags whose window
    exceeds ``MAX_TAG_WINDOW_PX`` are not fitted (``ok`` False), the model grid has at most 20 samples per
    cell, blur widths are clipped to the grid, and tags are fitted in batches of at most
    ``MAX_TEMPLATE_BATCH_PX`` pixels.

    Returns (corners (T, 4, 2), centres (T, 2) = the model's tag centre, ok (T,), blur sigma px (T,)).
    """
    T, n = len(corners), cells.shape[1]
    sigma = float(np.clip(sigma, 0.2, MAX_BLUR_PX)) if math.isfinite(sigma) else 1.0
    out = (corners.copy(), quad_centres(corners), np.zeros(T, bool), np.full(T, sigma))
    if T == 0:
        return out
    g_out = float(np.clip(0.5 * gap_cells, 0.25, 1.0))  # quiet zone outside the tag used, in cells
    win = template_windows(corners, n, g_out, (gray.shape[1], gray.shape[0]))
    for batch in template_batches(win):
        res = _refine_template_batch(gray, corners[batch], cells[batch], gap_cells, sigma, win[batch], iterations)
        for o, r in zip(out, res, strict=True):
            o[batch] = r
    return out


def template_windows(corners: np.ndarray, n: int, g_out: float, size: tuple[int, int]) -> np.ndarray:
    """(T, 4) int pixel windows x0, y0, x1, y1 (inclusive) the template fit reads per tag; all -1 where it
    reads none: a degenerate quad, a window off the image, or one over ``MAX_TAG_WINDOW_PX`` (a tag larger
    than ~400 px across is refined well by its edges alone). Bounds are clipped in floating point before any
    integer conversion, so huge or non-finite corners cannot overflow into a large window."""
    T = len(corners)
    w_img, h_img = size
    out = np.full((T, 4), -1, np.int64)
    sane = sane_quads(corners, size)
    if not sane.any():
        return out
    ring = np.array([[-g_out, -g_out], [n + g_out, -g_out], [n + g_out, n + g_out], [-g_out, n + g_out]])
    H = homographies_from_corners(corners[sane], n)
    hom = np.concatenate([ring, np.ones((4, 1))], axis=1)
    r = np.einsum("tij,cj->tci", H, hom)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = r[..., :2] / r[..., 2:]
    ok = np.isfinite(r).all(axis=(1, 2)) & (np.abs(r) < 1e7).all(axis=(1, 2))
    r = np.where(np.isfinite(r), r, 0.0)
    lo = np.clip(np.floor(r.min(axis=1)), 0, [w_img, h_img])
    hi = np.clip(np.ceil(r.max(axis=1)), -1, [w_img - 1, h_img - 1])
    area = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0) * np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    ok &= (hi >= lo).all(axis=1) & (area <= MAX_TAG_WINDOW_PX)
    idx = np.nonzero(sane)[0][ok]
    out[idx] = np.concatenate([lo[ok], hi[ok]], axis=1).astype(np.int64)
    return out


def template_batches(win: np.ndarray, budget: int | None = None) -> list[np.ndarray]:
    """Tags with a window, grouped in order so that no group reads more than ``budget`` pixels (default
    ``MAX_TEMPLATE_BATCH_PX``; a single window is at most ``MAX_TAG_WINDOW_PX``)."""
    budget = MAX_TEMPLATE_BATCH_PX if budget is None else int(budget)
    area = np.where(win[:, 0] >= 0, (win[:, 2] - win[:, 0] + 1) * (win[:, 3] - win[:, 1] + 1), 0)
    batches: list[np.ndarray] = []
    cur: list[int] = []
    total = 0
    for k in np.nonzero(area > 0)[0]:
        if cur and total + area[k] > budget:
            batches.append(np.array(cur))
            cur, total = [], 0
        cur.append(int(k))
        total += int(area[k])
    if cur:
        batches.append(np.array(cur))
    return batches


class _Pixels:
    """The pixels of some tags of a :class:`_TemplateFit` (in its order: grouped by tag, ascending): the tags
    ``tags`` (k,), their pixels' coordinates, photometric basis, observed values and tag (``tag_of``, the
    batch's tag index), and per tag the pixel count and its range ``starts:ends`` in these arrays."""

    FIELDS = ("x", "y", "dx", "dy", "dxx", "dxy", "dyy", "obs", "tag_of")

    def __init__(self, tags: np.ndarray, counts: np.ndarray, **arrays: np.ndarray) -> None:
        self.tags, self.counts = tags, counts
        self.ends = np.cumsum(counts)
        self.starts = self.ends - counts
        for name in self.FIELDS:
            setattr(self, name, arrays[name])

    def keep(self, tags: np.ndarray) -> tuple[_Pixels, np.ndarray]:
        """The pixels of ``tags`` (a subset of this set's tags, ascending) and the mask (P,) that selects them."""
        m = np.isin(self.tag_of, tags)
        counts = self.counts[np.isin(self.tags, tags)]
        return _Pixels(tags, counts, **{f: getattr(self, f)[m] for f in self.FIELDS}), m

    def rep(self, a: np.ndarray) -> np.ndarray:
        """Per-tag rows (k, c) → per-pixel rows (c, P), float32."""
        return np.repeat(a.T.astype(np.float32), self.counts, axis=1)


class _TemplateFit:
    """One batch of tags fitted together (:func:`refine_template`): the pixels each tag's fit reads, the tag
    model, the photometric basis, and the Levenberg-Marquardt steps over all tags at once.

    Per tag the state is a homography ``H`` (3, 3) tag cells → image, the side bows ``bow`` (4,) and the
    photometry ``phot`` (NPHOT,); pixels are grouped by tag (``tag_of`` ascending).
    """

    # photometry: plate level a, its tilt (gx, gy), contrast b, log blur, then the plate's curvature
    # (qxx, qxy, qyy) and the contrast's tilt (bx, by): an unevenly heated board is not flat over a tag
    NPHOT = 10
    NP = 12 + NPHOT  # 8 homography increments and 4 bow terms before the photometry

    def __init__(self, gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, gap_cells: float, sigma: float,
                 win: np.ndarray) -> None:
        T, n = len(corners), cells.shape[1]
        self.T, self.n, self.half, self.corners = T, n, n / 2.0, corners
        self.H = homographies_from_corners(corners, n)
        self.bit = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).min(axis=1) / n
        self.tag_of: np.ndarray | None = None
        if self._select_pixels(gray, cells, gap_cells, sigma, win):
            self._start(gray, sigma)

    def _select_pixels(self, gray: np.ndarray, cells: np.ndarray, gap_cells: float, sigma: float,
                       win: np.ndarray) -> bool:
        """The pixels of each window the blurred pattern can reach, and the tag model; False without any."""
        T, n, H = self.T, self.n, self.H
        g_out = float(np.clip(0.5 * gap_cells, 0.25, 1.0))  # quiet zone outside the tag used, in cells
        xs_l, ys_l, tag_l = [], [], []
        for k in range(T):
            x0, y0, x1, y1 = (int(v) for v in win[k])
            yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
            xs_l.append(xx.ravel())
            ys_l.append(yy.ravel())
            tag_l.append(np.full(xx.size, k))
        if not xs_l:
            return False
        xi, yi, tag_of = np.concatenate(xs_l), np.concatenate(ys_l), np.concatenate(tag_l)
        x, y = xi.astype(np.float64), yi.astype(np.float64)
        pu, pv, gu, gv = _project(np.ascontiguousarray(np.linalg.inv(H).reshape(T, 9)[tag_of].T), x, y, grads=True)
        out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)
        sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~(out_u & out_v)
        cnt0 = np.maximum(np.bincount(tag_of, minlength=T), 1)
        gu_t = np.bincount(tag_of, gu, T) / cnt0  # cells per pixel along u, per tag
        gv_t = np.bincount(tag_of, gv, T) / cnt0
        g_min = float(min(gu_t.min(), gv_t.min()))
        sig_cells = max(0.05, sigma * g_min) if math.isfinite(g_min) and g_min > 0 else 0.05
        R = int(np.clip(math.ceil(2.5 / sig_cells), 4, 20))  # model grid: (n + 4) * R <= 280 samples across
        model = _TagModel(cells, R, margin=2)
        # keep pixels the blurred pattern can reach (its edges), with room for the initial error
        s_sel = 1.5 * sigma + 1.0
        B_sel = model.sample(model.render(s_sel * gu_t, s_sel * gv_t), tag_of, pu, pv)[0]
        sel &= (B_sel > 0.002) & (B_sel < 0.998)
        self.xi, self.yi, self.tag_of, self.pu, self.pv = xi[sel], yi[sel], tag_of[sel], pu[sel], pv[sel]
        self.x, self.y = self.xi.astype(np.float32), self.yi.astype(np.float32)
        self.gu_t, self.gv_t, self.model = gu_t, gv_t, model
        return True

    def _start(self, gray: np.ndarray, sigma: float) -> None:
        """Pixel groups, the photometric basis and the initial photometry from the initial geometry."""
        T, tag_of, x, y, corners = self.T, self.tag_of, self.x, self.y, self.corners
        counts = np.bincount(tag_of, minlength=T)
        self.counts, self.few = counts, counts < 30
        obs = gray[self.yi, self.xi].astype(np.float32)
        xc = np.bincount(tag_of, x, T) / np.maximum(counts, 1)
        yc = np.bincount(tag_of, y, T) / np.maximum(counts, 1)
        sc = np.maximum(np.linalg.norm(corners[:, 0] - corners[:, 2], axis=1), 1.0)
        dx = ((x - xc[tag_of]) / sc[tag_of]).astype(np.float32)
        dy = ((y - yc[tag_of]) / sc[tag_of]).astype(np.float32)
        self.obs, self.dx, self.dy = obs, dx, dy
        self.dxx, self.dxy, self.dyy = dx * dx, dx * dy, dy * dy
        self.all = _Pixels(np.arange(T), counts, **{f: getattr(self, f) for f in _Pixels.FIELDS})

        # initial photometry from the initial geometry
        model = self.model
        B0 = model.sample(model.render(sigma * self.gu_t, sigma * self.gv_t), tag_of, self.pu, self.pv)[0]
        wa, wb = np.bincount(tag_of, 1 - B0, T), np.bincount(tag_of, B0, T)
        a0 = np.bincount(tag_of, (1 - B0) * obs, T) / np.maximum(wa, 1e-9)
        d0 = np.bincount(tag_of, B0 * obs, T) / np.maximum(wb, 1e-9)
        self.a0, self.d0 = a0, d0
        self.bow = np.zeros((T, 4))
        self.phot = np.zeros((T, self.NPHOT))
        self.phot[:, 0], self.phot[:, 3], self.phot[:, 4] = a0, a0 - d0, math.log(max(sigma, 0.3))
        self.log_sig_lo, self.log_sig_hi = math.log(0.2), np.log(np.maximum(1.0, self.bit))
        half = self.half
        self.Nc = np.array([[1 / half, 0, -1.0], [0, 1 / half, -1.0], [0, 0, 1]])  # p -> centred p'
        self.Nc_inv = np.linalg.inv(self.Nc)
        self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], np.float64)

    def evaluate(self, H: np.ndarray, bow: np.ndarray, phot: np.ndarray, grads: bool, px: _Pixels | None = None
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Model intensities (P,) and, with ``grads``, the Jacobian (NP, P) of the state ``H, bow, phot``, on the
        pixels ``px`` (default: every tag's; the state's rows are those of ``px.tags``). A pixel's values depend
        only on its own tag's state, so they are the same whichever other tags the set holds."""
        px = self.all if px is None else px
        x, y, n, half, tag_of, model = px.x, px.y, self.n, self.half, px.tag_of, self.model
        dx, dy, dxx, dxy, dyy = px.dx, px.dy, px.dxx, px.dxy, px.dyy
        rep = px.rep
        hi = rep(np.linalg.inv(H).reshape(len(px.tags), 9))
        xx_, yy_ = x, y
        pu, pv = _project(hi, x, y)
        fu, fv = 4 * pu * (n - pu) / n**2, 4 * pv * (n - pv) / n**2
        if np.any(bow):
            kk = rep(bow)
            for _ in range(3):  # fixed point of H(p) = x - bow(p); the bow is a fraction of a pixel
                xx_, yy_ = x - fu * kk[0] - fv * kk[2], y - fu * kk[1] - fv * kk[3]
                pu, pv = _project(hi, xx_, yy_)
                fu, fv = 4 * pu * (n - pu) / n**2, 4 * pv * (n - pv) / n**2
        s = np.exp(phot[:, 4])
        su, sv = s * self.gu_t[px.tags], s * self.gv_t[px.tags]
        grids = model.render(su, sv, px.tags)
        su_t, sv_t = np.zeros(self.T), np.zeros(self.T)  # per tag of the batch, for the lookup by tag_of
        su_t[px.tags], sv_t[px.tags] = su, sv
        res = model.sample(grids, tag_of, pu, pv, su_t if grads else None, sv_t)
        t = rep(phot)
        contrast = t[3] + t[8] * dx + t[9] * dy
        I = t[0] + t[1] * dx + t[2] * dy + t[5] * dxx + t[6] * dxy + t[7] * dyy - contrast * res[0]
        if not grads:
            return I, None
        _, dBu, dBv, dBs = res
        # dp/dx of the homography part (for the bow columns)
        den = hi[6] * xx_ + hi[7] * yy_ + hi[8]
        j00, j01 = (hi[0] - pu * hi[6]) / den, (hi[1] - pu * hi[7]) / den
        j10, j11 = (hi[3] - pv * hi[6]) / den, (hi[4] - pv * hi[7]) / den
        qu, qv = (pu - half) / half, (pv - half) / half
        # compositional homography increment in centred tag coordinates: dp/d(delta) = -half * dW/d(delta)
        gu_ = (contrast * half) * dBu
        gv_ = (contrast * half) * dBv
        J = np.empty((self.NP, len(x)), np.float32)
        J[0], J[1], J[2] = gu_ * qu, gu_ * qv, gu_
        J[3], J[4], J[5] = gv_ * qu, gv_ * qv, gv_
        J[6] = -(gu_ * qu + gv_ * qv) * qu
        J[7] = -(gu_ * qu + gv_ * qv) * qv
        gb = -contrast
        J[8] = -gb * (dBu * j00 + dBv * j10) * fu
        J[9] = -gb * (dBu * j01 + dBv * j11) * fu
        J[10] = -gb * (dBu * j00 + dBv * j10) * fv
        J[11] = -gb * (dBu * j01 + dBv * j11) * fv
        J[12] = 1.0
        J[13] = dx
        J[14] = dy
        J[15] = -res[0]
        J[16] = gb * dBs
        J[17], J[18], J[19] = dxx, dxy, dyy
        J[20], J[21] = -dx * res[0], -dy * res[0]
        return I, J

    def apply(self, H: np.ndarray, bow: np.ndarray, phot: np.ndarray, step: np.ndarray,
              tags: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state after a step (T, NP): composed homographies, bows and photometry (blur kept physical); with
        ``tags``, the state and step are those tags' rows."""
        d = step[:, :8]
        M = np.zeros((len(step), 3, 3))
        M[:, 0, 0], M[:, 0, 1], M[:, 0, 2] = 1 + d[:, 0], d[:, 1], d[:, 2]
        M[:, 1, 0], M[:, 1, 1], M[:, 1, 2] = d[:, 3], 1 + d[:, 4], d[:, 5]
        M[:, 2, 0], M[:, 2, 1], M[:, 2, 2] = d[:, 6], d[:, 7], 1.0
        Hn = H @ self.Nc_inv[None] @ M @ self.Nc[None]
        pn = phot + step[:, 12:]
        hi = self.log_sig_hi if tags is None else self.log_sig_hi[tags]
        pn[:, 4] = np.clip(pn[:, 4], self.log_sig_lo, hi)  # blur stays physical: 0.2 px to ~a cell
        return Hn / Hn[:, 2:3, 2:3], bow + step[:, 8:12], pn

    def tag_cost(self, I: np.ndarray, px: _Pixels | None = None) -> np.ndarray:
        """Sum of squared residuals per tag of ``px`` (default every tag: (T,))."""
        px = self.all if px is None else px
        r = px.obs - I
        return np.bincount(px.tag_of, r * r, self.T)[px.tags]

    def quad_of(self, Hm: np.ndarray) -> np.ndarray:
        """Tag corners (T, 4, 2) of homographies (T, 3, 3)."""
        p = np.einsum("tij,cj->tci", Hm, self.csq)
        return p[..., :2] / p[..., 2:]

    def solve(self, iterations: int) -> None:
        """Levenberg-Marquardt per tag, all tags at once, with a trust region on the corners' moves.

        Each step works on the pixels of the tags not done yet only (``px``): a tag's residuals, Jacobian and
        step depend on its own pixels and state alone, so a done tag is left out without changing the others."""
        H, bow, phot, bit = self.H, self.bow, self.phot, self.bit
        done = self.few.copy()
        lam = np.full(self.T, 1e-3)
        cost = np.zeros(self.T)
        px = self.all.keep(np.nonzero(~done)[0])[0]
        I, J = self.evaluate(H[px.tags], bow[px.tags], phot[px.tags], True, px)
        cost[px.tags] = self.tag_cost(I, px)
        eye = np.eye(self.NP)
        for _ in range(iterations):
            a = px.tags
            if len(a) == 0:
                break
            r = px.obs - I
            ranges = list(zip(px.starts, px.ends, strict=True))
            JtJ = np.stack([J[:, s:e] @ J[:, s:e].T for s, e in ranges]).astype(np.float64)
            Jtr = np.stack([J[:, s:e] @ r[s:e] for s, e in ranges]).astype(np.float64)
            D = np.einsum("tii->ti", JtJ) + 1e-12
            Amat = JtJ + lam[a, None, None] * D[:, :, None] * eye[None]
            step = np.linalg.solve(Amat, Jtr[..., None])[..., 0]
            Hn, bn, pn = self.apply(H[a], bow[a], phot[a], step, a)
            I_new, _ = self.evaluate(Hn, bn, pn, False, px)
            cost_new = self.tag_cost(I_new, px)
            # trust region: a step that moves a corner by more than ~0.4 cell is a jump to another basin
            jump = np.linalg.norm(self.quad_of(Hn) - self.quad_of(H[a]), axis=2).max(axis=1)
            better = (cost_new < cost[a]) & (jump <= np.maximum(1.0, 0.4 * bit[a]))
            H[a[better]], bow[a[better]], phot[a[better]] = Hn[better], bn[better], pn[better]
            lam[a] = np.where(better, lam[a] * 0.3, lam[a] * 10.0)
            # a tag is done once its corners stop moving, or when no step helps even with heavy damping
            done[a] |= (better & (jump < 5e-3)) | (~better & (lam[a] > 1e6))
            if done.all():
                break
            if done[a].any():  # the tags still going, and their pixels
                px, m = px.keep(a[~done[a]])
                I, J = I[m], J[:, m]
            if better.any():  # (as with every tag: a tag done in this step still counts)
                I, J = self.evaluate(H[px.tags], bow[px.tags], phot[px.tags], True, px)
                cost[px.tags] = self.tag_cost(I, px)

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(corners (T, 4, 2), centres (T, 2), ok (T,), blur sigma px (T,)); tags not ok keep their input."""
        H, bow, phot, corners, bit, n, half = self.H, self.bow, self.phot, self.corners, self.bit, self.n, self.half
        src = np.array([[[0, 0], [n, 0], [n, n], [0, n], [half, half]]], np.float64)
        pts = np.stack([cv2.perspectiveTransform(src, H[k])[0] for k in range(self.T)])  # (T, 5, 2)
        out = pts[:, :4].copy()
        ctr = pts[:, 4] + bow[:, 0:2] + bow[:, 2:4]  # both bows are at full strength mid-tag
        move = np.linalg.norm(out - corners, axis=2).max(axis=1)
        ok = (np.isfinite(pts).all(axis=(1, 2)) & (move <= np.maximum(3.0, bit))
              & (phot[:, 3] * (self.a0 - self.d0) > 0) & ~self.few & (np.abs(bow).max(axis=1) < 0.1 * bit * n))
        out[~ok] = corners[~ok]
        ctr[~ok] = quad_centres(corners[~ok])
        return out, ctr, ok, np.exp(phot[:, 4])


def _refine_template_batch(gray: np.ndarray, corners: np.ndarray, cells: np.ndarray, gap_cells: float,
                           sigma: float, win: np.ndarray, iterations: int
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`refine_template` on tags that all have a window ``win`` (T, 4) within the pixel budget."""
    T = len(corners)
    fit = _TemplateFit(gray, corners, cells, gap_cells, sigma, win)
    if fit.tag_of is None:
        return corners.copy(), quad_centres(corners), np.zeros(T, bool), np.full(T, sigma)
    fit.solve(iterations)
    return fit.result()
