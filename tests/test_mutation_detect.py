"""Detection refinement (rgbt.detect.refine, edges, template) on small rendered tags with exactly known corners,
OpenCV's cornerSubPix as the reference for the subpix method, and hand-derived cases for the helpers: written
to kill the mutants scripts/mutation_check.py plants in those three modules (it runs this file as their subset,
so everything here is fast: tiny images, cached renders)."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import pytest
from helpers import board_homography, render_board_image, rms_px

import rgbt.detect.edges as edges
from rgbt.board import Board
from rgbt.detect import refine_corners
from rgbt.detect.edges import _blur_from_variance, _fit_lines, _intersect_sides, _side_samples, black_depth
from rgbt.detect.geometry import MAX_BLUR_PX
from rgbt.detect.refine import refine_subpix
from rgbt.detect.tags import tag_cells
from rgbt.detect.template import _project, _TagModel, _TemplateFit, refine_template, template_batches, template_windows
from rgbt.errors import DetectionError
from rgbt.utils import bilinear

B2 = Board(rows=1, cols=2, tag_size_m=0.08, tag_spacing_m=0.024)  # two tags (ids 0, 1), 8 cells across
B1 = Board(rows=1, cols=1, tag_size_m=0.08, tag_spacing_m=0.0)
B3 = Board(rows=1, cols=3, tag_size_m=0.08, tag_spacing_m=0.024)
CELLS01 = np.stack([tag_cells("tag36h11", 1, i) for i in (0, 1)])  # the two tags' cells (8 x 8)
CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.001)

# name: board, image size, focal px, rotation (deg), blur sigma px, noise grey levels, inverted
SCENES = {
    "tilt": (B2, (260, 160), 1200, (-20, 25, -10), 1.0, 1.0, False),  # ~12 px per cell
    "inv": (B2, (260, 160), 1200, (15, -20, 8), 1.2, 1.0, True),  # bright tags (raw thermal)
    "small": (B2, (120, 80), 400, (10, 0, 5), 1.5, 0.5, False),  # ~4 px per cell, blurred: edges cannot measure
    "tiny": (B2, (110, 70), 360, (5, 10, -5), 0.8, 0.5, False),  # ~3.6 px per cell
}


@functools.cache
def scene(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image uint8, truth (N, 5, 2) TL TR BR BL centre, start corners (N, 4, 2) = truth + up to 1 px)."""
    board, size, f, (rx, ry, rz), blur, noise, inv = SCENES[name]
    H = board_homography(board, size, f, 1.0, rx=rx, ry=ry, rz=rz)
    img, truth = render_board_image(board, H, size, blur=blur, noise=noise, invert=inv)
    q0 = truth[:, :4] + np.random.default_rng(0).uniform(-1, 1, truth[:, :4].shape)
    img.flags.writeable = False
    return img, truth, q0


