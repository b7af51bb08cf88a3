"""Step 2: the fitting. OpenCV's own planar initialisation is poor under strong distortion, so the focal
length is first estimated from homographies, several focal guesses are refined with a 2-parameter model
(f, k1), and the best one seeds the full model (``cv2.calibrateCameraExtended`` for pinhole models,
``cv2.fisheye.calibrate`` for Kannala-Brandt; a view the fisheye solver refuses is dropped with the
solver's reason).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import cv2
import numpy as np

from rgbt.calibration import CAMERA_MODELS
from rgbt.errors import IntrinsicsError
from rgbt.intrinsics.views import _View

__all__ = ["MODELS"]

MODELS = tuple(CAMERA_MODELS)  # "pinhole-radtan", "pinhole-rational", "fisheye"

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_CRITERIA_QUICK = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
# cv2.fisheye.calibrate recomputes every pose per iteration; beyond 1e-9 (relative step) nothing changes.
_CRITERIA_FISHEYE = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)


@dataclass
class _Fit:
    K: np.ndarray
    D: np.ndarray
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    rms: float
    std_intrinsics: np.ndarray | None = None  # OpenCV's 18-vector for pinhole


def _obj_img(views: list[_View]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return ([v.obj.reshape(-1, 1, 3).astype(np.float64) for v in views],
            [v.uv.reshape(-1, 1, 2).astype(np.float64) for v in views])


def _focal_from_homographies(views: list[_View], size: tuple[int, int]) -> float | None:
    """Zhang's constraints with the principal point at the centre, square pixels and no skew: f in px."""
    cx, cy = (size[0] - 1) / 2, (size[1] - 1) / 2
    T = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    rows, rhs = [], []
    for v in views:
        H, _ = cv2.findHomography(v.obj[:, :2], v.uv, 0)
        if H is None:
            continue
        H = T @ H
        h1, h2 = H[:, 0], H[:, 1]
        # With w = diag(a, a, 1), a = 1/f²: h1ᵀ w h2 = 0 and h1ᵀ w h1 = h2ᵀ w h2.
        rows += [h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2]
        rhs += [-h1[2] * h2[2], -(h1[2] ** 2 - h2[2] ** 2)]
    if not rows:
        return None
    A, b = np.asarray(rows), np.asarray(rhs)
    a = float(A @ b / max(A @ A, 1e-300))
    return 1 / math.sqrt(a) if a > 0 and math.isfinite(a) else None


def _pinhole_calibrate(views: list[_View], size: tuple[int, int], K: np.ndarray, D: np.ndarray, flags: int,
                       criteria: tuple, with_std: bool = True) -> _Fit:
    obj, img = _obj_img(views)
    flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    std_i = None
    if with_std:
        rms, K, D, rvecs, tvecs, std_i, _std_e, _per_view = cv2.calibrateCameraExtended(
            obj, img, size, K.copy(), D.copy(), flags=flags, criteria=criteria)
        std_i = std_i.reshape(-1)
    else:
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, K.copy(), D.copy(), flags=flags,
                                                      criteria=criteria)
    return _Fit(K, D.reshape(-1), [r.reshape(3) for r in rvecs], [t.reshape(3) for t in tvecs], float(rms), std_i)


