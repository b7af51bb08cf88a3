"""The per-camera intrinsics solver (rgbt.intrinsics.fit) piece by piece: the targeted subset scripts/mutation_check.py
runs for that module. Five exact views (cv2.projectPoints / cv2.fisheye.projectPoints) of a 7 x 5 grid (35 points,
odd on purpose: a reshape to pairs fails) by a 320 x 240 camera give exact truth; the control flow (starts, retries,
rankings) is checked with logged stand-ins for the solver calls. Each test takes milliseconds, the fisheye ones about
0.1 s."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import rgbt.intrinsics.fit as fm
from rgbt.errors import IntrinsicsError
from rgbt.intrinsics.views import _View

SIZE = (320, 240)
CX, CY = (SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2  # 159.5, 119.5: the image centre the solver assumes
M = max(SIZE)
# (rvec, tvec) of the five views: tilted 20-40 degrees about different axes, 0.5-0.65 m away
POSES = [((0.5, 0.1, 0.0), (0.02, -0.01, 0.6)), ((-0.1, 0.55, 0.2), (-0.03, 0.02, 0.55)),
         ((0.35, -0.4, -0.3), (0.01, 0.03, 0.65)), ((-0.45, -0.2, 0.5), (0.0, -0.02, 0.5)),
         ((0.2, 0.45, -0.6), (0.04, 0.0, 0.6))]
FISHEYE_D = np.array([0.05, -0.01, 0.002, -0.001])


def _K(f: float, cx: float = CX, cy: float = CY, fy: float | None = None) -> np.ndarray:
    return np.array([[f, 0, cx], [0, fy or f, cy], [0, 0, 1.0]])


def _grid() -> np.ndarray:
    x, y = np.meshgrid(np.arange(7) * 0.04, np.arange(5) * 0.04)
    return np.stack([x.ravel() - 0.12, y.ravel() - 0.08, np.zeros(x.size)], 1)


def _views(K: np.ndarray, D: np.ndarray, fisheye: bool = False) -> list[_View]:
    out, obj = [], _grid()
    for i, (r, t) in enumerate(POSES):
        r, t = np.array(r), np.array(t)
        if fisheye:
            uv, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r.reshape(3, 1), t.reshape(3, 1), K, D)
        else:
            uv, _ = cv2.projectPoints(obj, r, t, K, D)
        out.append(_View(i, f"v{i}.png", np.arange(len(obj)), uv.reshape(-1, 2), obj.copy()))
    return out


def _fit(f: float = 300.0, rms: float = 1.0, D: np.ndarray | None = None) -> fm._Fit:
    return fm._Fit(_K(f), np.zeros(5) if D is None else D, [], [], rms)


def _flat(v: _View, uv: np.ndarray) -> _View:
    return _View(v.index, v.path, v.keys[: len(uv)], uv, v.obj[: len(uv)])


# --- small pieces ---------------------------------------------------------------------------------------------
def test_obj_img_and_failed_view():
    vs = _views(_K(300.0), np.zeros(5))
    obj, img = fm._obj_img(vs[:2])
    assert [o.shape for o in obj] == [(35, 1, 3)] * 2 and [i.shape for i in img] == [(35, 1, 2)] * 2
    assert all(o.dtype == np.float64 for o in obj + img)
    assert np.array_equal(obj[1].reshape(-1, 3), vs[1].obj) and np.array_equal(img[1].reshape(-1, 2), vs[1].uv)
    refused = [(2, "why")]
    fit, out = fm._fit_failed_view(refused)
    assert out is refused and fit.K.shape == (3, 3) and np.array_equal(fit.K, np.eye(3)) and fit.D.size == 0
    assert fit.rms == math.inf and fit.rvecs == [] and fit.tvecs == []


def test_subsample_keeps_evenly_spaced_points():
    v = _views(_K(300.0), np.zeros(5))[0]
    small = _flat(v, v.uv[:5])
    assert fm._subsample(small, 5) is small and fm._subsample(small, 9) is small
    s = fm._subsample(small, 3)  # np.linspace(0, 4, 3) = 0, 2, 4: both ends and the middle
    assert (s.index, s.path) == (v.index, v.path) and np.array_equal(s.keys, small.keys[[0, 2, 4]])
    assert np.array_equal(s.uv, small.uv[[0, 2, 4]]) and np.array_equal(s.obj, small.obj[[0, 2, 4]])


def test_project_and_residuals_match_opencv():
    K, D = _K(280.0, 161.0, 118.0), np.array([-0.2, 0.05, 1e-3, -5e-4, 0.0])
    obj = _grid()
    r, t = np.array(POSES[2][0]), np.array(POSES[2][1])
    ref, _ = cv2.projectPoints(obj, r, t, K, D)
    uv = fm._project("pinhole-radtan", obj, r, t, K, D)
    assert uv.shape == (35, 2) and np.array_equal(uv, ref.reshape(-1, 2))
    ref_f, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r.reshape(3, 1), t.reshape(3, 1), K, FISHEYE_D)
    uv_f = fm._project("fisheye", obj, r, t, K, FISHEYE_D)
    assert uv_f.shape == (35, 2) and np.array_equal(uv_f, ref_f.reshape(-1, 2))
    # residuals: observed minus projected, per view in order
    vs = [_View(0, None, np.arange(35), ref.reshape(-1, 2) + [0.5, -0.25], obj)]
    res = fm._residuals("pinhole-radtan", vs, fm._Fit(K, D, [r], [t], 0.0))
    assert len(res) == 1 and np.allclose(res[0], [0.5, -0.25], atol=1e-9)
    with pytest.raises(ValueError):  # a fit with fewer poses than views is an error, not silently cut short
        fm._residuals("pinhole-radtan", vs * 2, fm._Fit(K, D, [r], [t], 0.0))


# --- the focal start guess ------------------------------------------------------------------------------------
def test_focal_from_exact_homographies():
    """Exact views of a camera with its principal point at the centre and square pixels: Zhang's constraints give
    its focal length, from all views together and from each alone."""
    vs = _views(_K(300.0), np.zeros(5))
    assert fm._focal_from_homographies(vs, SIZE) == pytest.approx(300.0, rel=1e-8)  # measured 5.9e-9
    for v in vs:
        assert fm._focal_from_homographies([v], SIZE) == pytest.approx(300.0, rel=4e-7)  # measured 2.5e-7
    vs = _views(_K(450.0), np.zeros(5))
    assert fm._focal_from_homographies(vs, SIZE) == pytest.approx(450.0, rel=1e-7)  # measured 5.6e-8


def _fake_homographies(monkeypatch, Hs):
    """cv2.findHomography returns the given homographies (after the centring T, i.e. T @ H = G) in turn."""
    T_inv = np.array([[1, 0, CX], [0, 1, CY], [0, 0, 1.0]])
    it = iter(Hs)

    def fake(src, dst, method):
        G = next(it)
        return (None if G is None else T_inv @ np.asarray(G, dtype=np.float64)), None

    monkeypatch.setattr(cv2, "findHomography", fake)


def test_focal_from_homographies_refuses_impossible_constraints(monkeypatch):
    v = _views(_K(300.0), np.zeros(5))[0]
    # fronto-parallel (T @ H = diag(s, s, 1)): both constraints read 0 = 0, so a = 0 and no focal length
    _fake_homographies(monkeypatch, [np.diag([250.0, 250.0, 1.0])])
    assert fm._focal_from_homographies([v], SIZE) is None
    # h1 = (2, 0, 0.1), h2 = (0, 1, 0): a = A.b / A.A = (3 * -0.01) / 9 < 0, an imaginary focal length
    _fake_homographies(monkeypatch, [[[2.0, 0, 0], [0, 1.0, 0], [0.1, 0, 1.0]]])
    assert fm._focal_from_homographies([v], SIZE) is None
    # no homography at all
    _fake_homographies(monkeypatch, [None, None])
    assert fm._focal_from_homographies([v, v], SIZE) is None


# --- OpenCV wrappers on exact data -------------------------------------------------------------------------------
def test_pinhole_calibrate_wraps_opencv():
    K, D = _K(300.0, 163.0, 117.0, fy=302.0), np.array([-0.25, 0.08, 1e-3, -5e-4, -0.01])
    vs = _views(K, D)
    start = _K(290.0, 158.0, 121.0, fy=295.0)
    fit = fm._pinhole_calibrate(vs, SIZE, start, np.zeros(5), cv2.CALIB_FIX_PRINCIPAL_POINT, fm._CRITERIA)
    assert np.array_equal(fit.K[:2, 2], [158.0, 121.0])  # held at the guess (CALIB_USE_INTRINSIC_GUESS)
    assert fit.D.shape == (5,) and fit.std_intrinsics.shape == (18,) and fit.rms > 0.02  # a wrong centre: 0.036
    assert [r.shape for r in fit.rvecs] == [(3,)] * 5 and [t.shape for t in fit.tvecs] == [(3,)] * 5
    fit = fm._pinhole_calibrate(vs, SIZE, start, np.zeros(5), 0, fm._CRITERIA, with_std=False)
    # measured: RMS 2.1e-14 px, K 3.4e-13, D 8.4e-13, rvec 2.8e-16
    assert fit.std_intrinsics is None and fit.rms < 1e-12 and np.allclose(fit.K, K, rtol=0, atol=1e-9)
    assert np.allclose(fit.D, D, rtol=0, atol=1e-10) and np.allclose(fit.rvecs[3], POSES[3][0], rtol=0, atol=1e-12)


def test_quick_fit_recovers_focal_and_k1():
    vs = _views(_K(300.0), np.array([-0.3, 0, 0, 0, 0]))
    fit = fm._quick_fit(vs, SIZE, 250.0)
    assert np.allclose(fit.K, _K(300.0), rtol=0, atol=1e-9) and fit.rms < 1e-12  # measured K 1.7e-13, 1.5e-14 px
    assert fit.D.shape == (5,) and fit.D[0] == pytest.approx(-0.3, abs=1e-12) and fit.std_intrinsics is None


def test_quick_fit_holds_centre_aspect_and_higher_terms():
    """The (f, k1) model: whatever the camera, the centre stays at the image centre, fx = fy, k2 = p1 = p2 = k3 = 0."""
    vs = _views(_K(300.0, 166.0, 113.0, fy=306.0), np.array([-0.25, 0.1, 2e-3, -1e-3, 0.02]))
    fit = fm._quick_fit(vs, SIZE, 280.0)
    assert fit.K[0, 2] == CX and fit.K[1, 2] == CY and fit.K[0, 0] == fit.K[1, 1]
    assert np.all(fit.D[1:] == 0) and 290 < fit.K[0, 0] < 315 and fit.rms > 0.1


def test_quick_fit_refuses_bad_solutions(monkeypatch):
    vs = _views(_K(300.0), np.zeros(5))
    for f, rms, ok in [(-5.0, 1.0, False), (0.0, 1.0, False), (0.5, 1.0, True), (300.0, math.inf, False),
                       (300.0, math.nan, False)]:
        monkeypatch.setattr(fm, "_pinhole_calibrate", lambda *a, f=f, rms=rms, **k: _fit(f, rms))
        out = fm._quick_fit(vs, SIZE, 300.0)
        assert (out is not None) == ok and (out is None or out.K[0, 0] == f)

    def fails(*a, **k):
        raise cv2.error("no")

    monkeypatch.setattr(fm, "_pinhole_calibrate", fails)
    assert fm._quick_fit(vs, SIZE, 300.0) is None


# --- the initial guess: which focal starts are tried, which fit wins ---------------------------------------------
def _log_starts(monkeypatch, f_h, rms_of=lambda f: abs(f - 300.0), none_at=()):
    """Stand-ins for the homography focal length (f_h) and the (f, k1) fit (an RMS per start): both logged."""
    log = {"homography": [], "quick": []}

    def homographies(views, size):
        log["homography"].append(list(views))
        return f_h

    def quick(views, size, f):
        log["quick"].append((f, [len(v.keys) for v in views]))
        return None if f in none_at else _fit(f, rms_of(f))

    monkeypatch.setattr(fm, "_focal_from_homographies", homographies)
    monkeypatch.setattr(fm, "_quick_fit", quick)
    return log


def test_initial_guess_tries_every_start_and_keeps_the_best(monkeypatch):
    vs = _views(_K(300.0), np.zeros(5))
    v = vs[0]
    vs[0] = _View(0, None, np.arange(70), np.concatenate([v.uv] * 2), np.concatenate([v.obj] * 2))  # to 40 points
    log = _log_starts(monkeypatch, 310.0, none_at=(310.0 * 0.6,))
    best = fm._initial_guess(vs, SIZE, 290.0)
    tried = [f for f, _ in log["quick"]]
    assert tried == pytest.approx([290.0, 310.0, 186.0, 248.0, 387.5, 496.0, 160.0, 320.0, 640.0], abs=1e-9)
    assert all(n == [40, 35, 35, 35, 35] for _, n in log["quick"])
    assert best.K[0, 0] == 290.0  # RMS 10 for 290 and 310: the first of equals wins
    log = _log_starts(monkeypatch, None)
    best = fm._initial_guess(vs, SIZE, None)  # no focal length at all: 0.9 max(w, h) = 288
    assert [f for f, _ in log["quick"]] == pytest.approx([172.8, 230.4, 360.0, 460.8, 160.0, 320.0, 640.0])
    assert best.K[0, 0] == 320.0
    log = _log_starts(monkeypatch, 330.0, rms_of=lambda f: 1.0)
    assert fm._initial_guess(vs, SIZE, None).K[0, 0] == 330.0  # f_h when there is no guess (all tie: the first)
    _log_starts(monkeypatch, 310.0, none_at=(290.0, 310.0, 186.0, 248.0, 387.5, 496.0, 160.0, 320.0, 640.0))
    with pytest.raises(IntrinsicsError, match="every starting focal length failed"):
        fm._initial_guess(vs, SIZE, 290.0)


@pytest.mark.parametrize(("guess", "tried"), [(0.05 * M, False), (50 * M, False), (0.07 * M, True),
                                               (0.03 * M, False), (49.5 * M, True), (50.5 * M, False)])
def test_initial_guess_focal_range(monkeypatch, guess, tried):
    """Starts outside 0.05 - 50 max(w, h) (bounds excluded) are not tried."""
    log = _log_starts(monkeypatch, 300.0)
    fm._initial_guess(_views(_K(300.0), np.zeros(5)), SIZE, guess)
    assert (guess in [f for f, _ in log["quick"]]) == tried


def test_initial_guess_leaves_out_views_without_spread(monkeypatch):
    """Views whose points span (almost) no area are left out when at least three others remain."""
    g = _views(_K(300.0), np.zeros(5))
    line = _flat(g[3], np.stack([np.linspace(200, 300, 35), np.linspace(150, 200, 35)], 1))  # spread 0, far away
    box = np.array([[3.0, 0.5], [-3.0, 0.5], [3.0, -0.5], [-3.0, -0.5]]) + [100.0, 50.0]  # spread exactly 1.0
    box15 = np.array([[3.0, 0.75], [-3.0, 0.75], [3.0, -0.75], [-3.0, -0.75]]) + [100.0, 50.0]  # spread 1.5
    thin, thin15 = _flat(g[4], box), _flat(g[4], box15)
    for views, kept in [([*g[:3], line], g[:3]), ([*g[:3], line, thin15, thin], [*g[:3], thin15]),
                        ([*g[:2], line, thin], [*g[:2], line, thin])]:
        log = _log_starts(monkeypatch, 300.0)
        fm._initial_guess(views, SIZE, None)
        assert [id(v) for v in log["homography"][0]] == [id(v) for v in kept]


def test_initial_guess_on_exact_views():
    D = np.array([-0.45, 0, 0, 0, 0])  # strong barrel distortion
    fit = fm._initial_guess(_views(_K(300.0), D), SIZE, None)
    # measured: K 5.7e-14, k1 1.2e-15, RMS 1.4e-14 px
    assert np.allclose(fit.K, _K(300.0), rtol=0, atol=1e-9) and fit.D[0] == pytest.approx(-0.45, abs=1e-12)
    assert fit.rms < 1e-12


# --- the full pinhole models ---------------------------------------------------------------------------------
RADTAN = (_K(300.0, 163.0, 117.0, fy=302.0), np.array([-0.25, 0.08, 1e-3, -5e-4, -0.01]))
RATIONAL = (_K(300.0, 163.0, 117.0, fy=302.0), np.array([0.2, -0.05, 5e-4, -3e-4, 0.0, 0.55, 0.05, 0.0]))


@pytest.mark.parametrize(("model", "truth", "warm", "n0"), [
    ("pinhole-radtan", RADTAN, False, 5), ("pinhole-radtan", RADTAN, False, 4), ("pinhole-radtan", RADTAN, True, 8),
    ("pinhole-rational", RATIONAL, False, 5), ("pinhole-rational", RATIONAL, True, 14)])
def test_fit_pinhole_recovers_the_model(model, truth, warm, n0):
    """From a rough start (its D of any length: cut or padded to the model's), every pinhole model recovers the
    camera exactly; a warm start is refined directly, a fresh one in stages."""
    K, D = truth
    vs = _views(K, D)
    start = fm._Fit(_K(290.0), np.r_[-0.1, np.zeros(n0 - 1)], [], [], 1.0)
    fit = fm._fit_pinhole(vs, SIZE, model, start, warm=warm)
    # measured: RMS 2.3e-14 px, K 7e-14, D 2.9e-12 (radtan); RMS 1.0e-9 / 5.8e-10 px, K 5.7e-8 (rational)
    assert fit.D.shape == (len(D),) and fit.rms < 2e-9 and np.allclose(fit.K, K, rtol=0, atol=1e-7)
    # five views do not pin down the rational model's eight coefficients (they reproduce the views exactly anyway)
    assert model == "pinhole-rational" or (np.allclose(fit.D, D, rtol=0, atol=1e-10) and fit.rms < 1e-12)


def _log_fisheye_once(monkeypatch):
    log = []
    real = fm._fisheye_once

    def logged(obj, img, size, K0, D0, flags):
        log.append((K0.copy(), D0.copy(), flags))
        return real(obj, img, size, K0, D0, flags)

    monkeypatch.setattr(fm, "_fisheye_once", logged)
    return log


def test_fisheye_calibrate_from_nothing_and_from_a_guess(monkeypatch):
    K = _K(200.0, 161.0, 118.0)
    vs = _views(K, FISHEYE_D, fisheye=True)
    fit = fm._fisheye_calibrate(vs, SIZE, None, None)  # OpenCV's own start
    # measured: K 4.2e-11, D 2.2e-10, RMS 8.6e-13 px
    assert np.allclose(fit.K, K, rtol=0, atol=1e-10) and np.allclose(fit.D, FISHEYE_D, rtol=0, atol=1e-9)
    assert fit.rms < 1e-11
    assert [r.shape for r in fit.rvecs] == [(3,)] * 5 and [t.shape for t in fit.tvecs] == [(3,)] * 5
    F = cv2.fisheye
    guess = fm._FISHEYE_FLAGS | F.CALIB_USE_INTRINSIC_GUESS
    for D0 in (None, np.array([0.04, 0.3, 0.1, 0.2, 0.5])):
        log = _log_fisheye_once(monkeypatch)
        fit = fm._fisheye_calibrate(vs, SIZE, _K(190.0), D0)  # a pinhole guess: k1 alone first, then all four
        # measured: K 3.5e-9, D 6.2e-9, RMS 1.1e-10 px
        assert np.allclose(fit.K, K, rtol=0, atol=5e-9) and np.allclose(fit.D, FISHEYE_D, rtol=0, atol=1e-8)
        assert fit.rms < 2e-10 and fit.K[0, 1] == 0
        (K1, D1, fl1), (K2, D2, fl2) = log
        assert np.array_equal(K1, _K(190.0)) and np.array_equal(D1, [0.0 if D0 is None else 0.04, 0, 0, 0])
        assert fl1 == guess | F.CALIB_FIX_K2 | F.CALIB_FIX_K3 | F.CALIB_FIX_K4 and fl2 == guess
        assert D2[0] != D1[0] and np.all(D2[1:] == 0)  # the second stage starts from the first one's k1


@pytest.mark.parametrize(("scale", "rms", "full"), [
    (1.2, 1.0, True), (1.1, 1.001, True), (1.1, 1.0005, True), (0.6, 0.5, True), (1.9, 0.5, True),
    (0.5, 0.5, False), (2.0, 0.5, False), (0.4, 0.5, False), (2.5, 0.5, False), (1.1, 1.5, False),
    (1.1, 1.0011, False), ("nan K", 0.5, False), ("nan D", 0.5, False), ("error", 0.5, False)])
def test_fisheye_keeps_the_first_stage_when_the_second_runs_away(monkeypatch, scale, rms, full):
    """The all-coefficient stage is kept only when finite, with fx within (0.5, 2) of the k1 stage's and an RMS
    at most 1.001 times its RMS."""
    stage = fm._Fit(_K(200.0), np.array([0.05, 0, 0, 0]), [], [], 1.0)
    calls = []

    def once(obj, img, size, K0, D0, flags):
        calls.append(flags)
        if len(calls) == 1:
            return stage
        if scale == "error":
            raise cv2.error("no")
        K1, D1 = _K(200.0 * (1.1 if isinstance(scale, str) else scale)), np.array([0.05, 0.01, 0, 0])
        if scale == "nan K":
            K1[0, 2] = math.nan
        if scale == "nan D":
            D1[3] = math.nan
        return fm._Fit(K1, D1, [], [], rms * stage.rms)

    monkeypatch.setattr(fm, "_fisheye_once", once)
    out = fm._fisheye_calibrate(_views(_K(200.0), np.zeros(5))[:3], SIZE, _K(190.0), None)
    assert len(calls) == 2 and (out is not stage) == full


# --- the model fit's control flow ----------------------------------------------------------------------------
class _Solver:
    """Stand-ins for _initial_guess and the full fits: every call logged; each full fit's outcome from a script
    (an RMS, or an exception to raise)."""

    def __init__(self, monkeypatch, outcomes, refused=(1, "why")):
        self.log, self.outcomes, self.fits, self.n_init = [], list(outcomes), [], 0
        self.guess = _fit(305.0)
        self.refused = refused
        monkeypatch.setattr(fm, "_initial_guess", self.initial_guess)
        monkeypatch.setattr(fm, "_fit_pinhole", self.pinhole)
        monkeypatch.setattr(fm, "_fisheye_calibrate", self.fisheye)
        monkeypatch.setattr(fm, "_find_refused_fisheye_view", self.find_refused)

    def initial_guess(self, views, size, focal_guess):
        self.n_init += 1
        if self.n_init > 2:
            raise RuntimeError("the initial guess asked for again and again")
        self.log.append(("init", focal_guess))
        return self.guess

    def _next(self):
        out = self.outcomes.pop(0)
        if isinstance(out, Exception):
            raise out
        self.fits.append(_fit(300.0, out))
        return self.fits[-1]

    def pinhole(self, views, size, model, start, warm=False):
        self.log.append(("pinhole", start, warm))
        return self._next()

    def fisheye(self, views, size, K, D):
        self.log.append(("fisheye", K, D))
        return self._next()

    def find_refused(self, views, size, start, err):
        self.log.append(("find", start, err))
        return self.refused


def test_fit_model_fresh_and_warm_starts(monkeypatch):
    vs = _views(_K(300.0), np.zeros(5))
    prev = _fit(298.0)
    s = _Solver(monkeypatch, [0.5])
    fit, refused = fm._fit_model(vs, SIZE, "pinhole-radtan", None, 280.0)
    assert fit is s.fits[0] and refused == []
    assert s.log == [("init", 280.0), ("pinhole", s.guess, False)]
    s = _Solver(monkeypatch, [0.5])
    assert fm._fit_model(vs, SIZE, "pinhole-radtan", None, 280.0, fresh=False)[0] is s.fits[0]
    assert s.log == [("init", 280.0), ("pinhole", s.guess, False)]
    # warm (the previous solution) first, then fresh; the lower RMS wins, the first of equals
    s = _Solver(monkeypatch, [1.0, 1.0])
    assert fm._fit_model(vs, SIZE, "pinhole-rational", prev, None)[0] is s.fits[0]
    assert s.log == [("pinhole", prev, True), ("init", None), ("pinhole", s.guess, False)]
    s = _Solver(monkeypatch, [1.0, 0.5])
    assert fm._fit_model(vs, SIZE, "pinhole-rational", prev, None)[0] is s.fits[1]
    s = _Solver(monkeypatch, [0.5, 1.0])
    assert fm._fit_model(vs, SIZE, "pinhole-rational", prev, None)[0] is s.fits[0]
    # not fresh: the warm start only, and a fresh one when it fails
    s = _Solver(monkeypatch, [0.7])
    assert fm._fit_model(vs, SIZE, "pinhole-radtan", prev, None, fresh=False)[0] is s.fits[0]
    assert s.log == [("pinhole", prev, True)]
    for failure in (cv2.error("no"), math.inf, math.nan):
        s = _Solver(monkeypatch, [failure, 0.7])
        assert fm._fit_model(vs, SIZE, "pinhole-radtan", prev, None, fresh=False)[0] is s.fits[-1]
        assert s.log == [("pinhole", prev, True), ("init", None), ("pinhole", s.guess, False)]


def test_fit_model_pinhole_failures(monkeypatch):
    vs = _views(_K(300.0), np.zeros(5))
    s = _Solver(monkeypatch, [cv2.error("the solver gave up")])
    with pytest.raises(IntrinsicsError, match="the pinhole-radtan fit failed: the solver gave up"):
        fm._fit_model(vs, SIZE, "pinhole-radtan", None, None)
    s = _Solver(monkeypatch, [math.nan])
    with pytest.raises(IntrinsicsError, match="non-finite RMS"):
        fm._fit_model(vs, SIZE, "pinhole-radtan", None, None)
    assert s.n_init == 1 and not any(e[0] == "find" for e in s.log)


def test_fit_model_fisheye(monkeypatch):
    vs = _views(_K(300.0), np.zeros(5))
    prev = fm._Fit(_K(298.0), np.array([0.05, 0, 0, 0]), [], [], 1.0)
    s = _Solver(monkeypatch, [0.3])
    fit, refused = fm._fit_model(vs, SIZE, "fisheye", prev, None, fresh=False)
    assert fit is s.fits[0] and refused == []
    assert len(s.log) == 1 and s.log[0][1] is prev.K and s.log[0][2] is prev.D  # warm: the previous D too
    s = _Solver(monkeypatch, [0.3])
    fm._fit_model(vs, SIZE, "fisheye", None, None)
    assert s.log == [("init", None), ("fisheye", s.guess.K, None)]  # fresh: a pinhole guess's D is not used
    # OpenCV names the view: refused at once
    s = _Solver(monkeypatch, [cv2.error("Cannot compute the initial pose for input array 2: the view is degenerate")])
    fit, refused = fm._fit_model(vs, SIZE, "fisheye", None, None)
    assert fit.rms == math.inf and [i for i, _ in refused] == [2] and "found this view degenerate" in refused[0][1]
    assert "input array 2" in refused[0][1]
    # it names none: the view is looked for
    err = cv2.error("no reason given")
    s = _Solver(monkeypatch, [err, cv2.error("again")])
    fit, refused = fm._fit_model(vs, SIZE, "fisheye", prev, None)
    assert fit.rms == math.inf and refused == [(1, "why")]
    assert s.log[-1][0] == "find" and s.log[-1][1] is prev and str(s.log[-1][2]) == "again"


# --- per-view RMS, the pre-fit and the refused fisheye view ----------------------------------------------------
def test_pnp_rms_matches_opencv():
    K, D = _K(280.0, 161.0, 118.0), np.array([-0.2, 0.05, 1e-3, -5e-4, 0.0])
    vs = _views(K, D)
    noisy = _flat(vs[1], vs[1].uv + np.random.default_rng(0).normal(0, 0.5, vs[1].uv.shape))
    few = _flat(vs[2], vs[2].uv[:3])  # 3 points: solvePnP refuses
    rms = fm._pnp_rms([vs[0], noisy, few, vs[3]], K, D)
    assert rms.shape == (4,) and rms[0] < 1e-6 and rms[3] < 1e-6 and rms[2] == math.inf
    ok, r, t = cv2.solvePnP(noisy.obj, noisy.uv, K, D)
    e = noisy.uv - cv2.projectPoints(noisy.obj, r, t, K, D)[0].reshape(-1, 2)
    assert ok and rms[1] == pytest.approx(math.sqrt(np.mean(np.sum(e ** 2, axis=1))), rel=1e-9) and rms[1] > 0.3
    assert fm._pnp_rms([few, vs[0]], K, D)[0] == math.inf


def test_prefit_view_rms_starts_and_keeps(monkeypatch):
    """The pre-fit's start: the median of the views' own homography focal lengths within 0.05 - 50 max(w, h)
    (else 0.9 max(w, h)), centred; the (f, k1) fit leaves out views over 5x the median RMS under that start."""
    vs = [_View(i, None, np.arange(3), np.zeros((3, 2)), np.zeros((3, 3))) for i in range(8)]
    log = {"pnp": [], "init": []}
    focal = {0: 300.0, 1: 310.0, 2: None, 3: 0.05 * M, 4: 50 * M, 5: 0.07 * M, 6: 50.5 * M, 7: 290.0}
    r0 = [np.array([2.0, 2.0, 2.0, 10.0, 11.0, math.inf, 2.0, 2.0]), np.array([1.0, 1.0, 1.0] + [math.inf] * 5)]
    final = np.arange(8.0)
    pre = _fit(300.0)

    def pnp(views, K, D):
        log["pnp"].append((K.copy(), D.copy()))
        return r0[0] if len(log["pnp"]) == 1 else final

    def init(views, size, f0):
        log["init"].append(([v.index for v in views], f0))
        return pre

    monkeypatch.setattr(fm, "_focal_from_homographies", lambda views, size: focal[views[0].index])
    monkeypatch.setattr(fm, "_pnp_rms", pnp)
    monkeypatch.setattr(fm, "_initial_guess", init)
    out = fm._prefit_view_rms(vs, SIZE)
    assert out[0] is pre and out[1] is final
    f0 = (290.0 + 300.0) / 2  # median of 300, 310, 0.07 M = 22.4 and 290
    assert np.array_equal(log["pnp"][0][0], _K(f0)) and np.array_equal(log["pnp"][0][1], np.zeros(5))
    assert log["init"] == [([0, 1, 2, 3, 6, 7], f0)]  # 5x the median (2) kept, 5.5x and inf left out
    assert np.array_equal(log["pnp"][1][0], pre.K)
    # none of the views gives a focal length: 0.9 max(w, h); only three views kept: still without the others
    focal.update(dict.fromkeys(focal))
    r0.pop(0)
    log["pnp"].clear()
    fm._prefit_view_rms(vs, SIZE)
    assert np.array_equal(log["pnp"][0][0], _K(0.9 * M)) and log["init"][-1] == ([0, 1, 2], 0.9 * M)
    r0.insert(0, np.array([1.0, 1.0] + [math.inf] * 6))  # two kept: all views go into the fit
    log["pnp"].clear()
    fm._prefit_view_rms(vs, SIZE)
    assert log["init"][-1][0] == list(range(8))

    def no_start(*a):
        raise IntrinsicsError("no start")

    monkeypatch.setattr(fm, "_initial_guess", no_start)
    assert fm._prefit_view_rms(vs, SIZE) is None


def _fisheye_views() -> list[_View]:
    return _views(_K(200.0, 161.0, 118.0), FISHEYE_D, fisheye=True)


def _log_pose_checks(monkeypatch, bad_uv=None):
    """cv2.fisheye.calibrate logged; for a view with the points ``bad_uv`` it raises OpenCV's own error for a view
    it cannot pose (whether OpenCV 5.1 poses a view of one repeated point depends chaotically on the camera)."""
    log = []
    real = cv2.fisheye.calibrate

    def logged(obj, img, size, K, D, flags, criteria):
        log.append((K.copy(), D.copy(), flags, len(obj)))
        if bad_uv is not None and np.array_equal(np.asarray(img[0]).reshape(-1, 2), bad_uv):
            raise cv2.error("OpenCV(5.1.0) fisheye.cpp:1010: error: (-215:Assertion failed) Cannot compute the "
                            "initial pose for input array 0: the view is degenerate in function 'InitExtrinsics'")
        return real(obj, img, size, K, D, flags=flags, criteria=criteria)

    monkeypatch.setattr(cv2.fisheye, "calibrate", logged)
    return log


def test_refused_fisheye_view_pose_check(monkeypatch):
    """Step 1: each view alone gets OpenCV's pose initialisation under the start camera with every intrinsic held;
    the first view it fails for is the culprit. Without a start: centred, f = max(w, h) / 2, no distortion."""
    vs = _fisheye_views()
    same = _flat(vs[2], np.tile(vs[2].uv[:1], (35, 1)))  # every point at one place: no pose
    views = [vs[0], vs[1], same, vs[3]]
    F = cv2.fisheye
    held = (F.CALIB_USE_INTRINSIC_GUESS | F.CALIB_FIX_SKEW | F.CALIB_FIX_K1 | F.CALIB_FIX_K2 | F.CALIB_FIX_K3
            | F.CALIB_FIX_K4 | F.CALIB_FIX_PRINCIPAL_POINT | F.CALIB_FIX_FOCAL_LENGTH)
    D4 = np.array([0.04, 0.01, 0.0, 0.0])
    for start, K, D in [(None, _K(160.0), np.zeros(4)), (fm._Fit(_K(210.0), D4, [], [], 1.0), _K(210.0), D4),
                        (fm._Fit(_K(210.0), np.r_[D4, 0.0], [], [], 1.0), _K(210.0), np.zeros(4))]:
        log = _log_pose_checks(monkeypatch, same.uv)
        i, why = fm._find_refused_fisheye_view(views, SIZE, start, None)
        assert i == 2 and len(log) == 3
        assert why == ("the fisheye solver cannot find this view's pose (Cannot compute the initial pose for input "
                       "array 0: the view is degenerate)")
        for K1, D1, flags, n in log:
            assert np.array_equal(K1, K) and np.array_equal(D1, D) and flags == held and n == 1


def _log_drop_tries(monkeypatch, pre, culprit, views):
    """_prefit_view_rms gives ``pre``; the fisheye fit succeeds only without view ``culprit`` (logged: the view
    left out, recovered from the views passed)."""
    tried = []
    monkeypatch.setattr(fm, "_prefit_view_rms", lambda views, size: pre)

    def fisheye(vs, size, K, D):
        out = [i for i, v in enumerate(views) if not any(v is w for w in vs)]
        assert len(vs) == len(views) - 1 and len(out) == 1 and K is pre[0].K and D is pre[0].D
        tried.append(out[0])
        if out[0] != culprit:
            raise cv2.error("still failing")
        return fm._Fit(K, D[:4], [], [], 0.4)

    monkeypatch.setattr(fm, "_fisheye_calibrate", fisheye)
    return tried


def test_refused_fisheye_view_by_trying_views_out(monkeypatch):
    """Step 2: views tried out worst RMS under the pinhole pre-fit first (ties: the least spread first); the first
    whose removal lets the fit succeed is the culprit, else the first-ranked view is blamed."""
    vs = _fisheye_views()  # spreads 98.2, 121.5, 90.7, 115.7, 110.4 px
    rms = np.array([1.0, 3.0, 3.0, 0.5, 2.0])
    pre = (_fit(200.0), rms)
    tried = _log_drop_tries(monkeypatch, pre, 4, vs)
    i, why = fm._find_refused_fisheye_view(vs, SIZE, None, cv2.error("boom"))
    assert i == 4 and tried == [2, 1, 4]
    assert why == ("the fisheye solver failed with this view (boom) and fits without it; its RMS under a pinhole "
                   "pre-fit of all views is 2.00 px (median view 2.00 px)")
    tried = _log_drop_tries(monkeypatch, pre, None, vs)
    i, why = fm._find_refused_fisheye_view(vs, SIZE, None, None)
    assert i == 2 and tried == [2, 1, 4, 0, 3]
    assert why == ("the fisheye solver failed with this view among the others; its RMS under a pinhole pre-fit of "
                   "all views is 3.00 px (median view 2.00 px); dropped")
    # no pre-fit: the least spread view (view 2; from the points' centroid, not the image origin: that is view 3)
    _log_drop_tries(monkeypatch, None, None, vs)
    i, why = fm._find_refused_fisheye_view(vs, SIZE, None, cv2.error("boom"))
    assert i == 2 and why == ("the fisheye solver failed with this view among the others (boom) and it has the "
                              "least spread of points; dropped")