def diag_centre(q: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals of quads (N, 4, 2), solved as a 2x2 system per quad."""
    out = []
    for p in q:
        A = np.column_stack([p[2] - p[0], p[1] - p[3]])
        s = np.linalg.solve(A, p[1] - p[0])
        out.append(p[0] + s[0] * (p[2] - p[0]))
    return np.array(out)


def subpix_by_hand(img: np.ndarray, q: np.ndarray, win: int) -> np.ndarray:
    pts = q.astype(np.float32).reshape(-1, 1, 2).copy()
    cv2.cornerSubPix(img.astype(np.float32), pts, (win, win), (-1, -1), CRIT)
    return pts.reshape(-1, 2).astype(np.float64)


def noise_image(w: int = 60, h: int = 50) -> np.ndarray:
    """Smoothed noise: texture everywhere, so cornerSubPix moves every point."""
    return cv2.GaussianBlur(np.random.default_rng(3).uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)


# ============================================================================ rgbt/detect/refine.py
def test_subpix_is_opencv_with_a_window_of_04_cell():
    img, truth, q0 = scene("tilt")
    out = refine_subpix(img.astype(np.float64), q0, 8)  # float64 is converted (cornerSubPix takes 8U or 32F)
    for i in range(2):
        side = np.linalg.norm(np.roll(q0[i], -1, axis=0) - q0[i], axis=1).min()
        win = int(round(0.4 * side / 8))
        assert win in (4, 5)
        np.testing.assert_array_equal(out[i], subpix_by_hand(img, q0[i], win))
    assert rms_px(out - truth[:, :4]) < 0.45  # measured 0.296 (cornerSubPix is biased on blurred tags)
    # a tag of each size in one call: each gets its own window
    q2 = np.stack([q0[0], q0[0] * 0.5 + 5.0])
    out2 = refine_subpix(img, q2, 8)
    np.testing.assert_array_equal(out2[1], subpix_by_hand(img, q2[1], int(round(0.2 * np.linalg.norm(
        np.roll(q0[0], -1, axis=0) - q0[0], axis=1).min() / 8))))


@pytest.mark.parametrize("side, win", [(400, 15), (12, 2), (100, 5)])
def test_subpix_window_is_clipped_to_2_15(side, win):
    b = Board(rows=1, cols=1, tag_size_m=0.08, tag_spacing_m=0.0)
    img, m = b.render(side / 0.08)
    t = m * side / 0.08 - 0.5
    q = np.array([[[t, t], [t + side, t], [t + side, t + side], [t, t + side]]]) + [[0.8, -0.6]]
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    np.testing.assert_array_equal(refine_subpix(img, q, 8)[0], subpix_by_hand(img, q[0], win))


def test_subpix_refines_corners_on_the_border_and_skips_quads_outside():
    b = Board(rows=1, cols=1, tag_size_m=0.08, tag_spacing_m=0.0)
    img, m = b.render(1025.0)  # the tag spans pixels 20.0 .. 102.0
    img = cv2.GaussianBlur(img, (0, 0), 1.0)[20:103, 20:103]  # its corners on the image's corners
    h, w = img.shape
    q = np.array([[[0.0, 0.6], [81.5, 0.0], [w - 1.0, 81.4], [0.5, h - 1.0]]])  # x = 0, y = 0, x = w-1, y = h-1
    out = refine_subpix(img, q, 8)
    np.testing.assert_array_equal(out[0], subpix_by_hand(img, q[0], 4))  # 81 px sides: 0.4 * 10.1 -> 4
    assert np.abs(out[0] - q[0]).max() > 0.3  # it did move them
    for k, d in ((0, (-0.01, 0)), (1, (0, -0.01)), (2, (0.01, 0)), (3, (0, 0.01)), (0, (0, np.nan))):
        qq = q.copy()
        qq[0, k] += d
        np.testing.assert_array_equal(refine_subpix(img, qq, 8), qq)  # outside the image: left as given


def test_refine_corners_none_empty_and_unknown():
    img, truth, q0 = scene("tilt")
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="none")
    np.testing.assert_array_equal(c, q0)
    assert c is not q0
    np.testing.assert_allclose(ctr, diag_centre(q0), atol=1e-9)
    assert info == {"methods": {}, "unrefined": []}
    for method in ("auto", "edges", "template", "subpix"):
        c, ctr, info = refine_corners(img, np.zeros((0, 4, 2)), np.zeros(0, int), B2, method=method)
        assert c.shape == (0, 4, 2) and ctr.shape == (0, 2) and info == {"methods": {}, "unrefined": []}
    with pytest.raises(DetectionError, match="unknown corner refinement"):
        refine_corners(img, q0, B2.tag_ids, B2, method="apriltag")


def test_refine_corners_subpix():
    img, truth, q0 = scene("tilt")
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="subpix")
    np.testing.assert_array_equal(c, refine_subpix(img, q0, 8))
    np.testing.assert_allclose(ctr, diag_centre(c), atol=1e-9)
    assert info == {"methods": {"subpix": 2}, "unrefined": []}


def test_refine_corners_edges_and_template_against_truth():
    img, truth, q0 = scene("tilt")
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges")
    assert info["methods"] == {"edges": 2} and info["unrefined"] == []
    assert rms_px(c - truth[:, :4]) < 0.030  # measured 0.0202
    assert rms_px(ctr - truth[:, 4]) < 0.026  # measured 0.0170
    np.testing.assert_allclose(ctr, diag_centre(c), atol=1e-9)  # edges: the diagonals' intersection
    # blur 1 px on a render area-averaged from 4x (a 1-px box: variance 1/12): sigma sqrt(1 + 1/12) = 1.041
    assert abs(info["blur_px"] - 1.041) < 0.026  # measured 1.058
    assert info["blur_px"] == round(info["blur_px"], 3)
    ca, ctra, infoa = refine_corners(img, q0, B2.tag_ids, B2)  # auto: ~12 px per cell > 6 sigma: edges
    np.testing.assert_array_equal(ca, c)
    assert infoa == info
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="template")
    assert info["methods"] == {"template": 2} and info["unrefined"] == []
    assert rms_px(c - truth[:, :4]) < 0.033  # measured 0.0217
    assert rms_px(ctr - truth[:, 4]) < 0.013  # measured 0.0084 (the model's own centre)
    assert abs(info["blur_px"] - 1.041) < 0.027  # measured 1.023
    # auto with a high threshold: the template runs after the edges, from their corners and blur
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, template_below=20.0)
    assert info["methods"] == {"template": 2}
    assert rms_px(c - truth[:, :4]) < 0.033


def test_refine_corners_bright_tags():
    img, truth, q0 = scene("inv")
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges", dark_tags=False)
    assert info["methods"] == {"edges": 2}
    assert rms_px(c - truth[:, :4]) < 0.036  # measured 0.024
    # with the wrong polarity the edges cannot be measured: cornerSubPix instead, both listed as unrefined
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges", dark_tags=True)
    assert info["methods"] == {"subpix": 2} and info["unrefined"] == [0, 1]
    np.testing.assert_array_equal(c, refine_subpix(img, q0, 8))
    # auto falls back to the template fit, which reads either polarity
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, dark_tags=True)
    assert info["methods"] == {"template": 2} and info["unrefined"] == []
    assert rms_px(c - truth[:, :4]) < 0.027  # measured 0.0177


def test_refine_corners_small_blurred_tags():
    img, truth, q0 = scene("small")
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges")
    assert info["methods"] == {"subpix": 2} and info["unrefined"] == [0, 1]
    np.testing.assert_array_equal(c, refine_subpix(img, q0, 8))
    np.testing.assert_allclose(ctr, diag_centre(c), atol=1e-9)
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2)
    assert info["methods"] == {"template": 2} and info["unrefined"] == []
    assert rms_px(c - truth[:, :4]) < 0.027  # measured 0.0179
    # the blur is the template's (render blur 1.5, area-averaged: sqrt(2.25 + 1/12) = 1.528)
    assert abs(info["blur_px"] - 1.528) < 0.01  # measured 1.529
    c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method="template")
    assert rms_px(c - truth[:, :4]) < 0.032  # measured 0.0213


def test_refine_corners_degenerate_quads_among_good_ones():
    img, truth, q0 = scene("tilt")
    bad = np.array([[[100, 100], [200, 200], [200, 100], [100, 200]]], float)  # a bow tie
    q = np.concatenate([q0[:1], bad, q0[1:], np.full((1, 4, 2), np.nan)])
    ids = np.array([0, 5, 1, 6])
    for method, kw in (("edges", {}), ("auto", {"template_below": 20.0}), ("edges", {"dark_tags": False}),
                       ("template", {"sigma_px": 3.0})):
        c, ctr, info = refine_corners(img, q, ids, B2, method=method, **kw)
        c0, ctr0, info0 = refine_corners(img, q0, B2.tag_ids, B2, method=method, **kw)
        np.testing.assert_array_equal(c[[0, 2]], c0)
        np.testing.assert_array_equal(ctr[[0, 2]], ctr0)
        np.testing.assert_array_equal(c[[1, 3]], q[[1, 3]])
        np.testing.assert_allclose(ctr[1], [150, 150])  # a bow tie's "diagonals" meet at its mean
        assert np.isnan(ctr[3]).all()
        assert info["degenerate"] == [5, 6]
        assert info["unrefined"] == sorted(info0["unrefined"] + [5, 6])
        assert info["methods"] == info0["methods"] and info["blur_px"] == info0["blur_px"]


def test_subpix_stops_after_50_iterations():
    # smoothed noise: no corner to converge to, so cornerSubPix runs to its iteration cap at (33.24, 37.63)
    rng = np.random.default_rng(5)
    for _ in range(6):
        img = cv2.GaussianBlur(rng.uniform(0, 255, (60, 60)).astype(np.float32), (0, 0), 1.0)
        p = rng.uniform(15, 45, (4, 2))
    q = p[2] + np.array([[[0.0, 0.0], [0.0, -25.0], [-25.0, -25.0], [-25.0, 0.0]]])  # 25 px sides, n = 2: window 5
    out = refine_subpix(img, q, 2)
    np.testing.assert_array_equal(out[0], subpix_by_hand(img, q[0], 5))
    pts = q[0].astype(np.float32).reshape(-1, 1, 2).copy()
    cv2.cornerSubPix(img, pts, (5, 5), (-1, -1), (CRIT[0], 51, CRIT[2]))
    assert np.abs(pts.reshape(4, 2) - out[0]).max() > 0.01  # a 51st iteration would move it on


def test_refine_corners_flat_patch_is_left_unrefined_by_the_edges():
    flat = np.full((100, 100), 200, np.uint8)
    q = np.array([[[20, 20], [80, 22], [78, 80], [21, 79]]], float)
    c, ctr, info = refine_corners(flat, q, np.array([0]), B2, method="edges")
    np.testing.assert_array_equal(c, q)  # no edge to measure, and cornerSubPix does not move on a flat patch
    assert info == {"methods": {"subpix": 1}, "unrefined": [0], "blur_px": 1.0}


def test_refine_corners_second_edge_pass_only_for_tags_that_moved():
    img, truth, q0, depth = _edge_inputs("tilt")
    gap = 0.024 / 0.08 * 8
    one, _, _ = edges.refine_edges(img, q0, depth, 8, gap, 1.0, 1.0)
    # from 1 px off: two passes, the second from the first's corners and blur estimate
    c1, ok1, s1 = edges.refine_edges(img, q0, depth, 8, gap, 1.0, 1.0)
    c2, _, _ = edges.refine_edges(img, c1, depth, 8, gap, 1.0, s1)
    c, _, _ = refine_corners(img, q0, B2.tag_ids, B2, method="edges")
    np.testing.assert_array_equal(c, c2)
    # one tag 0.3 px off (moves more than 0.2 px: a second pass), the other at the first pass's result
    q = np.stack([one[0], truth[1, :4] + [0.3, 0.0]])
    ca, _, sa = edges.refine_edges(img, q, depth, 8, gap, 1.0, 1.0)
    moved = np.linalg.norm(ca - q, axis=2).max(axis=1)
    assert moved[0] < 0.2 < moved[1]
    cb, _, _ = edges.refine_edges(img, ca[1:], depth[1:], 8, gap, 1.0, sa)
    c, _, _ = refine_corners(img, q, B2.tag_ids, B2, method="edges")
    np.testing.assert_array_equal(c[0], ca[0])
    np.testing.assert_array_equal(c[1], cb[0])


def test_refine_corners_auto_threshold_in_blur_sigmas():
    img, truth, q0 = scene("tilt")
    c, _, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges")
    bit = np.linalg.norm(np.roll(c, -1, axis=1) - c, axis=2).min(axis=1) / 8  # px per cell: 10.5 and 11.2
    s = info["blur_px"]
    for tb, want in ((bit.min() * 0.97 / s, {"edges": 2}), (bit.max() * 1.03 / s, {"template": 2}),
                     (bit.mean() / s, {"edges": 1, "template": 1})):
        ca, _, infoa = refine_corners(img, q0, B2.tag_ids, B2, template_below=tb)
        assert infoa["methods"] == want, tb
        assert infoa["blur_px"] == info["blur_px"]  # the blur is the edges' estimate whenever they ran


@functools.cache
def sharp_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    H = board_homography(B2, (260, 160), 1200, 1.0, rx=-20, ry=25, rz=-10)
    img, truth = render_board_image(B2, H, (260, 160), blur=0.0, noise=1.0)
    q0 = truth[:, :4] + np.random.default_rng(0).uniform(-1, 1, truth[:, :4].shape)
    return img, truth, q0


def test_refine_corners_auto_blur_floor():
    img, truth, q0 = sharp_scene()
    c, _, info = refine_corners(img, q0, B2.tag_ids, B2, method="edges")
    assert 0.3 < info["blur_px"] < 0.6  # measured 0.531 (bilinear profiles of a sharp edge)
    assert rms_px(c - truth[:, :4]) < 0.032  # measured 0.0210
    # 10.5-11.2 px cells against 19.2 x max(0.531, 0.3) = 10.2 px: edges
    _, _, info = refine_corners(img, q0, B2.tag_ids, B2, template_below=19.2)
    assert info["methods"] == {"edges": 2}


def test_refine_corners_blur_guess_is_clipped():
    img, truth, q0 = scene("small")
    for method in ("template", "edges", "auto"):
        ref = refine_corners(img, q0, B2.tag_ids, B2, method=method, sigma_px=1.0)
        for sp in (np.nan, np.inf):
            c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method=method, sigma_px=sp)
            np.testing.assert_array_equal(c, ref[0])
            assert info == ref[2]
        lo = refine_corners(img, q0, B2.tag_ids, B2, method=method, sigma_px=0.2)
        c, ctr, info = refine_corners(img, q0, B2.tag_ids, B2, method=method, sigma_px=0.01)
        np.testing.assert_array_equal(c, lo[0])
        assert info == lo[2]
        if method != "edges":  # the template starts from the guess: a different start, another end point
            assert np.abs(lo[0] - ref[0]).max() > 1e-6
            c3 = refine_corners(img, q0, B2.tag_ids, B2, method=method, sigma_px=0.3)[0]
            assert np.abs(lo[0] - c3).max() > 1e-6


def test_refine_corners_tag_too_large_for_the_template():
    img, m = B1.render(5500.0)  # a 440 px tag: its window (~490 px across) is over MAX_TAG_WINDOW_PX
    img = cv2.GaussianBlur(img, (0, 0), 1.2)
    t = m * 5500.0 - 0.5
    truth = np.array([[[t, t], [t + 440, t], [t + 440, t + 440], [t, t + 440]]])
    q0 = truth + [[0.8, -0.6], [-0.5, 0.7], [0.6, 0.4], [-0.7, -0.8]]
    c, ctr, info = refine_corners(img, q0, B1.tag_ids, B1, method="template")
    np.testing.assert_array_equal(c, q0)  # not fitted, and left as given (no cornerSubPix for "template")
    assert info["methods"] == {"none": 1} and info["unrefined"] == [0]
    c, ctr, info = refine_corners(img, q0, B1.tag_ids, B1)  # auto: the edges alone
    assert info["methods"] == {"edges": 1}
    assert rms_px(c - truth) < 2.2e-5  # measured 1.47e-5 (axis-aligned, exact render, no noise)


def test_refine_corners_quiet_zone_between_tags():
    # tags 0.3 cells apart: the fits read within that gap only (a 1-cell gap: edges 0.048, template 0.26 px)
    b = Board(rows=1, cols=2, tag_size_m=0.08, tag_spacing_m=0.003)
    H = board_homography(b, (240, 140), 1200, 1.0, rx=10, ry=-15, rz=4)
    img, truth = render_board_image(b, H, (240, 140), blur=0.7, noise=0.5)
    q0 = truth[:, :4] + np.random.default_rng(1).uniform(-0.7, 0.7, truth[:, :4].shape)
    for method, tol in (("edges", 0.015), ("template", 0.033)):  # measured 0.0099, 0.0221
        c, _, info = refine_corners(img, q0, b.tag_ids, b, method=method)
        assert info["methods"] == {method: 2}
        assert rms_px(c - truth[:, :4]) < tol, method


@functools.cache
def framed_tag() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One tag (5 px cells) of a board without spacing, and everything 0.7 cells or more outside it black."""
    H = board_homography(B1, (80, 80), 500, 1.0, rx=8, ry=-12, rz=20)
    img, truth = render_board_image(B1, H, (80, 80), blur=0.8, noise=0.5, dtype=np.float64)
    yy, xx = np.mgrid[0:80, 0:80]
    m = np.linalg.inv(H) @ np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)])
    bx, by = m[0] / m[2], m[1] / m[2]
    outside = np.maximum(np.maximum(-bx, bx - 0.08), np.maximum(-by, by - 0.08)).reshape(80, 80)  # metres
    img[outside > 0.007] = 0
    q0 = truth[:, :4] + np.random.default_rng(2).uniform(-0.7, 0.7, truth[:, :4].shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), truth, q0