def _quick_fit(views: list[_View], size: tuple[int, int], f: float) -> _Fit | None:
    """Focal length and k1 only, principal point at the centre: a well-conditioned first step."""
    K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1.0]])
    flags = (cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    try:
        fit = _pinhole_calibrate(views, size, K, np.zeros(5), flags, _CRITERIA_QUICK, with_std=False)
    except cv2.error:
        return None
    return fit if math.isfinite(fit.rms) and fit.K[0, 0] > 0 else None


def _subsample(v: _View, n: int) -> _View:
    if len(v.keys) <= n:
        return v
    i = np.unique(np.linspace(0, len(v.keys) - 1, n).round().astype(int))
    return _View(v.index, v.path, v.keys[i], v.uv[i], v.obj[i])


def _initial_guess(views: list[_View], size: tuple[int, int], focal_guess: float | None) -> _Fit:
    """Best of several focal starting points after a (f, k1) fit; robust to strong distortion."""
    w, h = size
    # Views whose points span no area would sink every start (a solver error); they are dealt with later.
    spread = [v for v in views if np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] > 1.0]
    views = spread if len(spread) >= 3 else views
    f_h = _focal_from_homographies(views, size)
    # The (f, k1) fits only choose a start: a few dozen points per view are plenty and much faster.
    views = [_subsample(v, 40) for v in views]
    seeds = [f for f in (focal_guess, f_h) if f]
    base = f_h or focal_guess or 0.9 * max(w, h)
    seeds += [base * s for s in (0.6, 0.8, 1.25, 1.6)] + [max(w, h) * s for s in (0.5, 1.0, 2.0)]
    best: _Fit | None = None
    for f in seeds:
        if not (0.05 * max(w, h) < f < 50 * max(w, h)):
            continue
        fit = _quick_fit(views, size, f)
        if fit is not None and (best is None or fit.rms < best.rms):
            best = fit
    if best is None:
        raise IntrinsicsError("could not initialise the camera (every starting focal length failed)")
    return best


def _fit_pinhole(views: list[_View], size: tuple[int, int], model: str, start: _Fit, warm: bool = False) -> _Fit:
    """Full pinhole model from ``start``: staged (radtan, then rational) or, ``warm``, refined directly."""
    if warm:
        rational = model == "pinhole-rational"
        n = 8 if rational else 5
        fit = _pinhole_calibrate(views, size, start.K.copy(), start.D.reshape(-1)[:n].copy(),
                                 cv2.CALIB_RATIONAL_MODEL if rational else 0, _CRITERIA)
        fit.D = fit.D[:n]
        return fit
    K, D = start.K.copy(), start.D.reshape(-1)[:5].copy()
    D = np.concatenate([D, np.zeros(5 - len(D))]) if len(D) < 5 else D
    fit = _pinhole_calibrate(views, size, K, D, 0, _CRITERIA)
    if model == "pinhole-rational":
        D8 = np.concatenate([fit.D[:5], np.zeros(3)])
        fit = _pinhole_calibrate(views, size, fit.K, D8, cv2.CALIB_RATIONAL_MODEL, _CRITERIA)
        fit.D = fit.D[:8]
    else:
        fit.D = fit.D[:5]
    return fit


_FISHEYE_FLAGS = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW


def _fisheye_once(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], K0: np.ndarray,
                  D0: np.ndarray, flags: int) -> _Fit:
    rms, K1, D1, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, size, K0.copy(), D0.copy(), flags=flags,
                                                      criteria=_CRITERIA_FISHEYE)
    return _Fit(K1, D1.reshape(-1), [np.asarray(r).reshape(3) for r in rvecs],
                [np.asarray(t).reshape(3) for t in tvecs], float(rms))


def _fisheye_calibrate(views: list[_View], size: tuple[int, int], K: np.ndarray | None, D: np.ndarray | None) -> _Fit:
    obj, img = _obj_img(views)
    if K is None:
        return _fisheye_once(obj, img, size, np.eye(3), np.zeros(4), _FISHEYE_FLAGS)
    D0 = np.zeros(4) if D is None else D.reshape(-1)[:4].copy()
    guess = _FISHEYE_FLAGS | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    # In stages: from a pinhole guess with all four coefficients free, OpenCV's fisheye solver can run
    # away (fx -> 1e5 on real TUM-VI grids); k1 alone first, then everything from there.
    fixed = cv2.fisheye.CALIB_FIX_K2 | cv2.fisheye.CALIB_FIX_K3 | cv2.fisheye.CALIB_FIX_K4
    stage = _fisheye_once(obj, img, size, K, np.array([D0[0], 0.0, 0.0, 0.0]), guess | fixed)
    try:
        full = _fisheye_once(obj, img, size, stage.K, stage.D, guess)
    except cv2.error:
        return stage
    f0 = stage.K[0, 0]
    if not (np.all(np.isfinite(full.K)) and np.all(np.isfinite(full.D)) and 0.5 * f0 < full.K[0, 0] < 2 * f0
            and full.rms <= stage.rms * 1.001):
        return stage
    return full


