"""Chessboard corners exact to the board's edge (rgbt.detect.points.saddle, issue 9).

Boards are ray-cast here through a strongly distorted 640x512 camera (k1 = -0.4) with exact truth
(``CameraModel.project`` of the board's corners), 4x supersampled; the board can have a thin or no white
margin on a dark background, steep tilt, blur, noise and a hot spot. Every reported corner must be within
0.5 px of the truth, the outermost rows and columns included; and a view that plants the old failure
(the outer column foreshortened so that a window sized from the median square reaches the board's edge)
must give corners on the saddle.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rgbt.board import Board
from rgbt.calibration import CameraModel
from rgbt.detect.points import find_chessboard
from rgbt.detect.points.chessboard import _local_contrast
from rgbt.detect.points.saddle import _apply as S_apply
from rgbt.detect.points.saddle import local_frames, refine_saddles, saddle_check, symmetric_fit

BOARD = Board(rows=6, cols=9, type="chessboard", square_size_m=0.03)
CAM = CameraModel((640, 512), [[420.0, 0, 322.5], [0, 420.0, 253.5], [0, 0, 1]], [-0.4, 0.12, 0.0, 0.0, 0.0])
_RAYS: dict[int, np.ndarray] = {}


def _rays(ss: int) -> np.ndarray:
    if ss not in _RAYS:
        w, h = CAM.image_size
        uu, vv = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
        p = np.stack([uu.ravel(), vv.ravel()], 1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        x = cv2.undistortPoints(p, CAM.K, CAM.dist_coeffs, R=None, P=None, criteria=crit)
        _RAYS[ss] = x.reshape(h * ss, w * ss, 2)
    return _RAYS[ss]


def _pose(rx: float, ry: float, rz: float, dist: float, shift=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    R, _ = cv2.Rodrigues(np.deg2rad(np.array([rx, ry, rz], float)))
    c = np.array([*np.asarray(BOARD.size_m) / 2, 0.0])
    return R, np.array([shift[0], shift[1], dist]) - R @ c


def render(R: np.ndarray, t: np.ndarray, *, margin_m: float = 0.0, blur: float = 1.0, noise: float = 2.0,
           black: float = 0.1, white: float = 0.9, background: float = 0.06, hot: float = 0.0,
           seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """8-bit image of BOARD at pose (R, t) and the exact pixel (54, 2) of every inner corner (key order).

    The board's squares are bordered by ``margin_m`` of white, then ``background``; ``hot`` adds a warm
    blob off the board's centre (uneven heating: a strong intensity gradient across most corners).
    """
    ss, band = 4, 16  # sub-samples per pixel side; pixel rows rendered at a time (small temporaries, same values)
    x = _rays(ss)
    r3 = R[:, 2]
    sq = BOARD.square_size_m
    W, H = (BOARD.cols + 1) * sq, (BOARD.rows + 1) * sq
    w, h = CAM.image_size
    img = np.empty((h, w))
    for r in range(0, h, band):
        xx, yy = x[r * ss:(r + band) * ss, :, 0], x[r * ss:(r + band) * ss, :, 1]
        s = (r3 @ t) / (r3[0] * xx + r3[1] * yy + r3[2])
        qx = R[0, 0] * s * xx + R[1, 0] * s * yy + R[2, 0] * s - R[:, 0] @ t
        qy = R[0, 1] * s * xx + R[1, 1] * s * yy + R[2, 1] * s - R[:, 1] @ t
        on_sq = (qx >= 0) & (qx < W) & (qy >= 0) & (qy < H)
        on_board = (qx >= -margin_m) & (qx < W + margin_m) & (qy >= -margin_m) & (qy < H + margin_m) & (s > 0)
        parity = (np.floor(qx / sq) + np.floor(qy / sq)) % 2 == 0
        alb = np.where(on_sq & parity, black, white)
        sub = np.where(on_board, alb, background)
        if hot:
            sub = sub + hot * np.exp(-(((qx - 0.35 * W) / W) ** 2 + ((qy - 0.6 * H) / H) ** 2) * 2.5) * on_board
        img[r:r + band] = sub.reshape(-1, ss, w, ss).mean((1, 3))
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img * 255 + np.random.default_rng(seed).normal(0, noise, img.shape)
    X = BOARD.keypoint_positions(np.arange(BOARD.rows * BOARD.cols)) @ R.T + t
    return np.clip(np.round(img), 0, 255).astype(np.uint8), CAM.project(X)


def _errors(res, uv: np.ndarray) -> np.ndarray:
    """Error of each reported corner against the truth of its own label (labels up to the board's 180°
    symmetry: the detector labels a symmetric board upright, which may be the truth turned)."""
    e0 = np.linalg.norm(res.points - uv[res.keys], axis=1)
    e1 = np.linalg.norm(res.points - uv[BOARD.rows * BOARD.cols - 1 - res.keys], axis=1)
    return e0 if np.median(e0) < np.median(e1) else e1


def _outer(keys: np.ndarray, board: Board = BOARD) -> np.ndarray:
    r, c = np.divmod(keys, board.cols)
    return (r == 0) | (r == board.rows - 1) | (c == 0) | (c == board.cols - 1)


# steep tilts (60 deg and more), thin / no / normal margins, blur from sharp to soft, k1 = -0.4
VIEWS = [
    dict(rx=6, ry=57, rz=19, dist=0.28, margin_m=0.03, blur=1.4),
    dict(rx=-42, ry=47, rz=2, dist=0.33, margin_m=0.0015, blur=0.5),
    dict(rx=2, ry=-62, rz=-8, dist=0.36, margin_m=0.0, blur=0.9),
    dict(rx=-62, ry=23, rz=25, dist=0.42, margin_m=0.0015, blur=1.2),
    dict(rx=40, ry=60, rz=-21, dist=0.36, margin_m=0.03, blur=1.4),
    dict(rx=51, ry=-35, rz=7, dist=0.29, margin_m=0.0015, blur=1.3),
    dict(rx=10, ry=-20, rz=12, dist=0.24, margin_m=0.0, blur=0.8),
]


@pytest.mark.parametrize("view", VIEWS, ids=[f"rx{v['rx']}_ry{v['ry']}_m{v['margin_m']}" for v in VIEWS])
def test_synthetic_corners_exact_to_the_board_edge(view):
    """Measured (7 views, 2 cores): max 0.15 px, RMS 0.03 px; before, 0.7-9.9 px on four of these views
    (whole outer columns pulled onto the board's edge, RMS up to 3.2 px)."""
    v = dict(view)
    R, t = _pose(v.pop("rx"), v.pop("ry"), v.pop("rz"), v.pop("dist"))
    img, uv = render(R, t, **v)
    res = find_chessboard(img, BOARD)
    assert len(res) >= 0.85 * len(uv), (len(res), res.reason, res.info.get("saddle"))
    e = _errors(res, uv)
    outer = _outer(res.keys)
    assert outer.sum() >= 0.8 * _outer(np.arange(54)).sum()
    assert e.max() < 0.5 and e[outer].max() < 0.5, (e.max(), e[outer].max())
    assert np.sqrt((e**2).mean()) < 0.1


def test_planted_failure_outer_column_next_to_the_board_edge():
    """The outer column is foreshortened to ~half the median square and the board has a 1.5 mm white
    margin on a black background: a refinement window sized from the median square (the old final step:
    cornerSubPix, half-window 0.3 x median spacing) spans the board's edge and drags the column; the
    saddle step's windows stay inside each corner's own squares, so the column sits on its saddles."""
    R, t = _pose(0, 62, 0, 0.26)
    img, uv = render(R, t, margin_m=0.0015, blur=1.2, background=0.0)
    g = uv.reshape(6, 9, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(g, axis=0), axis=2).ravel()])
    spacing = float(np.median(steps))  # the old step's spacing: the median neighbour distance
    assert np.linalg.norm(g[:, 1] - g[:, 0], axis=1).mean() < 0.4 * spacing  # column 0 is the foreshortened one
    col = np.arange(6) * 9
    # the failure is planted: the old window, started on the truth, leaves the saddle by pixels
    win = int(max(2, min(12, round(0.3 * spacing))))
    blur = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.7)
    old = cv2.cornerSubPix(blur, uv[col].reshape(-1, 1, 2).astype(np.float32), (win, win), (-1, -1),
                           (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.005)).reshape(-1, 2)
    assert np.linalg.norm(old - uv[col], axis=1).min() > 3.0  # measured: 5.2-7.0 px, the whole column
    res = find_chessboard(img, BOARD)
    e = _errors(res, uv)
    on_col = np.isin(res.keys, col) | np.isin(res.keys, 53 - col)
    assert on_col.sum() >= 4  # the column is reported (on its saddles), not silently lost
    assert e[on_col].max() < 0.5 and e.max() < 0.5, (e[on_col].max(), e.max())


