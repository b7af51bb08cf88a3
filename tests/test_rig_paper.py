"""The paper's homography (``rgbt.rig.paper``, section 4.2, eqs 7-18), on exact projections of the synthetic rig
(``CameraModel.project`` of board points plus Gaussian noise)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from helpers import board_pairs, facade_pairs

from rgbt.calibration import CameraModel, homography_from_extrinsics
from rgbt.rig.correspondences import match_keypoints
from rgbt.rig.evaluation import error_stats, registration_errors
from rgbt.rig.paper import hartley_normalization, homography_paper
from rgbt.synthetic import make_rig


def test_hartley_normalization():
    p = np.random.default_rng(0).uniform(0, 500, (40, 2))
    T, S = hartley_normalization(p)
    q = (np.c_[p, np.ones(len(p))] @ (S @ T).T)[:, :2]
    np.testing.assert_allclose(q.mean(0), 0, atol=1e-12)
    assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(1.0)
    assert S[0, 0] == S[1, 1] and S[2, 2] == 1 and T[0, 0] == 1


def test_paper_dlt_single_pair_matches_findhomography(rig, exact0):
    pairs, _ = exact0
    exact = board_pairs(rig, 1, seed=3, noise_rgb=0.0, noise_thermal=0.0)[0]
    ph = homography_paper([exact], rig.rgb.image_size, rig.thermal.image_size)
    H_cv, _ = cv2.findHomography(exact.rgb_und, exact.thermal_und, 0)
    np.testing.assert_allclose(ph.pair_H[0], H_cv / H_cv[2, 2], rtol=1e-4, atol=1e-7)
    mapped = cv2.perspectiveTransform(exact.rgb_und.reshape(-1, 1, 2), ph.pair_H[0]).reshape(-1, 2)
    assert np.abs(mapped - exact.thermal_und).max() < 1e-5
    # With noise, the algebraic (paper) and OpenCV's refined fits agree to a small fraction of the noise.
    p = pairs[0]
    ph = homography_paper([p], rig.rgb.image_size, rig.thermal.image_size)
    H_cv, _ = cv2.findHomography(p.rgb_und, p.thermal_und, 0)
    a = cv2.perspectiveTransform(p.rgb_und.reshape(-1, 1, 2), ph.pair_H[0]).reshape(-1, 2)
    b = cv2.perspectiveTransform(p.rgb_und.reshape(-1, 1, 2), H_cv).reshape(-1, 2)
    assert np.abs(a - b).max() < 0.02


def test_paper_general_homography_algebra(rig, exact0):
    pairs, _ = exact0
    ph = homography_paper(pairs, rig.rgb.image_size, rig.thermal.image_size)
    # Eq. 14/16: the Hadamard quotient is the per-pair scale ratio, averaged; eq. 17 and 18 as written.
    ratios = [S_r[0, 0] / S_t[0, 0] for S_r, S_t in zip(ph.S_rgb, ph.S_thermal, strict=True)]
    np.testing.assert_allclose(ph.S_G_HMD, np.diag([np.mean(ratios), np.mean(ratios), 1.0]))
    np.testing.assert_allclose(ph.S_G_rgb, ph.S_G_HMD * ph.S_G_thermal)
    H = np.linalg.inv(ph.T_G_thermal) @ np.linalg.inv(ph.S_G_thermal) @ ph.H_tilde @ ph.S_G_rgb @ ph.T_G_rgb
    np.testing.assert_allclose(ph.H_G, H / H[2, 2])
    # Eq. 13: thermal corners normalize to mean distance 1 around the image centre.
    w, h = rig.thermal.image_size
    assert ph.T_G_thermal[:2, 2] == pytest.approx([-(w / 2 - 0.5), -(h / 2 - 0.5)])
    assert ph.S_G_thermal[0, 0] == pytest.approx(1 / math.hypot(w / 2, h / 2))
    # The stacked A's null vector: every pair's normalized points map through H_tilde with small residual.
    assert ph.singular_values[-1] < 1e-2 * ph.singular_values[-2]
    assert ph.n_points == sum(len(p) for p in pairs) and len(ph.pair_H) == len(pairs)


def test_paper_general_homography_exact_for_centred_similarity():
    """With no rotation, centred principal points and a scene at infinity, eq. 18 is exact."""
    K_r = np.array([[2000.0, 0, 1199.5], [0, 2000, 899.5], [0, 0, 1]])
    K_t = np.array([[700.0, 0, 319.5], [0, 700, 255.5], [0, 0, 1]])
    rgb = CameraModel((2400, 1800), K_r, np.zeros(5))
    th = CameraModel((640, 512), K_t, np.zeros(5))
    H_true = K_t @ np.linalg.inv(K_r)
    rng = np.random.default_rng(1)
    pairs = []
    for i in range(4):
        u = rng.uniform([300, 300], [2100, 1500], (30, 2))
        v = cv2.perspectiveTransform(u.reshape(-1, 1, 2), H_true).reshape(-1, 2)
        pairs.append(match_keypoints(np.arange(30), u, np.arange(30), v, rgb, th, name=f"p{i}"))
    ph = homography_paper(pairs, rgb.image_size, th.image_size)
    np.testing.assert_allclose(ph.H_tilde, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(ph.H_G, H_true, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 7])
def test_paper_far_error_is_the_image_centre_offset(seed):
    """Why H_G is several px off on far scenes: per-pair centring removes all translation from H̃, so H_G
    sends the RGB image centre to the thermal image centre. Its error is where the true homography sends
    the RGB centre (rig rotation, principal points), not the baseline's parallax (< 1 px at 20-40 m)."""
    rig = make_rig(seed=seed)
    ph = homography_paper(board_pairs(rig, 16, seed=3), rig.rgb.image_size, rig.thermal.image_size)
    e = np.concatenate([registration_errors(ph.H_G, rig.rgb, rig.thermal, p.rgb_px, p.thermal_px)
                        for p in facade_pairs(rig, 4, seed=4)])
    (W, H), (w, h) = rig.rgb.image_size, rig.thermal.image_size
    H_far = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, 30.0)
    centre = cv2.perspectiveTransform(np.array([[[W / 2 - 0.5, H / 2 - 0.5]]]), H_far).reshape(2)
    offset = np.array([w / 2 - 0.5, h / 2 - 0.5]) - centre
    assert np.linalg.norm(offset) > 5
    np.testing.assert_allclose(e.mean(axis=0), offset, atol=1.0)
    parallax = rig.thermal.K[0, 0] * np.linalg.norm(rig.t) / 20.0
    assert parallax < 1.0 < error_stats(e)["rms"] / 5