def _cv_message(err: Exception) -> str:
    """The readable part of an OpenCV error (no source path, no 'in function')."""
    text = " ".join(str(err).split())
    m = re.search(r"error: \(-?\d+:[^)]*\) (.*)", text)
    msg = m.group(1) if m else text
    # OpenCV 5: "in function 'sig'\n> message (expected: ...)\n>     ..." (lines joined above)
    msg = re.sub(r"\s*in function '[^']*'\s*", " ", msg)
    return re.sub(r"(^|\s)>\s", " ", msg).strip()[:200]


def _view_named_in(err: cv2.error, n: int) -> int | None:
    m = re.search(r"input array (\d+)", str(err))
    if m and int(m.group(1)) < n:
        return int(m.group(1))
    return None


def _fit_model(views: list[_View], size: tuple[int, int], model: str, start: _Fit | None,
               focal_guess: float | None, fresh: bool = True) -> tuple[_Fit, list[tuple[int, str]]]:
    """Fit ``model``; returns the fit and views that the solver refused (position in ``views``, reason).

    Candidates: the full model refined from the robust initial guess (when ``fresh`` or there is no
    ``start``) and from ``start`` (the previous solution, during the outlier loop); the lower RMS wins.
    """
    refused: list[tuple[int, str]] = []
    last_err: Exception | None = None
    best: _Fit | None = None
    starts: list[_Fit | None] = [start] if start is not None else []
    if fresh or start is None:
        starts.append(None)  # the robust initial guess
    while starts:
        s = starts.pop(0)
        warm = s is not None
        try:
            s = s if s is not None else _initial_guess(views, size, focal_guess)
            if model == "fisheye":
                fit = _fisheye_calibrate(views, size, s.K, s.D if warm else None)
            else:
                fit = _fit_pinhole(views, size, model, s, warm=warm)
        except cv2.error as e:
            if model == "fisheye":
                bad = _view_named_in(e, len(views))
                if bad is not None:
                    refused.append((bad, f"the fisheye solver found this view degenerate ({_cv_message(e)})"))
                    return _fit_failed_view(refused)
            last_err = e
            fit = None
        if fit is not None and math.isfinite(fit.rms):
            if best is None or fit.rms < best.rms:
                best = fit
        elif warm and None not in starts:
            starts.append(None)  # the warm start failed: start afresh
    if best is None:
        if model == "fisheye":
            refused.append(_find_refused_fisheye_view(views, size, start, last_err))
            return _fit_failed_view(refused)
        raise IntrinsicsError(f"the {model} fit failed: {_cv_message(last_err) if last_err else 'non-finite RMS'}")
    return best, refused


# views tried out one at a time when the fisheye solver fails without naming one (worst under the pre-fit first)
_MAX_DROP_TRIES = 8


def _pnp_rms(views: list[_View], K: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Each view's RMS (px) under the pinhole camera (K, D) with its pose found alone (inf where that fails)."""
    out = []
    for v in views:
        obj, uv = v.obj.reshape(-1, 1, 3).astype(np.float64), v.uv.reshape(-1, 1, 2).astype(np.float64)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, uv, K, D)
        except cv2.error:
            ok = False
        e = v.uv - _project("pinhole-radtan", v.obj, rvec, tvec, K, D) if ok else None
        out.append(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if e is not None else math.inf)
    rms = np.asarray(out)
    return np.where(np.isfinite(rms), rms, math.inf)


def _prefit_view_rms(views: list[_View], size: tuple[int, int]) -> tuple[_Fit, np.ndarray] | None:
    """A pinhole (f, k1) pre-fit and each view's RMS (px) under it, its pose found alone: a view of wrong or
    random points stands out. Robust to such views: the start is the median of the views' own homography focal
    lengths, and the (f, k1) fit leaves out the views more than 5x the median RMS under that start."""
    w, h = size
    fs = [f for f in (_focal_from_homographies([v], size) for v in views)
          if f and 0.05 * max(w, h) < f < 50 * max(w, h)]
    f0 = float(np.median(fs)) if fs else 0.9 * max(w, h)
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1.0]])
    r0 = _pnp_rms(views, K0, np.zeros(5))
    fin = r0[np.isfinite(r0)]
    keep = [v for v, r in zip(views, r0, strict=True) if fin.size and r <= 5 * float(np.median(fin))]
    try:
        pre = _initial_guess(keep if len(keep) >= 3 else views, size, f0)
    except IntrinsicsError:
        return None
    return pre, _pnp_rms(views, pre.K, pre.D)