def test_heated_board_with_a_hot_spot_and_low_contrast():
    """A thermal-like view: contrast of ~25 grey levels, strong blur and a warm blob whose gradient
    crosses most corners. The symmetric fit models the linear part of the gradient, so the corners stay
    on their saddles (a gradient fit without it moves them by about a pixel)."""
    R, t = _pose(12, -25, 8, 0.3)
    img, uv = render(R, t, black=0.45, white=0.55, hot=0.35, blur=2.0, noise=1.0, background=0.4, margin_m=0.01)
    res = find_chessboard(img, BOARD)
    assert len(res) >= 48
    e = _errors(res, uv)
    assert e.max() < 0.5 and np.sqrt((e**2).mean()) < 0.2, (e.max(), np.sqrt((e**2).mean()))


def test_refine_saddles_refits_a_corner_off_its_saddle_and_drops_one_without_a_saddle():
    R, t = _pose(5, 20, 4, 0.3)
    img, uv = render(R, t, margin_m=0.01, blur=1.0)
    rc = np.stack(np.divmod(np.arange(54), 9), 1)
    start = uv.copy()
    fr = local_frames(rc, uv, CAM.image_size)
    start[20] += 0.45 * fr.square[20] * np.array([0.8, 0.6])  # far off: the lattice puts it back
    # corner 40's four squares painted over with their mean grey: nothing there to fit
    painted = img.copy()
    x, y = np.round(uv[40]).astype(int)
    r = int(0.6 * fr.square[40])
    painted[y - r : y + r + 1, x - r : x + r + 1] = int(painted[y - r : y + r + 1, x - r : x + r + 1].mean())
    fit = refine_saddles(painted, rc, start)
    assert fit.refitted[20] and np.linalg.norm(fit.points[20] - uv[20]) < 0.3
    assert not fit.keep[40] and fit.info["dropped"] <= 3
    assert sum(fit.info["drop_reasons"].values()) == fit.info["dropped"]
    keep = fit.keep
    assert np.linalg.norm(fit.points[keep] - uv[keep], axis=1).max() < 0.3