def test_refine_corners_single_tag_without_spacing():
    # no spacing: the quiet zone is taken as one cell (with 2 cells the frame 0.7 cells out pulls the edges to
    # 0.070 px and the template to 0.62 px; with none the edges cannot measure at all)
    img, truth, q0 = framed_tag()
    for method, tol in (("edges", 0.039), ("template", 0.025), ("auto", 0.025)):  # measured 0.0260, 0.0164, 0.0168
        c, _, info = refine_corners(img, q0, B1.tag_ids, B1, method=method)
        assert info["methods"] == {"edges" if method == "edges" else "template": 1}
        assert rms_px(c - truth[:, :4]) < tol, method


# ============================================================================ rgbt/detect/edges.py
CELLS4 = np.array([[1, 1, 1, 1], [1, 0, 1, 1], [1, 1, 1, 1], [1, 1, 0, 1]], bool)


def test_black_depth_by_hand():
    # side 0 reads the top row left to right, inward = down; side 1 the right column top to bottom, inward =
    # left; side 2 the bottom row right to left, inward = up; side 3 the left column bottom to top, inward = right
    np.testing.assert_array_equal(black_depth(CELLS4), [[4, 1, 3, 4], [4, 2, 4, 1], [4, 0, 2, 4], [2, 4, 1, 4]])
    assert black_depth(tag_cells("tag36h11", 1, 0)).min() >= 1  # the border is one cell deep at least