def _find_refused_fisheye_view(views: list[_View], size: tuple[int, int], start: _Fit | None,
                               err: Exception | None) -> tuple[int, str]:
    """The solver failed without naming a view: find the view it cannot use.

    1. Each view gets the solver's own pose initialisation with the intrinsics held fixed; the first view
       that fails is the culprit.
    2. Else the views are ranked by their RMS under a pinhole pre-fit of all views (:func:`_prefit_view_rms`;
       ties: the least spread of points first) and the fisheye fit is tried without each of the first
       ``_MAX_DROP_TRIES`` in turn: the first view whose removal lets it succeed is the culprit.
    3. Failing that (several bad views: they go one at a time), the first-ranked view is blamed.
    """
    w, h = size
    K = start.K if start is not None else np.array([[max(w, h) / 2, 0, (w - 1) / 2], [0, max(w, h) / 2, (h - 1) / 2],
                                                     [0, 0, 1.0]])
    D = start.D[:4] if start is not None and len(start.D) == 4 else np.zeros(4)
    F = cv2.fisheye
    fixed = (F.CALIB_USE_INTRINSIC_GUESS | F.CALIB_FIX_SKEW | F.CALIB_FIX_K1 | F.CALIB_FIX_K2 | F.CALIB_FIX_K3
             | F.CALIB_FIX_K4 | F.CALIB_FIX_PRINCIPAL_POINT | F.CALIB_FIX_FOCAL_LENGTH)
    for i, v in enumerate(views):
        try:
            F.calibrate([v.obj.reshape(-1, 1, 3)], [v.uv.reshape(-1, 1, 2)], size, K.copy(), D.copy(),
                        flags=fixed, criteria=(cv2.TERM_CRITERIA_COUNT, 1, 0))
        except cv2.error as e:
            return i, f"the fisheye solver cannot find this view's pose ({_cv_message(e)})"
    spreads = np.array([np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] for v in views])
    why = f" ({_cv_message(err)})" if err is not None else ""
    pre = _prefit_view_rms(views, size)
    if pre is None:
        return int(np.argmin(spreads)), ("the fisheye solver failed with this view among the others" + why
                                         + " and it has the least spread of points; dropped")
    fit0, rms = pre
    order = [int(i) for i in np.lexsort((spreads, -rms))]
    med = float(np.median(rms[np.isfinite(rms)])) if np.isfinite(rms).any() else math.inf
    under = f"its RMS under a pinhole pre-fit of all views is {rms[order[0]]:.2f} px (median view {med:.2f} px)"
    for i in order[:_MAX_DROP_TRIES]:
        try:
            fit = _fisheye_calibrate(views[:i] + views[i + 1:], size, fit0.K, fit0.D)
        except cv2.error:
            continue
        if math.isfinite(fit.rms):
            under = f"its RMS under a pinhole pre-fit of all views is {rms[i]:.2f} px (median view {med:.2f} px)"
            return i, f"the fisheye solver failed with this view{why} and fits without it; {under}"
    return order[0], f"the fisheye solver failed with this view among the others{why}; {under}; dropped"


def _fit_failed_view(refused: list[tuple[int, str]]) -> tuple[_Fit, list[tuple[int, str]]]:
    return _Fit(np.eye(3), np.zeros(0), [], [], math.inf), refused


def _project(model: str, obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray,
             D: np.ndarray) -> np.ndarray:
    if model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec.reshape(3, 1), tvec.reshape(3, 1), K, D)
    else:
        uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)
    return uv.reshape(-1, 2)


def _residuals(model: str, views: list[_View], fit: _Fit) -> list[np.ndarray]:
    return [v.uv - _project(model, v.obj, r, t, fit.K, fit.D)
            for v, r, t in zip(views, fit.rvecs, fit.tvecs, strict=True)]