def test_symmetric_fit_ignores_a_linear_intensity_ramp():
    """An X-corner plus a linear ramp: the symmetric fit with its ramp term finds the junction."""
    h = w = 61
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    c = np.array([30.3, 29.6])
    a1, a2 = np.deg2rad(20), np.deg2rad(105)
    d1 = (xx - c[0]) * np.sin(a1) - (yy - c[1]) * np.cos(a1)
    d2 = (xx - c[0]) * np.sin(a2) - (yy - c[1]) * np.cos(a2)
    img = 100 + 40 * np.tanh(d1 / 1.5) * np.tanh(d2 / 1.5) + 1.5 * (xx - 30) + 0.8 * (yy - 30)
    img = img.astype(np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) / 8
    p, _, sig = symmetric_fit(img, gx, gy, np.array([[31.5, 28.8]]), np.array([8.0]))
    assert np.linalg.norm(p[0] - c) < 0.05 and sig[0] < 0.05


_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# moderate tilts SB finds; a 1.5 mm (or no) white margin next to the outermost rows and columns
SB_VIEWS = [
    dict(rx=0, ry=35, rz=5, dist=0.36, margin_m=0.0015, blur=1.0, noise=2.0),
    dict(rx=-30, ry=-25, rz=-10, dist=0.40, margin_m=0.0015, blur=1.5, noise=3.0),
    dict(rx=25, ry=-40, rz=15, dist=0.38, margin_m=0.0, blur=0.8, noise=2.0),
    dict(rx=-40, ry=10, rz=25, dist=0.42, margin_m=0.003, blur=1.8, noise=3.0),
]