def test_side_samples_by_hand():
    u, pts = _side_samples(2, 2)
    np.testing.assert_array_equal(u, [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_array_equal(pts[0], [[0.25, 0], [0.75, 0], [1.25, 0], [1.75, 0]])
    np.testing.assert_array_equal(pts[1], [[2, 0.25], [2, 0.75], [2, 1.25], [2, 1.75]])
    np.testing.assert_array_equal(pts[2], [[1.75, 2], [1.25, 2], [0.75, 2], [0.25, 2]])
    np.testing.assert_array_equal(pts[3], [[0, 1.75], [0, 1.25], [0, 0.75], [0, 0.25]])


def test_fit_lines_against_polyfit():
    t = np.array([0.1, 0.3, 0.5, 0.9, 0.7, 0.2, 0.4, 0.5, 0.5, 0.5, 0.2])
    d = np.array([0.15, 0.25, 0.35, 0.55, 9.0, 1.0, 2.0, 3.0, 3.1, 3.2, 4.0])
    sid = np.array([0, 0, 0, 0, 0, 1, 1, 2, 2, 2, 4])
    keep = np.ones(len(t), bool)
    keep[4] = False  # an outlier left out
    coef, ok = _fit_lines(sid, t, d, keep, 5)
    np.testing.assert_allclose(coef[0], np.polyfit(t[:4], d[:4], 1), atol=1e-12)  # d = 0.5 t + 0.1
    np.testing.assert_allclose(coef[0], [0.5, 0.1], atol=1e-12)
    # side 1: two points; side 2: three at the same t (no slope); side 3: none; side 4: one
    np.testing.assert_array_equal(ok, [True, False, False, False, False])
    np.testing.assert_array_equal(coef[1:], 0.0)
    keep[4] = True
    coef, ok = _fit_lines(sid, t, d, keep, 5)
    np.testing.assert_allclose(coef[0], np.polyfit(t[:5], d[:5], 1), atol=1e-12)


def test_fit_lines_needs_three_points_and_a_spread():
    # three points each; det = n sum(t^2) - sum(t)^2 = 6 dt^2 against the bound 1e-9 n^2 = 9e-9
    t = np.concatenate([0.3 + np.arange(3) * 2e-5, 0.3 + np.arange(3) * 4.5e-5])  # det 2.4e-9 and 1.215e-8
    d = 0.5 * t + 0.1
    coef, ok = _fit_lines(np.repeat([0, 1], 3), t, d, np.ones(6, bool), 2)
    np.testing.assert_array_equal(ok, [False, True])
    np.testing.assert_allclose(coef[1], [0.5, 0.1], atol=1e-6)
    np.testing.assert_array_equal(coef[0], 0.0)


def _truncated_variance(s: float, h: float) -> float:
    x = np.linspace(-h, h, 200001)
    g = np.exp(-0.5 * (x / s) ** 2)
    return float((x * x * g).sum() / g.sum())


# h = max(1, 1.5 sigma) in the edge fit, so h / sigma >= 1.5; measured errors after the 5 fixed-point steps:
# -0.032 sigma at h = 1.5 sigma, -0.015 sigma at 1.67 sigma (the uncorrected sqrt(variance) is 26 % / 21 % low)
@pytest.mark.parametrize("s, h, tol", [(1.0, 1.5, 0.048), (0.6, 1.0, 0.014), (2.0, 3.0, 0.096)])
def test_blur_from_variance_undoes_the_truncation(s, h, tol):
    v = _truncated_variance(s, h)
    var = np.full(9, v)
    good = np.ones(9, bool)
    est = _blur_from_variance(var, good, h, 0.77)
    assert abs(est - s) < tol
    assert abs(est - s) < 0.2 * abs(math.sqrt(v) - s)
    good[:2] = False
    assert _blur_from_variance(var, good, h, 0.77) == 0.77  # 7 good profiles: too few, the guess is kept
    var[3] = np.nan
    good[:2] = True
    assert _blur_from_variance(var * 1.0, good, h, 0.77) == 0.77  # not finite: the guess
    assert _blur_from_variance(np.full(9, 1e6), np.ones(9, bool), h, 0.77) == MAX_BLUR_PX


def test_blur_from_variance_floor():
    # a variance of 0 (a perfectly sharp edge) is floored at 0.01 px^2 before undoing the truncation
    est = _blur_from_variance(np.zeros(8), np.ones(8, bool), 1.0, 0.5)
    a = 10.0
    shrink = 1 - 2 * a * math.exp(-a * a / 2) / (math.sqrt(2 * math.pi) * math.erf(a / math.sqrt(2)))
    assert est == pytest.approx(math.sqrt(0.01 / shrink), rel=1e-9)


def _square_sides(s: float = 10.0):
    q = np.array([[[0, 0], [s, 0], [s, s], [0, s]]], float)
    e = np.array([[[1, 0], [0, 1], [-1, 0], [0, -1]]], float)
    nrm = np.stack([e[..., 1], -e[..., 0]], axis=-1)  # outward for this clockwise (image y down) square
    return q, nrm, e, np.full((1, 4), s)


def test_intersect_sides_by_hand():
    q, nrm, e, L = _square_sides()
    coef = np.zeros((1, 4, 2))
    coef[0, :, 1] = 1.0  # every side 1 px outward
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), np.full((1, 4), 1.25))
    np.testing.assert_allclose(out[0], [[-1, -1], [11, -1], [11, 11], [-1, 11]], atol=1e-12)
    assert ok[0]
    coef[0, 0, 0] = 0.5  # the top side tilts: offset 1 at TL (t = 0), 1.5 at TR (t = 1)
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), np.full((1, 4), 1.25))
    np.testing.assert_allclose(out[0], [[-1, -0.95], [11, -1.55], [11, 11], [-1, 11]], atol=1e-12)
    # a move of exactly 3 px is accepted (the decoder can be off by ~3 px); more is not unless a cell is larger
    coef = np.zeros((1, 4, 2))
    coef[0, 3, 1] = 3.0  # the left side 3 px outward
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), np.full((1, 4), 1.25))
    assert ok[0]
    np.testing.assert_allclose(out[0], [[-3, 0], [10, 0], [10, 10], [-3, 10]], atol=1e-12)
    coef[0, 3, 1] = 3.5
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), np.full((1, 4), 1.25))
    assert not ok[0]
    np.testing.assert_array_equal(out, q)
    bit = np.array([[5.0, 3.6, 5.0, 5.0]])
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), bit)  # up to the smallest cell: 3.6 px
    assert ok[0] and out[0, 0, 0] == pytest.approx(-3.5)
    coef[0, 3, 1] = 3.7
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), bit)
    assert not ok[0]
    # a side not fitted, or a non-finite intersection: the input corners
    out, ok = _intersect_sides(q, nrm, e, L, np.zeros((1, 4, 2)), np.zeros(1, bool), bit)
    assert not ok[0]
    coef[0, 1] = np.nan
    out, ok = _intersect_sides(q, nrm, e, L, coef, np.ones(1, bool), bit)
    assert not ok[0]
    np.testing.assert_array_equal(out, q)


def _edge_inputs(name: str):
    img, truth, q0 = scene(name)
    depth = np.stack([black_depth(tag_cells("tag36h11", 1, i)) for i in (0, 1)])
    return img, truth, q0, depth


def test_refine_edges_direct():
    img, truth, q0, depth = _edge_inputs("tilt")
    gap = 0.024 / 0.08 * 8
    c, ok, sig = edges.refine_edges(img, q0, depth, 8, gap, 1.0, 1.0)
    assert ok.all()
    assert rms_px(c - truth[:, :4]) < 0.030  # measured 0.0198 (one pass from up to 1 px off)
    assert abs(sig - 1.041) < 0.026  # measured 1.058
    # no quiet zone around the tags: no profile can be measured; the input back, the blur guess kept
    c, ok, sig = edges.refine_edges(img, q0, depth, 8, 0.0, 1.0, 1.3)
    np.testing.assert_array_equal(c, q0)
    assert c is not q0 and not ok.any() and sig == 1.3


def test_refine_edges_in_groups(monkeypatch):
    img, truth, q0, depth = _edge_inputs("tilt")
    q = np.concatenate([q0, q0 + 0.3, q0 - 0.2])
    d = np.concatenate([depth] * 3)
    gap = 0.024 / 0.08 * 8
    sigma = 2.0
    whole = edges.refine_edges(img, q, d, 8, gap, 1.0, sigma)
    reach = min(2.5 * sigma + 2.5, 24.0)  # 7.5 px: samples every 0.25 px over +-7.5 -> 61 a profile
    per_tag = 4 * 8 * 5 * (2 * math.ceil(reach / 0.25) + 1)  # 4 sides x 8 cells x 5 profiles at most
    assert per_tag == 9760
    calls = []
    once = edges._refine_edges_once

    def spy(gray, corners, *a):
        calls.append(len(corners))
        r = once(gray, corners, *a)
        return r[0], r[1], 1.0 + len(calls)  # blur 2, 3, 4 from the three groups

    monkeypatch.setattr(edges, "_refine_edges_once", spy)
    monkeypatch.setattr(edges, "MAX_PROFILE_SAMPLES", 2 * per_tag + 1)
    c, ok, sig = edges.refine_edges(img, q, d, 8, gap, 1.0, sigma)
    assert calls == [2, 2, 2] and sig == 3.0
    np.testing.assert_array_equal(ok, whole[1])
    for k in range(3):  # each group on its own
        np.testing.assert_array_equal(c[2 * k:2 * k + 2], once(img, q[2 * k:2 * k + 2], d[:2], 8, gap, 1.0, sigma)[0])
    for cap, want in ((2 * per_tag - 1, [1] * 6), (per_tag - 1, [1] * 6), (6 * per_tag, [6]), (5 * per_tag, [5, 1])):
        monkeypatch.setattr(edges, "MAX_PROFILE_SAMPLES", cap)
        calls.clear()
        edges.refine_edges(img, q, d, 8, gap, 1.0, sigma)
        assert calls == want, cap
    # a blur so wide that the profile half-length is capped at MAX_PROFILE_HALF_PX (24 px): 193 samples
    monkeypatch.setattr(edges, "MAX_PROFILE_SAMPLES", 2 * 4 * 8 * 5 * 193)
    calls.clear()
    edges.refine_edges(img, q, d, 8, gap, 1.0, 15.0)
    assert calls == [2, 2, 2]


def test_refine_edges_mirrored_tags():
    # a mirrored view lists the corners counter-clockwise: the side normals are flipped to point outward
    img, truth, q0, depth = _edge_inputs("tilt")
    gap = 0.024 / 0.08 * 8
    w = img.shape[1]
    mirror = np.array([-1.0, 1.0])
    c, ok, sig = edges.refine_edges(img, q0, depth, 8, gap, 1.0, 1.0)
    cm, okm, sigm = edges.refine_edges(np.ascontiguousarray(img[:, ::-1]), q0 * mirror + [w - 1, 0], depth, 8, gap,
                                       1.0, 1.0)
    assert ok.all() and okm.all()
    np.testing.assert_allclose(cm * mirror + [w - 1, 0], c, atol=1e-6)
    assert sigm == pytest.approx(sig, abs=1e-6)
    c, ctr, info = refine_corners(np.ascontiguousarray(img[:, ::-1]), q0 * mirror + [w - 1, 0], B2.tag_ids, B2,
                                  method="template")
    assert info["methods"] == {"template": 2}
    assert rms_px(c * mirror + [w - 1, 0] - truth[:, :4]) < 0.033  # as unmirrored (measured 0.0217)


