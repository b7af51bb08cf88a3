"""The last accuracy step for chessboard corners: every corner on its saddle point, or dropped.

A checkerboard X-corner is where two straight edges cross; around it the image is point-symmetric
(``I(p + x) = I(p - x)``) as far as the four squares meeting there reach, whatever the blur. Beyond them
(the board's edge, a thin white margin, a dark background, clutter, the image border) it is not, and a
refinement window that reaches that far locks onto the wrong structure: a window sized from the *median*
square of a tilted board spans the foreshortened outer squares and drags a whole outer column onto the
board's edge. So here every window comes from the corner's *own* four squares (a homography over its
lattice neighbours, extrapolated one square beyond the outermost corners) and stays inside them, and each
refined corner is checked:

* the saddle's shape: the four squares around it alternate, two opposite dark and two opposite bright,
  with a contrast well above the image noise;
* the symmetric fit: the point-symmetry residual (relative to that contrast) is small, and the
  symmetric estimate of the corner (a Gauss-Newton fit of ``I(p + x) - I(p - x) = 0`` over the window)
  agrees with the gradient estimate (``cv2.cornerSubPix``) within what the noise allows;
* the lattice: the corner is where its neighbours predict it (a leave-one-out homography), within a
  fraction of the local square.

A corner failing a check is re-fitted from its lattice prediction (its window sized there); if it
still fails, or the re-fit lands where the first fit did (the rejected answer again) without the
neighbours confirming it tightly, it is dropped rather than reported. Thresholds scale with the local
square size and the local contrast and noise; none is tuned to a data set. Pixel convention: OpenCV's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rgbt.detect.points.grid import SUBPIX, noise_level
from rgbt.utils import bilinear

__all__ = ["Frames", "SaddleFit", "local_frames", "refine_saddles", "saddle_check", "symmetric_fit"]

_MAX_WIN = 12  # cornerSubPix half-window cap (px): beyond this, more pixels add distortion, not precision
_WIN_FRACTION = 0.5  # window half-size / distance from the corner to the edge of its four squares
_WIN_SQUARE = 0.3  # window half-size / the local square (larger windows average more noise away on synthetic
# boards but fit the real thermal boards worse: MRT leave-one-out 0.115 -> 0.163 px at 0.6)
_PRE_BLUR = 0.7  # the smoothing both fits see (as the rest of the chessboard finder)
_SAME = 0.05  # a re-fit within this fraction of a square of the first fit's point is the same answer
_CONFIRM = 0.125  # ... and stands only this close (squares) to the neighbours' prediction: half an inner corner's
# lattice tolerance (real sets' first-fit corners: inner ones all within 0.105, outer ones 99 % within 0.13; a
# real MRT outer corner re-fitted so: 0.03, the sean85914 thermal corner on the board's edge: 0.20)

# Offsets of the symmetric fit on the unit square, half-plane only (x and -x give one residual); the grid
# is as fine as the largest window needs for about one sample per pixel (noise averages over all of them).
_SIGMA_W = 0.5  # Gaussian weight over the window (unit square), the centre counting most


def _offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    g = np.linspace(-1.0, 1.0, n)
    ux, uy = np.meshgrid(g, g)
    half = (uy > 0) | ((uy == 0) & (ux > 0))
    offs = np.stack([ux[half], uy[half]], 1)
    return offs, np.exp(-0.5 * (offs**2).sum(1) / _SIGMA_W**2)


@dataclass
class Frames:
    """Local geometry of each corner: lattice-to-image homographies, the leave-one-out prediction,
    the local square size and the room its refinement window has."""

    H: np.ndarray  # (N, 3, 3) lattice (col, row) -> image, fitted over the corner's neighbours
    predicted: np.ndarray  # (N, 2) where the neighbours put the corner (nan where they cannot)
    square: np.ndarray  # (N,) local square size, px (shortest lattice step at the corner)
    room: np.ndarray  # (N,) half-size of the largest axis-aligned box centred on the corner inside its
    # four squares and the image, px
    quad: np.ndarray  # (N, 4, 2) the outline of the corner's four squares (nan where unknown)
    extrapolated: np.ndarray  # (N,) bool: the prediction reaches beyond the neighbours (an outer corner)


@dataclass
class SaddleFit:
    """The verdict on each corner: refined points, which are kept, and the evidence."""

    points: np.ndarray  # (N, 2)
    keep: np.ndarray  # (N,) bool
    refitted: np.ndarray  # (N,) bool: failed the first check, passed after the re-fit
    moved: np.ndarray  # (N,) px the corner moved from its input position
    info: dict[str, Any]


def _homography(L: np.ndarray, X: np.ndarray) -> np.ndarray | None:
    if len(L) < 4 or len(set(L[:, 0].tolist())) < 2 or len(set(L[:, 1].tolist())) < 2:
        return None
    method = cv2.LMEDS if len(L) >= 8 else 0
    H, _ = cv2.findHomography(L.astype(np.float64), X.astype(np.float64), method)
    if H is None or not np.isfinite(H).all() or abs(H[2, 2]) < 1e-12:
        return None
    return H / H[2, 2]


def _apply(H: np.ndarray, q: np.ndarray) -> np.ndarray:
    p = np.concatenate([q, np.ones((len(q), 1))], 1) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def _box_room(p: np.ndarray, quad: np.ndarray) -> float:
    """Half-size of the largest axis-aligned square centred on ``p`` inside the convex quad (4, 2)."""
    room = math.inf
    ctr = quad.mean(0)
    for a, b in zip(quad, np.roll(quad, -1, axis=0), strict=True):
        e = b - a
        n = np.array([e[1], -e[0]])
        ln = float(np.linalg.norm(n))
        if ln < 1e-9:
            return 0.0
        n /= ln
        if (ctr - a) @ n > 0:
            n = -n  # outward
        d = -float((p - a) @ n)  # distance inside
        room = min(room, d / (abs(n[0]) + abs(n[1])))
    return max(room, 0.0)


def local_frames(rc: np.ndarray, pts: np.ndarray, image_size: tuple[int, int]) -> Frames:
    """Per-corner local homographies (lattice (col, row) -> image) and window room.

    Args:
        rc: (N, 2) integer lattice positions (row, col) of the corners.
        pts: (N, 2) their image positions.
        image_size: (w, h).
    """
    n = len(pts)
    L = np.stack([rc[:, 1], rc[:, 0]], 1).astype(np.float64)  # (col, row) like image (x, y)
    H_all = _homography(L, pts)
    Hs = np.zeros((n, 3, 3))
    pred = np.full((n, 2), np.nan)
    square = np.zeros(n)
    room = np.zeros(n)
    quads = np.full((n, 4, 2), np.nan)
    pos = [(int(a), int(b)) for a, b in L]
    have = set(pos)
    extrap = np.array([not ((c - 1, r) in have and (c + 1, r) in have and (c, r - 1) in have and (c, r + 1) in have)
                       for c, r in pos], bool)
    cheb = np.abs(L[:, None, :] - L[None, :, :]).max(2)
    for i in range(n):
        H = None
        for rad in (2, 3, 5):
            near = (cheb[i] <= rad) & (cheb[i] > 0)
            if near.sum() < 6:
                continue
            H = _homography(L[near], pts[near])
            if H is not None and _sound(H, L[near], pts[near], L[i]):
                break
            H = None
        if H is None:
            H = H_all
        if H is None:
            continue
        Hs[i] = H
        pred[i] = _apply(H, L[i : i + 1])[0]
        c, r = L[i]
        steps = _apply(H, np.array([[c - 1, r], [c + 1, r], [c, r - 1], [c, r + 1], [c, r]]))
        square[i] = float(np.linalg.norm(steps[:4] - steps[4], axis=1).min())
        quad = _apply(H, np.array([[c - 1, r - 1], [c + 1, r - 1], [c + 1, r + 1], [c - 1, r + 1]]))
        if np.isfinite(quad).all():
            quads[i] = quad
            room[i] = _room(pts[i], quad, image_size)
    return Frames(Hs, pred, square, room, quads, extrap)


def _sound(H: np.ndarray, L: np.ndarray, X: np.ndarray, at: np.ndarray) -> bool:
    """A local homography fits its points (within 0.2 of a square) and is not degenerate at ``at``
    (both lattice steps there at least a quarter of the points' own typical step): a few neighbours
    on two lines leave the fit free in the other direction."""
    fit = _apply(H, L)
    steps = _apply(H, np.array([at, at + [1.0, 0.0], at + [0.0, 1.0]]))
    if not (np.isfinite(fit).all() and np.isfinite(steps).all()):
        return False
    d = np.linalg.norm(X[:, None] - X[None], axis=2)
    typical = float(np.median(np.where(d > 0, d, np.inf).min(1)))
    step = np.linalg.norm(steps[1:] - steps[0], axis=1)
    return bool(np.linalg.norm(fit - X, axis=1).max() < 0.2 * typical and step.min() > 0.25 * typical)


def _room(p: np.ndarray, quad: np.ndarray, image_size: tuple[int, int]) -> float:
    """Room for a window at ``p``: inside the corner's four squares (``quad``) and the image."""
    w, h = image_size
    if not (np.isfinite(p).all() and np.isfinite(quad).all()):
        return 0.0
    return max(0.0, min(_box_room(p, quad), p[0] - 1, p[1] - 1, w - 2 - p[0], h - 2 - p[1]))


def _windows(room: np.ndarray, square: np.ndarray) -> np.ndarray:
    """Window half-sizes (px, float): inside the corner's four squares, at most 0.3 of a square, <= 12 px."""
    return np.clip(np.minimum(_WIN_FRACTION * room, _WIN_SQUARE * square), 0.0, _MAX_WIN)


def _subpix(img: np.ndarray, pts: np.ndarray, win: np.ndarray) -> np.ndarray:
    """cornerSubPix with a window of its own per corner (grouped by whole pixels); win < 1 leaves the point."""
    out = pts.astype(np.float64).copy()
    wi = np.floor(win).astype(np.int64)
    for wv in np.unique(wi):
        if wv < 1:
            continue
        sel = wi == wv
        ref = cv2.cornerSubPix(img, pts[sel].reshape(-1, 1, 2).astype(np.float32), (int(wv), int(wv)), (-1, -1),
                               SUBPIX)
        out[sel] = ref.reshape(-1, 2)
    return out


def symmetric_fit(img: np.ndarray, gx: np.ndarray, gy: np.ndarray, pts: np.ndarray, win: np.ndarray,
                  iters: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point-symmetric centres: Gauss-Newton on ``sum w (I(p + x) - I(p - x) - 2 g.x)^2`` over a square window.

    The symmetric difference cancels every even intensity term around the corner (offset, a hot spot's
    curvature); the fitted ramp ``g`` takes the odd, linear one (uneven lighting or heating), which would
    otherwise shift the saddle of a blurred, low-contrast corner by up to a pixel.

    Args:
        img, gx, gy: (H, W) smoothed image and its x / y derivatives.
        pts: (N, 2) start points; win: (N,) window half-sizes in px.

    Returns:
        (N, 2) fitted centres, (N,) RMS residual (grey levels), (N,) positional sigma (px) from the fit.
    """
    p = pts.astype(np.float64).copy()
    n = len(p)
    s = np.maximum(win.astype(np.float64), 1.0)[:, None, None]
    offs, w_k = _offsets(int(np.clip(2 * math.ceil(float(s.max()) / 0.75) + 1, 11, 33)))
    off = offs[None] * s  # (N, K, 2)
    wts = w_k[None]
    wsum = float(w_k.sum())
    sig = np.full(n, np.inf)
    res = np.full(n, np.inf)
    eye = 1e-9 * np.eye(4)[None]
    for _ in range(iters):
        a, b = p[:, None] + off, p[:, None] - off
        d = bilinear(img, a[..., 0], a[..., 1]) - bilinear(img, b[..., 0], b[..., 1])
        jx = bilinear(gx, a[..., 0], a[..., 1]) - bilinear(gx, b[..., 0], b[..., 1])
        jy = bilinear(gy, a[..., 0], a[..., 1]) - bilinear(gy, b[..., 0], b[..., 1])
        J = np.stack([jx, jy, -2 * off[..., 0], -2 * off[..., 1]], -1)  # (N, K, 4): dp, ramp
        A = np.einsum("nki,nkj->nij", J * wts[..., None], J)
        # the ramp at the current p: solved jointly below, so the residual is d - 2 g.x
        scale = np.sqrt(np.maximum(np.einsum("nii->ni", A), 1e-30))
        An = A / scale[:, :, None] / scale[:, None, :] + eye
        try:
            inv = np.linalg.inv(An) / scale[:, :, None] / scale[:, None, :]
        except np.linalg.LinAlgError:
            break
        # unknowns u = (dp, g); linearised residual d + J u  (J's ramp columns are -2x: d - 2 g.x)
        u = -np.einsum("nij,nj->ni", inv, np.einsum("nki,nk->ni", J * wts[..., None], d))
        step = np.clip(u[:, :2], -0.5 * s[:, 0], 0.5 * s[:, 0])  # small steps: stay in the basin
        r = d + np.einsum("nki,ni->nk", J, u)
        res = np.sqrt((wts * r * r).sum(1) / wsum)
        sig = np.sqrt(np.maximum(res**2 * wsum, 1e-12) * np.maximum(inv[:, 0, 0] + inv[:, 1, 1], 0) / wsum)
        p = p + step
        if np.abs(step).max(initial=0.0) < 1e-3:
            break
    ok = np.isfinite(p).all(1) & np.isfinite(sig)
    sig[~ok] = np.inf
    return p, res, sig


def saddle_check(img: np.ndarray, H: np.ndarray, pts: np.ndarray, L: np.ndarray, noise: float) -> tuple[np.ndarray,
                                                                                                           np.ndarray]:
    """The saddle's shape: the four squares at the corner alternate (two opposite dark, two opposite bright).

    Each square is sampled at 9 points 0.2-0.5 of a square from the corner (the local homography,
    re-anchored on the refined corner: close enough that a narrow outer square, a frame or the image
    border beyond it does not count; samples outside the image are left out) and the values are fitted
    by ``mean + s * contrast / 2 + ramp . x`` (``s`` = +-1 alternating around the corner, ``x`` the
    lattice offset): a linear ramp (uneven heating, vignetting) is allowed, anything else is not. The
    corner passes when the contrast stands well above the pixel noise and the model explains each
    square's mean (an L or a T-junction at the board's edge leaves 0.7 of the contrast unexplained, an
    edge all of it) with a ramp that does not swamp the contrast. The variation *within* a square is not
    judged: a blurred edge reaches into the sampled area of a small square (a thermal board with 12 px
    squares) in all four squares alike, without making the corner any less of a saddle.

    Returns:
        ok (N,), contrast (N,): the fitted bright-minus-dark contrast (>= 0).
    """
    n = len(pts)
    h, w = img.shape
    ok = np.zeros(n, bool)
    contrast = np.zeros(n)
    g = np.array([-0.15, 0.0, 0.15])
    sub = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    quads = np.array([[-0.35, -0.35], [0.35, -0.35], [0.35, 0.35], [-0.35, 0.35]])
    off = (quads[:, None] + sub[None]).reshape(-1, 2)
    sign = np.repeat([1.0, -1.0, 1.0, -1.0], len(sub))
    quad_of = np.repeat(np.arange(4), len(sub))
    A = np.column_stack([np.ones(len(off)), sign / 2, off])
    for i in range(n):
        if not np.isfinite(H[i]).all() or abs(H[i, 2, 2]) < 1e-12:
            continue
        shift = pts[i] - _apply(H[i], L[i : i + 1])[0]
        uv = _apply(H[i], L[i][None] + off) + shift
        inside = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)
        if np.bincount(quad_of[inside], minlength=4).min() < 3:
            continue
        v = bilinear(img, uv[inside, 0], uv[inside, 1])
        coef, *_ = np.linalg.lstsq(A[inside], v, rcond=None)
        c = abs(float(coef[1]))
        q = quad_of[inside]
        r = np.bincount(q, v - A[inside] @ coef, 4) / np.bincount(q, minlength=4)  # per square
        contrast[i] = c
        # an L or T junction leaves 0.7 c per square; a ramp of more than 2 c across the sampled 0.7 of a
        # square is an edge's shoulder (the board's edge next to a faint outer corner) more than a saddle
        ok[i] = bool(c > 2.0 * noise and np.sqrt(np.mean(r**2)) < 0.3 * c and np.hypot(*coef[2:]) < 3.0 * c)
    return ok, contrast


_REASONS = ("", "no room for a window", "not a saddle", "off the lattice", "moved too far", "poor fit")


def _fit(img: np.ndarray, grads: tuple[np.ndarray, np.ndarray], fr: Frames, L: np.ndarray, idx: np.ndarray,
         start: np.ndarray, noise: float, image_size: tuple[int, int],
         sig_ref: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Refine corners ``idx`` from ``start`` (gradient fit, then the symmetric fit) and judge them.

    The positional sigma of a corner may be at most 4x the view's median (``sig_ref``; from these corners
    when None), 2% of its square or 0.1 px, whichever is largest: a corner fitted to something else than
    a clean saddle stands out against the other corners of the same image.

    Returns the fitted points (M, 2), a reason code per corner (M,): 0 = passed, else an index into
    ``_REASONS``, and the sigma reference used.
    """
    sq = fr.square[idx]
    room = np.array([_room(p, q, image_size) for p, q in zip(start, fr.quad[idx], strict=True)])
    win = _windows(room, sq)
    p = _subpix(img, start, win)
    psym, _res, sig = symmetric_fit(img, grads[0], grads[1], p, np.maximum(win, 1.0))
    shape_ok, _contrast = saddle_check(img, fr.H[idx], psym, L[idx], noise)
    pred = fr.predicted[idx]
    off = np.where(np.isfinite(pred).all(1), np.linalg.norm(psym - pred, axis=1), np.inf)
    moved = np.linalg.norm(psym - start, axis=1)
    # an outer corner's prediction is an extrapolation (through the lens distortion too): more slack
    lat_tol = np.where(fr.extrapolated[idx], 0.35, 0.25) * sq
    if sig_ref is None:
        fin = sig[np.isfinite(sig)]
        sig_ref = float(np.median(fin)) if len(fin) else 0.0
    sig_max = np.maximum(np.maximum(0.02 * sq, 0.1), 4 * sig_ref)
    why = np.zeros(len(idx), np.int64)
    for code, bad in ((5, ~(sig < sig_max)),
                      (4, ~(moved < 0.25 * sq)), (3, ~(off < lat_tol)), (2, ~shape_ok),
                      (1, (win < 1.0) | ~np.isfinite(psym).all(1))):
        why[bad] = code  # the last (most basic) failing check names the reason
    return psym, why, sig_ref


def refine_saddles(gray: np.ndarray, rc: np.ndarray, pts: np.ndarray) -> SaddleFit:
    """Every chessboard corner on its saddle point, or dropped (the module docstring's checks).

    Args:
        gray: (H, W) image the corners are in (any dtype; the original image, not a contrast-stretched copy,
            so no local normalisation shifts a saddle near the board's edge).
        rc: (N, 2) integer lattice positions (row, col) of the corners (board corner indices).
        pts: (N, 2) first positions (SB's, or the grid grower's), OpenCV pixel convention.

    Returns:
        :class:`SaddleFit`: refined points (N, 2) (the input point where a corner is dropped), the kept
        mask, which were re-fitted from their lattice prediction, how far each moved, and counts in ``info``.
    """
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    rc = np.asarray(rc, np.int64).reshape(-1, 2)
    n = len(pts)
    h, w = gray.shape[:2]
    if n == 0:
        return SaddleFit(pts, np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), {"dropped": 0, "refitted": 0})
    img = cv2.GaussianBlur(np.asarray(gray, np.float32), (0, 0), _PRE_BLUR)
    grads = (cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8.0, cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) / 8.0)
    noise = noise_level(np.asarray(gray, np.float32))
    fr = local_frames(rc, pts, (w, h))
    L = np.stack([rc[:, 1], rc[:, 0]], 1).astype(np.float64)
    out, why, sig_ref = _fit(img, grads, fr, L, np.arange(n), pts, noise, (w, h))
    refitted = np.zeros(n, bool)
    bad = np.flatnonzero((why > 0) & np.isfinite(fr.predicted).all(1))
    if len(bad):
        # a second chance from where the neighbours put the corner (its window sized there)
        p2, why2, _ = _fit(img, grads, fr, L, bad, fr.predicted[bad], noise, (w, h), sig_ref=sig_ref)
        # a re-fit landing where the first fit landed is the answer already rejected (the image leads there
        # from the input and from the prediction alike: a T-junction, the board's edge); it stands only
        # where the neighbours confirm it tightly
        sq = fr.square[bad]
        same = np.linalg.norm(p2 - out[bad], axis=1) < _SAME * sq
        loose = np.linalg.norm(p2 - fr.predicted[bad], axis=1) >= _CONFIRM * sq
        why2[(why2 == 0) & same & loose] = why[bad][(why2 == 0) & same & loose]
        ok2 = why2 == 0
        out[bad[ok2]] = p2[ok2]
        refitted[bad[ok2]] = True
        why[bad] = why2
    keep = why == 0
    out = np.where(keep[:, None], out, pts)
    moved = np.linalg.norm(out - pts, axis=1)
    reasons: dict[str, int] = {}
    for code in why[~keep]:
        reasons[_REASONS[code]] = reasons.get(_REASONS[code], 0) + 1
    info = {"dropped": int((~keep).sum()), "refitted": int(refitted.sum()), "drop_reasons": reasons,
            "moved_px_max": round(float(moved[keep].max(initial=0.0)), 3)}
    return SaddleFit(out, keep, refitted, moved, info)