def test_saddle_step_beats_sb_on_synthetic_truth():
    """The saddle step against ``findChessboardCornersSB(..., CALIB_CB_ACCURACY)`` on the same images, both
    against the exact corners: started from SB's corners, every corner (the outermost rows and columns
    next to a thin margin included) ends closer to the truth than SB put it, in the median. Measured
    (4 views, 216 corners): rgbt median 0.017 px, max 0.09 px (outermost rows and columns 0.018); SB
    median 0.12 px, max 0.44 px (outermost 0.12) (SB's error is of the size of the 0.1-0.3 px by which
    the two differ on the real boards)."""
    e_sb, e_us, outer = [], [], []
    for k, view in enumerate(SB_VIEWS):
        v = dict(view)
        R, t = _pose(v.pop("rx"), v.pop("ry"), v.pop("rz"), v.pop("dist"))
        img, uv = render(R, t, seed=k, **v)
        ok, p = cv2.findChessboardCornersSB(img, (9, 6), flags=_SB_FLAGS)
        if not ok:  # as rgbt does: SB again on the locally contrast-equalised copy (a dark background)
            ok, p = cv2.findChessboardCornersSB(_local_contrast(img), (9, 6), flags=_SB_FLAGS)
        assert ok, k
        p = p.reshape(-1, 2).astype(np.float64)
        j = np.linalg.norm(p[:, None] - uv[None], axis=2).argmin(1)  # SB's labels -> the truth's
        fit = refine_saddles(img, np.stack(np.divmod(j, BOARD.cols), 1), p)
        assert fit.keep.all(), fit.info
        e_sb.append(np.linalg.norm(p - uv[j], axis=1))
        e_us.append(np.linalg.norm(fit.points - uv[j], axis=1))
        outer.append(_outer(j))
    e_sb, e_us, outer = np.concatenate(e_sb), np.concatenate(e_us), np.concatenate(outer)
    assert np.median(e_us) < 0.026 and e_us.max() < 0.14, (np.median(e_us), e_us.max())  # measured 0.017 / 0.091
    assert np.median(e_us) < 0.5 * np.median(e_sb), (np.median(e_us), np.median(e_sb))  # SB measured 0.12
    assert np.median(e_us[outer]) < 0.5 * np.median(e_sb[outer]), (np.median(e_us[outer]), np.median(e_sb[outer]))
    assert e_us.max() < e_sb.max()