def test_edges_and_template_do_not_depend_on_the_intensity_scale():
    img, truth, q0, depth = _edge_inputs("tilt")
    a = edges.refine_edges(img.astype(np.float64), q0, depth, 8, 2.4, 1.0, 1.0)
    b = edges.refine_edges(img / 255.0, q0, depth, 8, 2.4, 1.0, 1.0)  # grey levels 0..1: derivatives below 1
    assert a[1].all() and b[1].all()
    np.testing.assert_allclose(b[0], a[0], atol=1e-9)  # measured 3e-14
    assert b[2] == pytest.approx(a[2], abs=1e-9)
    a = refine_template(img.astype(np.float64), q0, CELLS01, 2.4, 1.0)
    b = refine_template(img / 255.0, q0, CELLS01, 2.4, 1.0)
    assert a[2].all() and b[2].all()
    np.testing.assert_allclose(b[0], a[0], atol=1.6e-4)  # measured 1.06e-4 (float32 model and Jacobian)
    np.testing.assert_allclose(b[3], a[3], atol=2.3e-6)  # measured 1.5e-6


@pytest.mark.parametrize("name, per_cell", [("tilt", 5), ("framed", 3), ("tiny", 2)])
def test_edge_profiles_layout(monkeypatch, name, per_cell):
    """Profiles every ~2 px along the side (ceil(cell / 2 px) per cell, 2 to 5), at cell fractions (j + 0.5) /
    per_cell, each sampled every 0.25 px along the outward normal, centred on the side."""
    if name == "framed":
        img, truth, q0 = framed_tag()
        gap = 1.0
    else:
        img, truth, q0 = scene(name)
        gap = 2.4
    depth = black_depth(tag_cells("tag36h11", 1, 0))[None]
    calls = []

    def spy(gray, x, y):
        calls.append((x.copy(), y.copy()))
        return bilinear(gray, x, y)

    monkeypatch.setattr(edges, "bilinear", spy)
    edges._refine_edges_once(img, q0[:1], depth, 8, gap, 1.0, 1.0)
    x, y = calls[0]
    K = x.shape[1] // 2
    assert x.shape[1] == 2 * K + 1 and len(x) >= 8
    np.testing.assert_allclose(np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)), 0.25, atol=1e-9)
    H = cv2.getPerspectiveTransform(np.float32([[0, 0], [8, 0], [8, 8], [0, 8]]), q0[0].astype(np.float32))
    c = cv2.perspectiveTransform(np.stack([x[:, K], y[:, K]], 1)[None], np.linalg.inv(H.astype(np.float64)))[0]
    on_side = np.minimum(np.abs(c), np.abs(c - 8)).min(axis=1)
    np.testing.assert_allclose(on_side, 0.0, atol=1e-6)  # the middle sample on the side
    along = np.where(np.minimum(np.abs(c[:, 1]), np.abs(c[:, 1] - 8)) < 1e-6, c[:, 0], c[:, 1])
    frac = along * per_cell - 0.5
    np.testing.assert_allclose(frac, np.round(frac), atol=1e-6)
    # outward: the last sample is further from the tag centre than the first
    ctr = q0[0].mean(axis=0)
    assert (np.hypot(x[:, -1] - ctr[0], y[:, -1] - ctr[1]) > np.hypot(x[:, 0] - ctr[0], y[:, 0] - ctr[1])).all()
    # the profiles reach 2.5 sigma + 2.5 px (1.0 px blur: 5 px) where the black is deep enough
    if name == "tilt":
        assert K == 20


# ============================================================================ rgbt/detect/template.py
def _homography() -> np.ndarray:
    return np.array([[9.0, 1.2, 20.0], [-0.8, 10.0, 15.0], [0.002, -0.003, 1.0]])  # tag cells -> pixels


def test_project_against_opencv_and_finite_differences():
    H = _homography()
    x = np.array([25.0, 60.0, 41.5, 90.0])
    y = np.array([20.0, 33.0, 70.25, 88.0])
    Hi = np.repeat(np.linalg.inv(H).reshape(9, 1), 4, axis=1)
    pu, pv = _project(Hi, x, y)
    ref = cv2.perspectiveTransform(np.stack([x, y], 1)[None], np.linalg.inv(H))[0]
    np.testing.assert_allclose(np.stack([pu, pv], 1), ref, atol=1e-9)
    pu2, pv2, gu, gv = _project(Hi, x, y, grads=True)
    np.testing.assert_array_equal(pu2, pu)
    np.testing.assert_array_equal(pv2, pv)
    h = 1e-5
    dux = (_project(Hi, x + h, y)[0] - _project(Hi, x - h, y)[0]) / (2 * h)
    duy = (_project(Hi, x, y + h)[0] - _project(Hi, x, y - h)[0]) / (2 * h)
    dvx = (_project(Hi, x + h, y)[1] - _project(Hi, x - h, y)[1]) / (2 * h)
    dvy = (_project(Hi, x, y + h)[1] - _project(Hi, x, y - h)[1]) / (2 * h)
    np.testing.assert_allclose(gu, np.hypot(dux, duy), rtol=1e-6)
    np.testing.assert_allclose(gv, np.hypot(dvx, dvy), rtol=1e-6)
    Hn = -Hi  # the same homography scaled by -1: the same points, the same gradient lengths (|den|)
    np.testing.assert_allclose(_project(Hn, x, y, grads=True)[2], gu, rtol=1e-12)


CELLS3 = np.array([[[1, 1, 1], [1, 0, 1], [1, 1, 1]], [[1, 0, 1], [1, 1, 1], [1, 1, 0]]], bool)


