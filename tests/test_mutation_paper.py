"""The paper's homography (rgbt.rig.paper) against a second implementation of eqs 7-18 written here from the
paper's text (eigen-decomposition of AᵀA instead of the SVD of A), and exact small cases: written to kill the
mutants scripts/mutation_check.py plants in rgbt/rig/paper.py (it runs this file as that module's subset)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rgbt.calibration import CameraModel
from rgbt.rig.correspondences import match_keypoints
from rgbt.rig.paper import _image_corners, dlt_rows, hartley_normalization, homography_paper


def test_hartley_normalization_exact():
    T, S = hartley_normalization(np.array([[0.0, 0.0], [4.0, 0.0]]))  # centre (2, 0), mean distance 2
    np.testing.assert_array_equal(T, [[1, 0, -2], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(S, np.diag([0.5, 0.5, 1.0]))
    T3, S3 = hartley_normalization(np.array([[[1.0, 1.0]], [[1.0, 3.0]], [[4.0, 2.0]]]))  # (N, 1, 2) accepted
    c = np.array([2.0, 2.0])
    d = np.mean(np.linalg.norm(np.array([[1, 1], [1, 3], [4, 2]]) - c, axis=1))
    np.testing.assert_allclose(T3, [[1, 0, -2], [0, 1, -2], [0, 0, 1]])
    np.testing.assert_allclose(S3, np.diag([1 / d, 1 / d, 1]))
    hartley_normalization(np.array([[0.0, 0.0], [1e-9, 0.0]]))  # tiny but not zero: fine
    with pytest.raises(ValueError, match="at least two"):
        hartley_normalization(np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="not all equal"):
        hartley_normalization(np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]))


def test_dlt_rows_and_image_corners():
    A = dlt_rows(np.array([[2.0, 3.0], [5.0, 7.0]]), np.array([[11.0, 13.0], [17.0, 19.0]]))
    np.testing.assert_array_equal(A, [[-2, -3, -1, 0, 0, 0, 22, 33, 11], [-5, -7, -1, 0, 0, 0, 85, 119, 17],
                                      [0, 0, 0, -2, -3, -1, 26, 39, 13], [0, 0, 0, -5, -7, -1, 95, 133, 19]])
    np.testing.assert_array_equal(_image_corners((4, 3)), [[-0.5, -0.5], [-0.5, 2.5], [3.5, -0.5], [3.5, 2.5]])


def _norm(p):
    c = p.mean(0)
    s = 1 / np.mean(np.linalg.norm(p - c, axis=1))
    return np.array([[1, 0, -c[0]], [0, 1, -c[1]], [0, 0, 1.0]]), np.diag([s, s, 1.0])


def _h(M, p):
    q = np.c_[p, np.ones(len(p))] @ M.T
    return q[:, :2] / q[:, 2:]


def _paper_by_hand(pairs, rgb_size, th_size):
    rows, per = [], []
    for p in pairs:
        Tr, Sr = _norm(p.rgb_und)
        Tt, St = _norm(p.thermal_und)
        x, u = _h(Sr @ Tr, p.rgb_und), _h(St @ Tt, p.thermal_und)
        for (a, b), (c, d) in zip(x, u, strict=True):
            rows.append([-a, -b, -1, 0, 0, 0, c * a, c * b, c])
            rows.append([0, 0, 0, -a, -b, -1, d * a, d * b, d])
        per.append((Tr, Sr, Tt, St))
    A = np.array(rows)
    w, V = np.linalg.eigh(A.T @ A)
    Ht = V[:, 0].reshape(3, 3)
    Ht = Ht / Ht[2, 2]
    pair_H = [np.linalg.inv(Tt) @ np.linalg.inv(St) @ Ht @ Sr @ Tr for Tr, Sr, Tt, St in per]
    pair_H = [H / H[2, 2] for H in pair_H]
    ratio = np.mean([Sr[0, 0] / St[0, 0] for _, Sr, _, St in per])

    def corners(size):
        W, H = size
        return np.array([[-0.5, -0.5], [-0.5, H - 0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5]])

    TGt, SGt = _norm(corners(th_size))
    TGr, _ = _norm(corners(rgb_size))
    SGr = np.diag([ratio * SGt[0, 0], ratio * SGt[1, 1], 1.0])
    HG = np.linalg.inv(TGt) @ np.linalg.inv(SGt) @ Ht @ SGr @ TGr
    return dict(H_tilde=Ht, pair_H=pair_H, ratio=ratio, T_G_thermal=TGt, S_G_thermal=SGt, T_G_rgb=TGr, S_G_rgb=SGr,
                H_G=HG / HG[2, 2], sv_min=np.sqrt(max(w[0], 0)))


def _pairs(seed):
    """Three pairs of different sizes (so an unweighted mean differs from a point-weighted one), projective H."""
    rng = np.random.default_rng(seed)
    K_r = np.array([[1800.0, 0, 1190.0], [0, 1805, 905.0], [0, 0, 1]])
    K_t = np.array([[600.0, 0, 322.0], [0, 602, 250.0], [0, 0, 1]])
    rgb, th = CameraModel((2400, 1800), K_r, np.zeros(5)), CameraModel((640, 512), K_t, np.zeros(5))
    out = []
    for i, n in enumerate((6, 15, 40)):
        H = np.array([[0.27, 0.01, 15.0 + 5 * i], [-0.008, 0.268, -7.0], [2e-6 * (i + 1), -1e-6, 1.0]])
        u = rng.uniform([100 + 300 * i, 200], [900 + 400 * i, 700 + 300 * i], (n, 2))
        v = cv2.perspectiveTransform(u.reshape(-1, 1, 2), H).reshape(-1, 2) + rng.normal(0, 0.05, (n, 2))
        out.append(match_keypoints(np.arange(n), u, np.arange(n), v, rgb, th, name=f"p{i}"))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_homography_paper_matches_the_equations(seed):
    pairs = _pairs(seed)
    short = match_keypoints(np.arange(3), pairs[0].rgb_und[:3], np.arange(3), pairs[0].thermal_und[:3],
                            CameraModel((2400, 1800), np.array([[1800.0, 0, 1190], [0, 1805, 905], [0, 0, 1]]),
                                        np.zeros(5)),
                            CameraModel((640, 512), np.array([[600.0, 0, 322], [0, 602, 250], [0, 0, 1]]),
                                        np.zeros(5)), name="short")
    ph = homography_paper([short, *pairs], (2400, 1800), (640, 512))
    ref = _paper_by_hand(pairs, (2400, 1800), (640, 512))
    assert ph.names == ["p0", "p1", "p2"] and ph.n_points == 61  # the 3-point pair is skipped
    np.testing.assert_allclose(ph.H_tilde, ref["H_tilde"], rtol=1e-7, atol=1e-9)
    assert ph.H_tilde[2, 2] == 1.0
    for a, b in zip(ph.pair_H, ref["pair_H"], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ph.S_G_HMD, np.diag([ref["ratio"], ref["ratio"], 1.0]), rtol=1e-12)
    for q, (Sr, St) in zip(ph.S_HMD, zip(ph.S_rgb, ph.S_thermal, strict=True), strict=True):
        np.testing.assert_allclose(q, np.diag([Sr[0, 0] / St[0, 0], Sr[1, 1] / St[1, 1], 1.0]), rtol=1e-12)
    for k in ("T_G_thermal", "S_G_thermal", "T_G_rgb", "S_G_rgb"):
        np.testing.assert_allclose(getattr(ph, k), ref[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(ph.H_G, ref["H_G"], rtol=1e-7, atol=1e-10)
    assert ph.H_G[2, 2] == 1.0
    assert ph.singular_values[-1] == pytest.approx(ref["sv_min"], rel=1e-3, abs=1e-9)
    assert np.all(np.diff(ph.singular_values) <= 0) and len(ph.singular_values) == 9
    # each pair's own homography fits its points to about the noise (0.05 px)
    for p, H in zip(pairs, ph.pair_H, strict=True):
        assert np.abs(_h(H, p.rgb_und) - p.thermal_und).max() < 0.5
    for T, S, p in zip(ph.T_rgb, ph.S_rgb, pairs, strict=True):
        q = _h(S @ T, p.rgb_und)
        np.testing.assert_allclose(q.mean(0), 0, atol=1e-9)
        assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(1.0)
    for T, S, p in zip(ph.T_thermal, ph.S_thermal, pairs, strict=True):
        q = _h(S @ T, p.thermal_und)
        np.testing.assert_allclose(q.mean(0), 0, atol=1e-9)
        assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(1.0)
    h = ph.homography(note="x")
    assert h.distance_m is None and h.extra["pairs"] == 3 and h.extra["points"] == 61 and h.extra["note"] == "x"
    np.testing.assert_allclose(h.H, ph.H_G)
    np.testing.assert_allclose(h.extra["H_tilde"], ph.H_tilde)
    assert "eq. 18" in h.extra["method"]


def test_homography_paper_needs_four_points():
    with pytest.raises(ValueError, match="4 or more"):
        homography_paper([], (10, 10), (10, 10))
    p = _pairs(0)[0]
    short = match_keypoints(np.arange(3), p.rgb_und[:3], np.arange(3), p.thermal_und[:3],
                            CameraModel((2400, 1800), np.eye(3) * [1800, 1800, 1] + [[0, 0, 1190], [0, 0, 905],
                                                                                     [0, 0, 0]], np.zeros(5)),
                            CameraModel((640, 512), np.eye(3) * [600, 600, 1] + [[0, 0, 322], [0, 0, 250],
                                                                                [0, 0, 0]], np.zeros(5)))
    with pytest.raises(ValueError, match="4 or more"):
        homography_paper([short], (2400, 1800), (640, 512))
    four = match_keypoints(np.arange(4), p.rgb_und[:4], np.arange(4), p.thermal_und[:4],
                           CameraModel((2400, 1800), np.eye(3) * [1800, 1800, 1] + [[0, 0, 1190], [0, 0, 905],
                                                                                    [0, 0, 0]], np.zeros(5)),
                           CameraModel((640, 512), np.eye(3) * [600, 600, 1] + [[0, 0, 322], [0, 0, 250],
                                                                               [0, 0, 0]], np.zeros(5)))
    ph = homography_paper([four], (2400, 1800), (640, 512))
    assert ph.n_points == 4
    # one pair of exactly 4 points: A is 8 x 9 and H~ its null vector, which a reduced SVD does not return (it used
    # to put a pair homography 7.6 px off its own 4 points here); 4 points in general position fix a homography, so
    # it must map each of them exactly onto its thermal point
    q = np.c_[four.rgb_und, np.ones(4)] @ ph.pair_H[0].T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], four.thermal_und, atol=1e-9)  # measured 1e-13 px