def test_shape_check_judges_square_means_not_their_spread():
    """Small squares (~12 px) under a strong blur (sigma 2.2 px) and a hot spot: the blurred edges reach into
    the sampled middle of every square. The shape check judges each square's mean (with a ramp), not the
    samples' spread around it (the spread dropped 5 % of the real MRT set's corners, its faint outermost
    rows, as "not a saddle"): every true corner passes; the board's edge one lattice step beyond the
    outer corners (T-junctions against a dark or a bright background, no margin) and plain edges (half
    a step along a row) do not. Measured: 54/54 corners pass, 0/30 T-junctions (the spread-based check
    before passed 26-30 of these 30), 0/54 edges."""
    rc = np.stack(np.divmod(np.arange(54), BOARD.cols), 1)
    L = np.stack([rc[:, 1], rc[:, 0]], 1).astype(np.float64)
    R, t = _pose(8, 20, 10, 1.0)
    for background in (0.05, 0.9):
        img, uv = render(R, t, black=0.3, white=0.6, background=background, margin_m=0.0, blur=2.2, noise=1.0, hot=0.1)
        fr = local_frames(rc, uv, CAM.image_size)
        smooth = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.7)
        ok, contrast = saddle_check(smooth, fr.H, uv, L, 1.0)
        assert ok.all(), (background, np.flatnonzero(~ok))
        outer = [(rc[:, 1] == 0, [-1.0, 0.0]), (rc[:, 1] == BOARD.cols - 1, [1.0, 0.0]), (rc[:, 0] == 0, [0.0, -1.0]),
                 (rc[:, 0] == BOARD.rows - 1, [0.0, 1.0])]
        for sel, step in outer:
            beyond = L[sel] + step
            tj = np.array([S_apply(fr.H[i], beyond[k : k + 1])[0] for k, i in enumerate(np.flatnonzero(sel))])
            ok_t, _ = saddle_check(smooth, fr.H[sel], tj, beyond, 1.0)
            assert not ok_t.any(), (background, step, ok_t.sum())
        mid = L + [0.5, 0.0]
        edge = np.array([S_apply(fr.H[i], mid[i : i + 1])[0] for i in range(54)])
        ok_e, _ = saddle_check(smooth, fr.H, edge, mid, 1.0)
        assert not ok_e.any(), (background, ok_e.sum())


def _displace(img: np.ndarray, at: np.ndarray, shift: np.ndarray, square: float) -> np.ndarray:
    """The image around ``at`` moved by ``shift`` (px), smoothly: a pure translation within 0.6 of a square,
    tapering to none at 0.95 (a clean saddle that is not where the lattice puts the corner)."""
    h, w = img.shape
    X, Y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    a = np.clip((0.95 - np.hypot(X - at[0] - shift[0], Y - at[1] - shift[1]) / square) / 0.35, 0.0, 1.0)
    wgt = a * a * (3 - 2 * a)
    return cv2.remap(img, (X - shift[0] * wgt).astype(np.float32), (Y - shift[1] * wgt).astype(np.float32),
                     cv2.INTER_LINEAR)


def test_refit_landing_on_the_rejected_answer_is_dropped():
    """The sean85914 thermal pattern: an outer corner's only saddle nearby is 0.2 of a square off the lattice
    (there, the board's edge), the input 0.27 of a square from it. The first fit lands on it and is rejected
    (moved too far); the re-fit from the lattice prediction lands on the same point: the same answer,
    which the neighbours do not confirm, so it is dropped. Before: kept, 5-9 px off the truth (measured;
    off the prediction 0.17-0.19 of a square). A corner whose input is as far off but whose fit lands on
    the lattice (a real outer corner of the MRT set) is still re-fitted and kept."""
    R, t = _pose(5, 20, 4, 0.3)
    img, uv = render(R, t, margin_m=0.01, blur=1.0)
    rc = np.stack(np.divmod(np.arange(54), 9), 1)
    fr = local_frames(rc, uv, CAM.image_size)
    start = uv.copy()
    planted = {8: [1.0, 0.0], 45: [-1.0, 0.0]}
    for k, d in planted.items():
        shift = 0.2 * fr.square[k] * np.array(d)
        img = _displace(img, uv[k], shift, fr.square[k])
        start[k] = uv[k] + shift + [0.0, 0.27 * fr.square[k]]
    start[4] = uv[4] + [0.0, 0.27 * fr.square[4]]  # an outer corner on its saddle, the input far off
    fit = refine_saddles(img, rc, start)
    for k in planted:
        assert not fit.keep[k], (k, fit.points[k], uv[k])
    assert fit.info["drop_reasons"].get("moved too far", 0) >= 2
    assert fit.keep[4] and fit.refitted[4] and np.linalg.norm(fit.points[4] - uv[4]) < 0.3
    keep = fit.keep
    assert keep.sum() >= 50 and np.linalg.norm(fit.points[keep] - uv[keep], axis=1).max() < 0.3