def test_tag_model_grid_and_blur():
    model = _TagModel(CELLS3, 4, margin=2)
    assert model.base.shape == (2, 28, 28)
    np.testing.assert_array_equal(model.base[1], np.pad(np.kron(CELLS3[1], np.ones((4, 4))), 8))
    su, sv = np.array([0.5, 0.25]), np.array([0.3, 100.0])
    grids = model.render(su, sv)
    for k, (sx, sy) in enumerate(((2.0, 1.2), (1.0, 14.0))):  # su * R, sv * R, clipped to half the grid (14)
        ref = cv2.GaussianBlur(model.base[k], (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_CONSTANT)
        np.testing.assert_array_equal(grids[k], ref)
    g2 = model.render(np.array([0.01, np.nan]), np.array([np.inf, 0.05]))  # 0.3 grid samples at least; nan: wide
    np.testing.assert_array_equal(g2[0], cv2.GaussianBlur(model.base[0], (0, 0), sigmaX=0.3, sigmaY=14.0,
                                                          borderType=cv2.BORDER_CONSTANT))
    np.testing.assert_array_equal(g2[1], cv2.GaussianBlur(model.base[1], (0, 0), sigmaX=14.0, sigmaY=0.3,
                                                          borderType=cv2.BORDER_CONSTANT))


def test_tag_model_keeps_grids_within_02_percent():
    model = _TagModel(CELLS3, 4)
    s = np.array([0.5, 0.4])
    g0 = model.render(s, s).copy()
    g1 = model.render(s * [1.0015, 1.01], s)  # tag 0 within 0.2 %: its grid kept; tag 1 re-rendered
    np.testing.assert_array_equal(g1[0], g0[0])
    fresh = _TagModel(CELLS3, 4).render(s * [1.0015, 1.01], s)
    np.testing.assert_array_equal(g1[1], fresh[1])
    assert np.abs(g1[1] - g0[1]).max() > 1e-4
    g2 = model.render(s * [1.0015, 1.01], s * [1.0, 0.99])
    np.testing.assert_array_equal(g2[0], g0[0])
    assert np.abs(g2[1] - g1[1]).max() > 1e-4
    # small steps add up: a grid is re-rendered once its own blur is 0.2 % off, however it got there
    g3 = model.render(s * [1.003, 1.01], s * [1.0, 0.99])
    np.testing.assert_array_equal(g3[0], _TagModel(CELLS3, 4).render(s * [1.003, 1.01], s)[0])
    g4 = model.render(s * [1.003, 1.01], s * [1.003, 0.99])  # the same along v
    np.testing.assert_array_equal(g4[0], _TagModel(CELLS3, 4).render(s * [1.003, 1.01], s * 1.003)[0])


def test_tag_model_sample_bilinear_and_derivatives():
    model = _TagModel(CELLS3, 6)
    su, sv = np.array([0.3, 0.45]), np.array([0.35, 0.4])
    grids = model.render(su, sv)
    rng = np.random.default_rng(4)
    pu, pv = rng.uniform(-1.5, 4.5, 200), rng.uniform(-1.5, 4.5, 200)
    tag_of = rng.integers(0, 2, 200)
    B, dBu, dBv, dBs = model.sample(grids, tag_of, pu, pv, su, sv)
    (B1_,) = model.sample(grids, tag_of, pu, pv)
    np.testing.assert_array_equal(B1_, B)
    # grid sample j sits at tag coordinate (j + 0.5) / R - margin: bilinear weights of the four neighbours
    gx, gy = (pu + 2) * 6 - 0.5, (pv + 2) * 6 - 0.5
    i, j = np.floor(gy).astype(int), np.floor(gx).astype(int)
    wy, wx = gy - i, gx - j
    g = grids.astype(np.float64)
    ref = ((1 - wy) * (1 - wx) * g[tag_of, i, j] + (1 - wy) * wx * g[tag_of, i, j + 1]
           + wy * (1 - wx) * g[tag_of, i + 1, j] + wy * wx * g[tag_of, i + 1, j + 1])
    np.testing.assert_allclose(B, ref, atol=1e-6)
    h = 1e-6
    fd_u = (model.sample(grids, tag_of, pu + h, pv)[0] - model.sample(grids, tag_of, pu - h, pv)[0]) / (2 * h)
    fd_v = (model.sample(grids, tag_of, pu, pv + h)[0] - model.sample(grids, tag_of, pu, pv - h)[0]) / (2 * h)
    np.testing.assert_allclose(dBu, fd_u, atol=1e-4)  # bilinear: exact within a grid cell
    np.testing.assert_allclose(dBv, fd_v, atol=1e-4)
    # the blur derivative (heat equation, grid second differences) against re-rendered grids
    e = 0.02
    hi_ = _TagModel(CELLS3, 6).render(su * math.exp(e), sv * math.exp(e))
    lo_ = _TagModel(CELLS3, 6).render(su * math.exp(-e), sv * math.exp(-e))
    fd_s = (model.sample(hi_, tag_of, pu, pv)[0] - model.sample(lo_, tag_of, pu, pv)[0]) / (2 * e)
    err = np.abs(dBs - fd_s)  # of values up to 0.56
    assert err.max() < 0.16 and np.sqrt((err ** 2).mean()) < 0.039  # measured 0.109, 0.0257
    # outside the grid the lookup is clipped to grid samples 1 .. G - 2.01 (a blur wide enough to reach the margin)
    wide = model.render(np.array([3.0, 3.0]), np.array([3.0, 3.0]))
    G = wide.shape[1]
    far = model.sample(wide, np.array([0, 1, 0]), np.array([-2.4, 7.5, 1.25]), np.array([1.25, 1.25, -2.4]))[0]
    gy = (1.25 + 2) * 6 - 0.5
    i, wy = int(gy), gy - int(gy)
    w64 = wide.astype(np.float64)
    at = [(1 - wy) * w64[0, i, 1] + wy * w64[0, i + 1, 1],
          (1 - wy) * (0.01 * w64[1, i, G - 3] + 0.99 * w64[1, i, G - 2])
          + wy * (0.01 * w64[1, i + 1, G - 3] + 0.99 * w64[1, i + 1, G - 2]),
          (1 - wy) * w64[0, 1, i] + wy * w64[0, 1, i + 1]]
    assert min(at) > 1e-3  # the margin is not flat here, so the clip position shows
    np.testing.assert_allclose(far, at, rtol=1e-5)
    # outside the grid the lookup is clipped to its edge (the white margin: 0)
    far = model.sample(grids, np.array([0, 1]), np.array([-50.0, np.nan]), np.array([1.0, 80.0]))[0]
    np.testing.assert_allclose(far, 0.0, atol=1e-6)


def _ring_window(q: np.ndarray, n: int, g: float, size: tuple[int, int]) -> list[int]:
    """The window by hand: the ring g cells outside the tag through OpenCV's projection, floored / ceiled, clipped."""
    H = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), q.astype(np.float32))
    ring = np.array([[[-g, -g], [n + g, -g], [n + g, n + g], [-g, n + g]]])
    r = cv2.perspectiveTransform(ring, H.astype(np.float64))[0]
    lo, hi = np.floor(r.min(axis=0)), np.ceil(r.max(axis=0))
    return [int(max(lo[0], 0)), int(max(lo[1], 0)), int(min(hi[0], size[0] - 1)), int(min(hi[1], size[1] - 1))]


def test_template_windows_by_hand():
    q = np.array([[[10, 10], [50, 12], [52, 52], [12, 50]],  # TL leftmost and topmost, BR rightmost and lowest
                  [[14, 12], [54, 9], [50, 50], [9, 53]],  # TR rightmost and topmost, BL leftmost and lowest
                  [[-5, 30], [35, 28], [36, 70], [-6, 69]],  # off the left edge: clipped to 0
                  [[70, 60], [100, 61], [101, 90], [69, 91]],  # past the bottom right: clipped to 99 / 79
                  [[100, 100], [200, 200], [200, 100], [100, 200]]], float)  # a bow tie: none
    win = template_windows(q, 8, 0.5, (100, 80))
    assert win.dtype == np.int64
    for k in range(4):
        assert win[k].tolist() == _ring_window(q[k], 8, 0.5, (100, 80)), k
    assert win[2, 0] == 0 and win[3, 2:].tolist() == [99, 79]
    np.testing.assert_array_equal(win[4], -1)
    # a perspective tag: the ring's points are not an affine image of the tag's (w != 1)
    qp = np.array([[[20, 20], [60, 25], [58, 55], [22, 60]]], float)
    np.testing.assert_array_equal(template_windows(qp, 8, 1.0, (100, 80))[0], _ring_window(qp[0], 8, 1.0, (100, 80)))
    far = np.array([[[200, 10], [240, 10], [240, 50], [200, 50]]], float)  # right of a 100 px wide image
    np.testing.assert_array_equal(template_windows(far, 8, 0.5, (100, 200)), [[-1, -1, -1, -1]])
    left = np.array([[[-20, 10], [-5, 10], [-5, 30], [-20, 30]]], float)  # left of it (within the sane margin)
    np.testing.assert_array_equal(template_windows(left, 8, 0.0, (100, 200)), [[-1, -1, -1, -1]])
    edge = np.array([[[-20, 10], [-0.3, 10], [-0.3, 30], [-20, 30]]], float)  # one pixel column of it: x = 0
    np.testing.assert_array_equal(template_windows(edge, 8, 0.0, (100, 200)), [[0, 10, 0, 30]])
    # a window over MAX_TAG_WINDOW_PX (160,000 px) is not read: 399 x 400 and 400 x 400 are, 400 x 401 not
    for wx, wy, want in ((399, 400, True), (400, 400, True), (400, 401, False)):
        big = np.array([[[0, 0], [wx - 1, 0], [wx - 1, wy - 1], [0, wy - 1]]], float) + [12.0, 7.0]
        got = template_windows(big, 8, 0.0, (1000, 1000))[0].tolist()
        assert got == ([12, 7, 12 + wx - 1, 7 + wy - 1] if want else [-1, -1, -1, -1]), (wx, wy)


def test_template_batches_by_hand():
    win = np.array([[3, 4, 12, 13], [-1, -1, -1, -1], [5, 2, 24, 11], [7, 9, 21, 18], [8, 3, 22, 12], [6, 6, 6, 6]])
    # areas 100, -, 200, 150, 150, 1: in order, a batch closes before the window that would overflow it
    got = template_batches(win, budget=300)
    assert [b.tolist() for b in got] == [[0, 2], [3, 4], [5]]  # 300 and 300: exactly the budget, 1
    assert [b.tolist() for b in template_batches(win, budget=301)] == [[0, 2], [3, 4, 5]]  # 300, 301
    assert [b.tolist() for b in template_batches(win, budget=100)] == [[0], [2], [3], [4], [5]]
    assert [b.tolist() for b in template_batches(win)] == [[0, 2, 3, 4, 5]]
    assert template_batches(np.full((2, 4), -1)) == []



def test_refine_template_empty_unfitted_and_blur_guess():
    img, truth, q0 = scene("small")
    out = refine_template(img, np.zeros((0, 4, 2)), CELLS01[:0], 2.4, 1.0)
    assert [a.shape for a in out] == [(0, 4, 2), (0, 2), (0,), (0,)]
    centre = truth[:1, :4].mean(axis=1, keepdims=True)
    tiny = centre + (truth[:1, :4] - centre) * 0.12  # 3.9 px sides: fewer than 30 pixels to fit
    bad = np.array([[[100, 100], [200, 200], [200, 100], [100, 200]]], float)  # no window at all
    q = np.concatenate([tiny, bad])
    for guess, blur_tiny, blur_bad in ((1.0, 1.0, 1.0), (np.nan, 1.0, 1.0), (1e9, MAX_BLUR_PX, MAX_BLUR_PX),
                                       (0.01, 0.3, 0.2), (0.25, 0.3, 0.25), (0.5, 0.5, 0.5)):
        c, ctr, ok, blur = refine_template(img, q, CELLS01, 2.4, guess)
        np.testing.assert_array_equal(c, q)
        assert not ok.any()
        np.testing.assert_allclose(ctr[0], diag_centre(tiny)[0], atol=1e-9)
        np.testing.assert_allclose(blur, [blur_tiny, blur_bad], rtol=1e-12)


def test_refine_template_iterations():
    img, truth, q0 = scene("tilt")
    c, ctr, ok, blur = refine_template(img, q0, CELLS01, 2.4, 1.0, iterations=0)
    assert ok.all()
    np.testing.assert_allclose(c, q0, atol=1e-4)  # the start, through its homography
    np.testing.assert_allclose(ctr, diag_centre(q0), atol=1e-4)
    np.testing.assert_array_equal(blur, 1.0)
    c, ctr, ok, blur = refine_template(img, q0, CELLS01, 2.4, 1.0, iterations=1)
    assert 0.08 < rms_px(c - truth[:, :4]) < 0.24  # measured 0.160: one damped step from 0.97
    c, ctr, ok, blur = refine_template(img, q0, CELLS01, 2.4, 1.0, iterations=2)
    assert rms_px(c - truth[:, :4]) < 0.032  # measured 0.0210
    c, ctr, ok, blur = refine_template(img, q0, CELLS01, 2.4, 1.0)
    assert rms_px(c - truth[:, :4]) < 0.033  # measured 0.0217
    assert np.abs(blur - 1.041).max() < 0.03  # measured 1.025, 1.021
    for guess, measured in ((1.6, 0.0214), (0.6, 0.0223)):  # other blur guesses: the same accuracy
        c, ctr, ok, blur = refine_template(img, q0, CELLS01, 2.4, guess)
        assert ok.all() and rms_px(c - truth[:, :4]) < 1.5 * measured, guess
    # 3.5 px off along x: the trust region walks it back in steps of at most 0.4 cell
    c, ctr, ok, blur = refine_template(img, truth[:, :4] + [3.5, 0.0], CELLS01, 2.4, 1.0)
    assert ok.all() and np.abs(c - truth[:, :4]).max() < 0.042  # measured 0.0277


def test_refine_template_in_batches(monkeypatch):
    import rgbt.detect.template as template

    img, truth, q0 = scene("small")
    whole = refine_template(img, q0, CELLS01, 2.4, 1.0)
    win = template_windows(q0, 8, 1.0, (img.shape[1], img.shape[0]))
    area = (win[:, 2] - win[:, 0] + 1) * (win[:, 3] - win[:, 1] + 1)
    monkeypatch.setattr(template, "MAX_TEMPLATE_BATCH_PX", int(area.max()))  # one tag a batch
    assert len(template_batches(win)) == 2
    parts = refine_template(img, q0, CELLS01, 2.4, 1.0)
    for k in range(2):
        one = refine_template(img, q0[k:k + 1], CELLS01[k:k + 1], 2.4, 1.0)
        for a, b in zip(parts, one, strict=True):
            np.testing.assert_array_equal(a[k], b[0])
    assert rms_px(parts[0] - truth[:, :4]) < 0.032 and rms_px(whole[0] - truth[:, :4]) < 0.032  # measured 0.0213


def test_edges_reject_outlier_profiles():
    # two dark blobs on tag 0's top edge: their profiles are outliers (0.37 px on its corners if kept)
    img, truth, q0, depth = _edge_inputs("tilt")
    im = img.copy()
    for frac in (0.3, 0.5):
        p = truth[0, 0] + frac * (truth[0, 1] - truth[0, 0])
        cv2.circle(im, (int(round(p[0] * 16)), int(round(p[1] * 16))), 32, 40, -1, lineType=cv2.LINE_AA, shift=4)
    c, ok, sig = edges.refine_edges(im, q0, depth, 8, 0.024 / 0.08 * 8, 1.0, 1.0)
    assert ok.all()
    assert np.abs(c[0, :2] - truth[0, :2]).max() < 0.053  # measured 0.0354
    assert rms_px(c - truth[:, :4]) < 0.034  # measured 0.0226


@functools.cache
def _distorted_tag(k: float) -> tuple[np.ndarray, np.ndarray]:
    """A tag seen through a radial lens: undistorted x_u = c + (x_d - c)(1 + k |x_d - c|^2), c = (60, 60), area-
    averaged from 4x; returns the image and the true distorted TL, TR, BR, BL, centre (5, 2)."""
    W, s, t, c = 150, 900.0, np.array([70.0, 65.0]), np.array([60.0, 60.0])
    ppm = 4 * 1.5 * s
    tex, m = B1.render(ppm)
    j = (np.arange(4 * W) + 0.5) / 4 - 0.5
    xd, yd = np.meshgrid(j, j)
    r2 = (xd - c[0]) ** 2 + (yd - c[1]) ** 2
    bx, by = (c[0] + (xd - c[0]) * (1 + k * r2) - t[0]) / s, (c[1] + (yd - c[1]) * (1 + k * r2) - t[1]) / s
    big = cv2.remap(tex, ((bx + m) * ppm - 0.5).astype(np.float32), ((by + m) * ppm - 0.5).astype(np.float32),
                    cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (W, W), interpolation=cv2.INTER_AREA).astype(np.float64)
    img = cv2.GaussianBlur(img, (0, 0), 0.8) + np.random.default_rng(0).normal(0, 0.5, img.shape)
    P = np.array([[0, 0], [0.08, 0], [0.08, 0.08], [0, 0.08], [0.04, 0.04]]) * s + t
    d = P.copy()
    for _ in range(50):  # invert the lens by fixed point
        d = c + (P - c) / (1 + k * ((d - c) ** 2).sum(1, keepdims=True))
    return np.clip(np.round(img), 0, 255).astype(np.uint8), d


def test_refine_template_follows_lens_distortion():
    img, truth = _distorted_tag(1e-6)
    # a homography through the true corners misses the true centre by 0.155 px; the side bows recover it
    Hh = cv2.getPerspectiveTransform(np.float32([[0, 0], [8, 0], [8, 8], [0, 8]]), truth[:4].astype(np.float32))
    assert np.linalg.norm(cv2.perspectiveTransform(np.float64([[[4, 4]]]), Hh)[0, 0] - truth[4]) > 0.15
    q0 = truth[None, :4] + np.random.default_rng(1).uniform(-0.7, 0.7, (1, 4, 2))
    c, ctr, ok, blur = refine_template(img, q0, CELLS01[:1], 1.0, 1.0)
    assert ok[0]
    assert rms_px(c[0] - truth[:4]) < 0.082  # measured 0.0549
    assert np.linalg.norm(ctr[0] - truth[4]) < 0.018  # measured 0.0120
    assert abs(blur[0] - 0.850) < 0.013  # blur 0.8 with the area average: sqrt(0.64 + 1/12) = 0.850 (measured 0.842)


def _fit_state():
    img, truth, q0 = scene("tilt")
    win = template_windows(q0, 8, 1.0, (img.shape[1], img.shape[0]))
    fit = _TemplateFit(img, q0, CELLS01, 2.4, 1.0, win)
    H, bow, phot = fit.H.copy(), fit.bow.copy(), fit.phot.copy()
    bow[:] = [[0.3, -0.2, 0.25, 0.1], [-0.2, 0.3, 0.1, -0.25]]  # every term of the state away from 0
    phot[:, 1:3] = [[5, -3], [-4, 6]]
    phot[:, 5:8] = [[10, -5, 8], [-6, 4, 7]]
    phot[:, 8:10] = [[20, -10], [-15, 12]]
    return fit, H, bow, phot


# measured |J - finite difference| / |finite difference| per state column: homography 0.037-0.047 (the grid's
# piecewise-linear lookup), bows 0.012-0.015, photometry < 1e-4 (linear), blur 0.209 (heat equation on the grid)
JAC_TOL = [0.07] * 8 + [0.023] * 4 + [1e-4] * 4 + [0.31] + [1e-4] * 5


@pytest.mark.parametrize("bowed", [True, False])
def test_template_jacobian_against_finite_differences(bowed):
    fit, H, bow, phot = _fit_state()
    if not bowed:  # the start of every fit: no bow (the bow columns then come from the first f(p_u), f(p_v))
        bow[:] = 0.0
    I, J = fit.evaluate(H, bow, phot, True)
    # a homography is defined up to scale: 3 H gives the same model and the same Jacobian
    I3, J3 = fit.evaluate(3.0 * H, bow, phot, True)
    assert np.abs(I3 - I).max() < 0.01  # grey levels 0..255; measured 0.0038 (float32 pixel coordinates)
    for p in range(fit.NP):
        assert np.linalg.norm(J3[p] - J[p]) <= 1e-3 * np.linalg.norm(J[p]), p
    np.testing.assert_array_equal(fit.evaluate(H, bow, phot, False)[0], I)
    for p in range(fit.NP):
        h = 1e-3 if p < 12 else (0.02 if p == 16 else 1.0)
        st = np.zeros((fit.T, fit.NP))
        st[:, p] = h
        Ip, _ = fit.evaluate(*fit.apply(H, bow, phot, st), False)
        Im, _ = fit.evaluate(*fit.apply(H, bow, phot, -st), False)
        fd = (Ip.astype(np.float64) - Im) / (2 * h)
        assert np.linalg.norm(J[p] - fd) < JAC_TOL[p] * np.linalg.norm(fd), p


# measured corner RMS (px) per scene and start (0: truth + up to 1 px at random, 1: 1.5 px, 2: 3 px off on both
# axes, signs as in 0); the bound is 1.5x
TABLE = {
    "edges": {("tilt", 0): 0.0202, ("tilt", 1): 0.0201, ("tilt", 2): 0.0204, ("inv", 0): 0.0240, ("inv", 1): 0.0233,
              ("inv", 2): 0.0233, ("tiny", 0): 0.0245, ("tiny", 1): 0.3405, ("sharp", 0): 0.0210, ("sharp", 1): 0.0210,
              ("sharp", 2): 0.0208, ("framed", 0): 0.0260, ("distorted", 0): 0.0757, ("distorted", 1): 0.0744,
              ("distorted", 2): 0.0745, ("ramp3", 0): 0.0220},
    "template": {("tilt", 0): 0.0217, ("tilt", 1): 0.0225, ("tilt", 2): 0.0227, ("inv", 0): 0.0177,
                 ("inv", 1): 0.0181, ("inv", 2): 0.0185, ("small", 0): 0.0213, ("tiny", 0): 0.0169,
                 ("sharp", 0): 0.0339, ("sharp", 1): 0.0410, ("sharp", 2): 0.0194, ("framed", 0): 0.0164,
                 ("distorted", 0): 0.0549, ("distorted", 1): 0.0602, ("distorted", 2): 0.0640,
                 ("ramp3", 0): 0.0191},
}


def _table_scene(name: str):
    """(image, true corners (N, 4, 2), start corners, board, dark tags)."""
    if name == "sharp":
        img, truth, q0 = sharp_scene()
    elif name == "framed":
        img, truth, q0 = framed_tag()
    elif name == "ramp3":
        img, truth, q0 = ramp_scene()
    elif name == "distorted":
        img, t5 = _distorted_tag(1e-6)
        truth, q0 = t5[None], t5[None, :4] + np.random.default_rng(1).uniform(-0.7, 0.7, (1, 4, 2))
    else:
        img, truth, q0 = scene(name)
    b = B1 if name in ("framed", "distorted") else B3 if name == "ramp3" else B2
    return img, truth[:, :4], q0, b, name != "inv"


@functools.cache
def ramp_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three tags on an unevenly lit plate: grey 45..200 plus a quadratic field in x and y (-35..40 levels)."""
    H = board_homography(B3, (300, 140), 1000, 1.0, rx=15, ry=-20, rz=6)
    img, truth = render_board_image(B3, H, (300, 140), blur=1.0, lo=45.0, hi=200.0, dtype=np.float64)
    yy, xx = np.mgrid[0:140, 0:300]
    X, Y = (xx - 150) / 150, (yy - 70) / 70
    img = img + 25 * X * X + 20 * X * Y - 25 * Y * Y + 15 * X + np.random.default_rng(5).normal(0, 0.7, img.shape)
    q0 = truth[:, :4] + np.random.default_rng(3).uniform(-1, 1, truth[:, :4].shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), truth, q0


@pytest.mark.parametrize("method", ["edges", "template"])
def test_accuracy_table(method):
    for (name, start), measured in TABLE[method].items():
        img, truth, q0, b, dark = _table_scene(name)
        q = q0 if start == 0 else truth + (1.5, 3.0)[start - 1] * np.sign(q0 - truth)
        c, _, info = refine_corners(img, q, b.tag_ids, b, method=method, dark_tags=dark)
        assert info["methods"] == {method: len(q)}, (name, start)
        assert rms_px(c - truth) < 1.5 * measured, (name, start)


def test_template_acceptance_rules():
    """A fit is kept only with finite corners that moved at most max(3 px, a cell), the contrast's sign of the
    start, enough pixels and side bows under a tenth of the tag; refused tags keep their input corners."""
    img, truth, q0 = scene("tilt")
    win = template_windows(q0, 8, 1.0, (img.shape[1], img.shape[0]))
    bit = np.linalg.norm(np.roll(q0, -1, axis=1) - q0, axis=2).min(axis=1) / 8  # 10.42, 11.03 px a cell

    def fresh(q=q0, w=win):
        return _TemplateFit(img, q, CELLS01[:len(q)], 2.4, 1.0, w)

    c, ctr, ok, blur = fresh().result()  # the start, unsolved: kept (it moves nothing)
    assert ok.all() and np.abs(c - q0).max() < 1e-4
    np.testing.assert_array_equal(blur, 1.0)
    fit = fresh()
    for k, f in ((0, 1.01), (1, 0.99)):  # moved by 1.01 and 0.99 cells
        fit.H[k] = np.array([[1, 0, f * bit[k]], [0, 1, 0], [0, 0, 1]]) @ fit.H[k]
    c, ctr, ok, _ = fit.result()
    assert ok.tolist() == [False, True]
    np.testing.assert_array_equal(c[0], q0[0])
    np.testing.assert_allclose(ctr[0], diag_centre(q0[:1])[0], atol=1e-9)
    np.testing.assert_allclose(c[1], q0[1] + [0.99 * bit[1], 0], atol=1e-4)
    fit = fresh()
    fit.bow[0, 2], fit.bow[1] = 0.101 * bit[0] * 8, [0.2, -0.099 * bit[1] * 8, 0.3, 0.4]
    c, ctr, ok, _ = fit.result()
    assert ok.tolist() == [False, True]
    centre = cv2.perspectiveTransform(np.array([[[4.0, 4.0]]]), fit.H[1])[0, 0]
    np.testing.assert_allclose(ctr[1], centre + [0.2 + 0.3, -0.099 * bit[1] * 8 + 0.4], atol=1e-9)  # both bows
    fit = fresh()
    fit.phot[0, 3], fit.phot[1, 3] = 0.0, 1e-3  # no contrast left, and a faint one of the start's sign
    assert fit.result()[2].tolist() == [False, True]
    fit.phot[1, 3] = -1e-3
    assert fit.result()[2].tolist() == [False, False]
    fit = fresh()
    fit.H[1] = np.nan
    assert fit.result()[2].tolist() == [True, False]
    # 2.5 px cells: the move limit is 3 px
    small = q0.mean(axis=1, keepdims=True) + 0.24 * (q0 - q0.mean(axis=1, keepdims=True))
    ws = template_windows(small, 8, 1.0, (img.shape[1], img.shape[0]))
    fit = fresh(small, ws)
    assert not fit.few.any() and (np.linalg.norm(np.roll(small, -1, axis=1) - small, axis=2).min(axis=1) / 8 < 3).all()
    for k, d in ((0, 3.05), (1, 2.95)):
        fit.H[k] = np.array([[1, 0, d], [0, 1, 0], [0, 0, 1]]) @ fit.H[k]
    assert fit.result()[2].tolist() == [False, True]
    fit = fresh(small, ws)
    fit.few[:] = [True, False]  # fewer than 30 pixels to fit
    assert fit.result()[2].tolist() == [False, True]
