"""Tag detection: pixel convention, accuracy against exact ground truth, thermal preprocessing, reasons, CLI."""

from __future__ import annotations

import doctest
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

import rgbt.detect as detmod
from rgbt.board import Board
from rgbt.cli import main
from rgbt.detect import (
    Detections,
    detect,
    detect_file,
    detect_files,
    normalize_to_uint8,
    preprocess_thermal,
    refine_corners,
)
from rgbt.io import ImageReadError

BOARD = Board(rows=4, cols=5, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(7,), name="test-board")
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


# --------------------------------------------------------------------------------------------- rendering
def board_homography(board: Board, size: tuple[int, int], f: float, dist_m: float, rx: float = 0.0,
                     ry: float = 0.0, rz: float = 0.0, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Board metres (x, y, 1) → image pixels (OpenCV convention) for a pinhole camera looking at the board."""
    w, h = size
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    R, _ = cv2.Rodrigues(np.deg2rad(np.array([rx, ry, rz], float)))
    c = np.array([*np.asarray(board.size_m) / 2, 0.0])
    t = np.array([0.0, 0.0, dist_m]) - R @ c
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    H = np.array([[1, 0, shift[0]], [0, 1, shift[1]], [0, 0, 1]]) @ H
    return H / H[2, 2]


def render(board: Board, H: np.ndarray, size: tuple[int, int], *, blur: float = 0.0, noise: float = 0.0,
           invert: bool = False, lo: float = 0.0, hi: float = 255.0, ramp: float = 0.0,
           dtype: type = np.uint8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Exact-truth render: the board texture warped at 4x and area-averaged down, then blur and noise.

    Returns the image and the true pixels (N, 5, 2) of TL, TR, BR, BL, centre of every tag.
    """
    w, h = size
    ss = 4
    # texture resolution: finer than the finest image scale over the board
    bw, bh = board.size_m
    probe = np.array([[0, 0], [bw, 0], [bw, bh], [0, bh]], float)
    d = 1e-3
    scale = max(np.linalg.norm(cv2.perspectiveTransform((probe + [d, 0])[None], H)[0]
                               - cv2.perspectiveTransform(probe[None], H)[0], axis=1).max() / d,
                np.linalg.norm(cv2.perspectiveTransform((probe + [0, d])[None], H)[0]
                               - cv2.perspectiveTransform(probe[None], H)[0], axis=1).max() / d)
    ppm = 1.5 * ss * scale
    tex, m = board.render(ppm)
    A = np.array([[1 / ppm, 0, 0.5 / ppm - m], [0, 1 / ppm, 0.5 / ppm - m], [0, 0, 1]])  # texture px -> m
    S = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])  # image px -> 4x px
    big = cv2.warpPerspective(tex, S @ H @ A, (w * ss, h * ss), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    if invert:
        img = 1.0 - img
    if ramp:
        yy, xx = np.mgrid[0:h, 0:w]
        img = img + ramp * (xx / w + 0.5 * np.sin(3.0 * yy / h))
    img = lo + (hi - lo) * img
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        img = np.clip(np.round(img), info.min, info.max)
    P = board.tag_points()
    pts = np.concatenate([P[..., :2], np.ones(P.shape[:2] + (1,))], axis=-1) @ H.T
    return img.astype(dtype), pts[..., :2] / pts[..., 2:]


def errors(det: Detections, board: Board, truth: np.ndarray) -> np.ndarray:
    """Corner errors (M*4, 2) of the detected tags against the truth (N, 5, 2) ordered like board.tag_ids."""
    k = np.searchsorted(board.tag_ids, det.ids)
    assert np.array_equal(board.tag_ids[k], det.ids)
    return (det.corners - truth[k, :4]).reshape(-1, 2)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt((e**2).sum(axis=-1).mean()))


# --------------------------------------------------------------------------------------------- results
def test_detections_keypoints_json_roundtrip():
    corners = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2)
    d = Detections(np.array([3, 1]), corners, np.array([[1.0, 2.0], [3.0, 4.0]]), (640, 512), path="a.png",
                   camera="thermal", reason="", info={"scale": np.float64(1.0), "ids": np.array([1, 2])})
    assert len(d) == 2 and not d.is_points
    keys, uv = d.keypoints()
    assert keys.tolist() == [15, 16, 17, 18, 19, 5, 6, 7, 8, 9]
    np.testing.assert_array_equal(uv[:4], corners[0])
    np.testing.assert_array_equal(uv[4], [1.0, 2.0])
    keys4, uv4 = d.keypoints(include_centres=False)
    assert keys4.tolist() == [15, 16, 17, 18, 5, 6, 7, 8] and uv4.shape == (8, 2)
    j = json.loads(json.dumps(d.to_json()))
    assert j["ids"] == [3, 1] and np.asarray(j["corners"]).shape == (2, 4, 2) and j["info"]["ids"] == [1, 2]
    back = Detections.from_json(j)
    np.testing.assert_allclose(back.corners, d.corners)
    assert back.path == "a.png" and back.camera == "thermal" and back.image_size == (640, 512)
    # point targets: corners (N, 0, 2); keys are the ids, JSON carries each point as its "corners"
    p = Detections(np.array([0, 4]), np.zeros((2, 0, 2)), np.array([[5.0, 6.0], [7.0, 8.0]]), (10, 10))
    assert p.is_points and p.keypoints()[0].tolist() == [0, 4]
    assert p.to_json()["corners"] == [[[5.0, 6.0]], [[7.0, 8.0]]]
    assert Detections.from_json(p.to_json()).is_points
    e = Detections.empty((100, 50), path="x.png", reason="nothing")
    assert len(e) == 0 and e.corners.shape == (0, 4, 2) and "nothing" in e.summary()


def test_docstring_examples():
    assert doctest.testmod(detmod, optionflags=doctest.ELLIPSIS).failed == 0


def test_preprocessing_stretches_inverts_and_flattens():
    img16 = np.linspace(1000, 3000, 100 * 80).reshape(80, 100).astype(np.uint16)
    u8 = normalize_to_uint8(img16, 0, 100)
    assert u8.dtype == np.uint8 and u8.min() == 0 and u8.max() == 255
    np.testing.assert_array_equal(normalize_to_uint8(img16, 0, 100, invert=True), 255 - u8)
    assert normalize_to_uint8(np.full((10, 10), 7.0)).max() == 0  # flat input: no division by zero
    # a tag-like pattern on a strong ramp: flattening removes the ramp, the pattern survives
    yy, xx = np.mgrid[0:200, 0:300]
    pattern = ((xx // 20 + yy // 20) % 2) * 40.0
    raw = (pattern + 5.0 * xx).astype(np.float32)
    flat = preprocess_thermal(raw, flatten=True).astype(float)
    plain = preprocess_thermal(raw).astype(float)
    left, right = flat[:, 40:80].mean(), flat[:, 220:260].mean()
    assert abs(left - right) < 25 < abs(plain[:, 40:80].mean() - plain[:, 220:260].mean())
    assert flat[(pattern > 0)].mean() - flat[(pattern == 0)].mean() > 60


# ------------------------------------------------------------------------------- pixel convention, accuracy
@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.25, -0.4), (-0.5, 0.5)])
def test_subpixel_shift_moves_corners_by_the_shift(shift):
    size = (800, 600)
    H0 = board_homography(BOARD, size, 900, 0.9, rx=15, ry=-20, rz=8)
    img0, truth0 = render(BOARD, H0, size, blur=0.8, noise=1.0)
    img1, truth1 = render(BOARD, board_homography(BOARD, size, 900, 0.9, rx=15, ry=-20, rz=8, shift=shift),
                          size, blur=0.8, noise=1.0)
    np.testing.assert_allclose(truth1 - truth0, np.broadcast_to(shift, truth0.shape), atol=1e-9)
    d0, d1 = detect(img0, BOARD, camera="rgb"), detect(img1, BOARD, camera="rgb")
    assert len(d0) == len(d1) == len(BOARD.tag_ids) and not d0.reason
    assert rms(errors(d0, BOARD, truth0)) < 0.05 and rms(errors(d1, BOARD, truth1)) < 0.05
    moved = (d1.corners - d0.corners).reshape(-1, 2).mean(axis=0)
    np.testing.assert_allclose(moved, shift, atol=0.02)
    k = np.searchsorted(BOARD.tag_ids, d0.ids)
    assert rms(d0.centres - truth0[k, 4]) < 0.05


def test_refinement_methods_against_truth():
    """The decoder's own corners are biased ~0.5 px toward the tag centre; every refinement fixes most of it."""
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=-25, ry=30, rz=-12)
    img, truth = render(BOARD, H, size, blur=1.0, noise=1.5)
    res = {m: rms(errors(detect(img, BOARD, camera="rgb", refine=m), BOARD, truth))
           for m in ("none", "subpix", "edges", "template", "auto", "apriltag")}
    assert res["none"] > 0.3
    assert res["edges"] < 0.06 and res["template"] < 0.06 and res["auto"] < 0.06
    assert res["subpix"] < res["none"] and res["apriltag"] < res["none"]
    # refine_corners on its own, from the decoder's corners
    d = detect(img, BOARD, camera="rgb", refine="none")
    c, ctr, info = refine_corners(img, d.corners, d.ids, BOARD, method="edges")
    assert info["methods"] == {"edges": len(d)} and 0.3 < info["blur_px"] < 2.0
    k = np.searchsorted(BOARD.tag_ids, d.ids)
    assert rms((c - truth[k, :4]).reshape(-1, 2)) < 0.06
    with pytest.raises(ValueError, match="unknown corner refinement"):
        detect(img, BOARD, refine="magic")


@pytest.mark.parametrize("rz", [0.0, 90.0, 180.0, -125.0])
def test_corner_order_follows_the_tag(rz):
    """TL, TR, BR, BL are the tag's own corners whatever its rotation in the image, in both backends."""
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=10, ry=-15, rz=rz)
    img, truth = render(BOARD, H, size, blur=0.7, noise=1.0)
    for backend in ("opencv", "pupil"):
        d = detect(img, BOARD, camera="rgb", backend=backend)
        assert len(d) == len(BOARD.tag_ids)
        assert rms(errors(d, BOARD, truth)) < 0.06


def test_pupil_backend_agrees_with_opencv():
    pytest.importorskip("pupil_apriltags")
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=20, ry=25, rz=30)
    img, truth = render(BOARD, H, size, blur=0.8, noise=1.0)
    cv_d = detect(img, BOARD, camera="rgb")
    # pupil's own corners (its +0.5 px convention and corner order converted), no refinement of ours
    pu_d = detect(img, BOARD, camera="rgb", backend="pupil", refine="none")
    assert cv_d.ids.tolist() == pu_d.ids.tolist() == BOARD.tag_ids.tolist()
    diff = np.linalg.norm(pu_d.corners - cv_d.corners, axis=2)
    assert diff.max() < 0.3 and np.abs((pu_d.corners - cv_d.corners).reshape(-1, 2).mean(axis=0)).max() < 0.05
    assert rms(errors(pu_d, BOARD, truth)) < 0.15
    # the +0.5 px convention offset would show up as a mean shift; without it the raw corners are 0.5 px off
    raw = detmod._decode_pupil(img, BOARD, "none")
    k = np.argsort(raw.ids)
    assert np.abs((raw.corners[k] + 0.5 - truth[np.searchsorted(BOARD.tag_ids, raw.ids[k]), :4]).mean()) > 0.4
    with pytest.raises(ValueError, match="2-bit border"):
        detect(img, Board(rows=2, cols=2, tag_size_m=0.08, tag_spacing_m=0.02, border_bits=2), backend="pupil")


# ------------------------------------------------------------------------------------------------ thermal
def thermal_like(dtype=np.uint8, lo=30.0, hi=200.0, seed=0):
    size = (640, 512)
    H = board_homography(BOARD, size, 700, 1.3, rx=25, ry=-30, rz=15)
    # tags bright on a dark plate, blurred, noisy, on an uneven background
    return render(BOARD, H, size, blur=1.2, noise=2.5 * (hi - lo) / 170, invert=True, lo=lo, hi=hi, ramp=0.25,
                  dtype=dtype, seed=seed)


def test_thermal_16bit_auto_polarity_and_accuracy():
    img16, truth = thermal_like(np.uint16, lo=21000.0, hi=21000.0 + 170 * 40)
    d = detect(img16, BOARD)
    assert d.camera == "thermal" and d.info["polarity"] == "inverted"
    assert d.info["counts"]["normal@1"] == 0 and d.info["counts"]["inverted@1"] == len(BOARD.tag_ids)
    assert len(d) == len(BOARD.tag_ids) and d.reason == ""
    assert rms(errors(d, BOARD, truth)) < 0.2
    # the same scene at 8 bits, and in float kelvins
    img8, _ = thermal_like(np.uint8)
    d8 = detect(img8, BOARD)
    assert len(d8) == len(BOARD.tag_ids) and rms(errors(d8, BOARD, truth)) < 0.2
    imgf = (img16.astype(np.float32) / 1000.0 + 270.0)
    imgf[0, :5] = np.nan  # dead pixels do not break the stretch
    df = detect(imgf, BOARD)
    assert len(df) == len(BOARD.tag_ids) and rms(errors(df, BOARD, truth)) < 0.2
    # the normal polarity (dark tags) is recognised as such
    dn = detect(255 - img8, BOARD)
    assert dn.info["polarity"] == "normal" and len(dn) == len(BOARD.tag_ids)
    # forcing the wrong polarity finds nothing, and says so
    dw = detect(img8, BOARD, polarity="normal")
    assert len(dw) == 0 and "normal polarity" in dw.reason


def test_rgb_with_inverted_tags_is_found_and_reported():
    size = (800, 600)
    img, truth = render(BOARD, board_homography(BOARD, size, 900, 1.0, rx=10), size, blur=0.7, invert=True)
    rgb = np.repeat(img[..., None], 3, axis=2)
    rgb[..., 0] = np.clip(rgb[..., 0].astype(int) + 20, 0, 255)  # colour, so "auto" means rgb
    d = detect(rgb, BOARD)
    assert d.camera == "rgb" and d.info["polarity"] == "inverted" and len(d) == len(BOARD.tag_ids)
    assert "inverted polarity" in d.reason
    assert rms(errors(d, BOARD, truth)) < 0.1


def test_small_sensor_is_enlarged_and_mapped_back():
    size = (160, 120)
    H = board_homography(BOARD, size, 170, 0.8, rx=10, ry=10)  # ~2 px per tag cell
    img, truth = render(BOARD, H, size, blur=0.6, noise=1.0, invert=True)
    d = detect(img, BOARD)
    assert d.info["scale"] == 4.0 and d.image_size == (160, 120)
    assert len(d) == len(BOARD.tag_ids)
    assert rms(errors(d, BOARD, truth)) < 0.2
    assert detect(img, BOARD, min_detect_px=0).info["scale"] == 1.0


def test_uneven_heating_needs_flattening():
    """A hot spot wider than the board: plain stretching loses tags, the flattened variant finds them."""
    size = (640, 512)
    H = board_homography(BOARD, size, 700, 1.1, rx=15, ry=10)
    img, truth = render(BOARD, H, size, blur=1.0, invert=True, lo=0.0, hi=60.0, dtype=np.float64)
    yy, xx = np.mgrid[0:512, 0:640]
    hot = 400.0 * np.exp(-(((xx - 250) / 160.0) ** 2 + ((yy - 230) / 140.0) ** 2))
    raw = (img + hot + np.random.default_rng(1).normal(0, 1.0, img.shape)).astype(np.float32)
    plain = detect(raw, BOARD, flatten=False)
    auto = detect(raw, BOARD)
    assert len(auto) == len(BOARD.tag_ids) > len(plain)
    assert auto.info["counts"]["inverted+flat@1"] == len(BOARD.tag_ids)
    assert rms(errors(auto, BOARD, truth)) < 0.2


# ------------------------------------------------------------------------------------------- large images
def test_large_image_detected_at_reduced_scale_refined_at_full_resolution():
    W, H_ = 8000, 6000
    ppm = 600.0  # 48 px tags in an 8000 px frame
    tex, m = BOARD.render(ppm)
    A = np.array([[1 / ppm, 0, 0.5 / ppm - m], [0, 1 / ppm, 0.5 / ppm - m], [0, 0, 1]])
    Hm = np.array([[600.0, 40.0, 3000.0], [-30.0, 620.0, 2500.0], [0.02, 0.01, 1.0]])
    img = cv2.warpPerspective(tex, Hm @ A, (W, H_), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    P = BOARD.tag_points()
    pts = np.concatenate([P[..., :2], np.ones(P.shape[:2] + (1,))], -1) @ Hm.T
    truth = pts[..., :2] / pts[..., 2:]
    # OpenCV's defaults at full resolution miss these tags (minimum perimeter: 3% of 8000 px)
    plain = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    _, ids, _ = plain.detectMarkers(img)
    assert ids is None or len(ids) < len(BOARD.tag_ids) // 2
    d = detect(img, BOARD)
    assert d.camera == "rgb" and d.image_size == (W, H_)
    assert len(d) == len(BOARD.tag_ids) and d.info["scale"] < 1.0
    assert rms(errors(d, BOARD, truth)) < 0.3


# ----------------------------------------------------------------------------------------------- reasons
def test_no_tags_gives_a_reason():
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur(rng.normal(128, 40, (480, 640)), (0, 0), 2).clip(0, 255).astype(np.uint8)
    d = detect(noise, BOARD)
    assert len(d) == 0 and d.reason.startswith("no board found") and "polarity" in d.reason
    flat = detect(np.full((480, 640), 77, np.uint8), BOARD)
    assert len(flat) == 0 and "contrast" in flat.reason
    assert "0 tags: no board found" in flat.summary()


def test_tags_too_small_or_blurred_or_of_another_board():
    size = (640, 480)
    H = board_homography(BOARD, size, 700, 1.2)
    img, _ = render(BOARD, H, size, blur=0.8)
    tiny = cv2.resize(img, (64, 48), interpolation=cv2.INTER_AREA)  # about 0.6 px per tag cell
    d = detect(tiny, BOARD)
    assert len(d) == 0 and "too small" in d.reason
    blurred = detect(cv2.GaussianBlur(img, (0, 0), 4.0), BOARD)
    assert len(blurred) == 0 and "blurred" in blurred.reason
    other = Board(rows=4, cols=5, tag_size_m=0.08, tag_spacing_m=0.024, first_id=100)
    wrong = detect(img, other)
    assert len(wrong) == 0 and "not on this board" in wrong.reason and "100–119" in wrong.reason


def test_partly_visible_board_says_how_many_are_missing():
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0)
    img, truth = render(BOARD, H, size, blur=0.8)
    hidden = img.copy()
    for tid in (12, 13, 17, 18):  # occlude four of the 19 tags
        q = truth[BOARD.tag_ids.tolist().index(tid), :4]
        cv2.fillConvexPoly(hidden, np.round(q).astype(np.int32), 255)
    d = detect(hidden, BOARD, camera="rgb", recover=False)
    assert len(d) == len(BOARD.tag_ids) - 4
    assert d.reason.startswith("found 15 of the about 19 tags")


def test_duplicate_ids_keep_the_main_board():
    size = (1200, 600)
    left = board_homography(BOARD, size, 900, 1.6, shift=(-300, 0))
    right = board_homography(BOARD, size, 900, 2.2, shift=(300, 40))
    a, ta = render(BOARD, left, size, blur=0.7)
    b, _ = render(BOARD, right, size, blur=0.7)
    img = np.minimum(a, b)  # two identical boards in one photo
    d = detect(img, BOARD, camera="rgb")
    n = len(BOARD.tag_ids)
    assert len(d) == n and len(np.unique(d.ids)) == n
    assert d.info["duplicates_dropped"] == n and "more than once" in d.reason
    assert rms(errors(d, BOARD, ta)) < 0.1  # the larger (nearer) board wins
    both = detect(img, BOARD, camera="rgb", keep_duplicates=True)
    assert len(both) == 2 * n


def test_kalibr_style_two_cell_border():
    kal = Board(rows=3, cols=4, tag_size_m=0.088, tag_spacing_m=0.0264, border_bits=2, id_order="bottom_up")
    size = (800, 600)
    H = board_homography(kal, size, 800, 0.8, rx=20, ry=-15)
    img, truth = render(kal, H, size, blur=0.8, noise=1.0)
    d = detect(img, kal)
    assert len(d) == len(kal.tag_ids)
    assert rms(errors(d, kal, truth)) < 0.1


def test_missed_tags_are_recovered_from_their_neighbours(monkeypatch):
    size = (800, 600)
    H = board_homography(BOARD, size, 900, 1.0, rx=20)
    img, truth = render(BOARD, H, size, blur=0.8, noise=1.0)
    orig = detmod._decode

    def forgetful(img_u8, board, backend, refine):
        raw = orig(img_u8, board, backend, refine)
        keep = ~np.isin(raw.ids, [6, 13])  # pretend the decoder could not read two tags
        return detmod._Raw(raw.ids[keep], raw.corners[keep], raw.rejected, raw.size)

    monkeypatch.setattr(detmod, "_decode", forgetful)
    d = detect(img, BOARD, camera="rgb")
    assert sorted(d.info["recovered"]) == [6, 13] and len(d) == len(BOARD.tag_ids)
    assert rms(errors(d, BOARD, truth)) < 0.06
    assert len(detect(img, BOARD, camera="rgb", recover=False)) == len(BOARD.tag_ids) - 2
    # a blank patch where a tag should be is not "recovered"
    blanked = img.copy()
    q = truth[BOARD.tag_ids.tolist().index(6), :4]
    cv2.fillConvexPoly(blanked, np.round(q).astype(np.int32), 0)
    d2 = detect(blanked, BOARD, camera="rgb")
    assert 6 not in d2.ids.tolist() and 13 in d2.info["recovered"]


def test_a_prediction_a_cell_off_is_replaced_by_the_pattern_match():
    """Near a fisheye's rim a neighbours' prediction can be a cell or more off (the template fit then settles
    one cell off, where the 2-cell border still overlaps): matching the known pattern in the locally
    rectified patch puts it back."""
    kal = Board(rows=3, cols=4, tag_size_m=0.088, tag_spacing_m=0.0264, border_bits=2, id_order="right_to_left")
    size = (800, 600)
    img, truth = render(kal, board_homography(kal, size, 800, 0.8, rx=35, ry=-20), size, blur=0.9, noise=1.0)
    k = 5
    q_true = truth[k, :4]
    n = detmod._n_cells(kal)
    Hq = detmod._homographies_from_corners(q_true[None], n)[0]
    # 1.3 cells to the right, 0.8 cell down, 10% too small: in the tag's own frame
    c = np.array([[0, 0], [n, 0], [n, n], [0, n]], float) * 0.9 + [1.3 + 0.5, 0.8 + 0.5]
    off = cv2.perspectiveTransform(c[None], Hq)[0]
    assert np.abs(off - q_true).max() > 8
    al, score = detmod._align_predicted(img, off[None], kal, [int(kal.tag_ids[k])], True, 0.9)
    assert score[0] > 0.8 and np.abs(al[0] - q_true).max() < 1.0
    # the patch is the same size whatever the quad: a huge or degenerate one gets none
    patch, _ = detmod._rectified_patch(img, off, n)
    assert patch.shape == ((n + 2 * detmod._PATCH_MARGIN) * detmod._PATCH_PPC,) * 2
    assert detmod._rectified_patch(img, off * 1e6, n) is None
    assert detmod._rectified_patch(img, np.full((4, 2), np.nan), n) is None


def test_bit_verified_reads_must_stay_unambiguous():
    """Predicted tags may read up to ~15% of their bits wrong, but only while no other code (any id, any
    rotation) is as close: tag36h11's codes are >= 11 bits apart."""
    book = detmod._code_book("tag36h11")
    assert book.shape == (587, 4, 36)
    bits = book[5, 0].reshape(6, 6).copy()
    assert detmod._nearest_other_code(bits, "tag36h11", 5) >= 11
    flipped = bits.copy().reshape(-1)
    flipped[[0, 7, 20, 33]] ^= True  # four wrong bits: still far nearer tag 5 than anything else
    assert 2 * 4 < detmod._nearest_other_code(flipped.reshape(6, 6), "tag36h11", 5)
    other = book[9, 0].reshape(6, 6)  # another tag where tag 5 should be
    assert detmod._nearest_other_code(other, "tag36h11", 5) == 0
    rotated = np.rot90(bits, 1)  # tag 5 turned by 90 degrees is not tag 5 upright
    assert detmod._nearest_other_code(rotated, "tag36h11", 5) == 0


# --------------------------------------------------------------------- degenerate hypotheses, bounded buffers
# Two blow-ups were seen: detect() on a 160x120 crop with min_detect_px=1 tried to allocate 8.6 GB in the
# template fit's GaussianBlur, and detect_file() on a 1024x1024 16-bit TUM-VI frame once used 23 GB. Every
# buffer sized from corner coordinates is now bounded and degenerate hypotheses are dropped before use.
_DEGENERATE = {
    "nan": np.full((4, 2), np.nan),
    "inf": np.array([[0, 0], [np.inf, 0], [np.inf, np.inf], [0, np.inf]]),
    "huge": np.array([[0, 0], [1e9, 0], [1e9, 1e9], [0, 1e9]]),
    "far": np.array([[0, 0], [40, 0], [40, 40], [0, 40]]) + 1e7,
    "whole_image_x4": np.array([[-1500, -1500], [2500, -1500], [2500, 2500], [-1500, 2500]], float),
    "point": np.full((4, 2), 100.0),
    "collinear": np.array([[100, 100], [200, 100], [300, 100], [400, 100]], float),
    "bow_tie": np.array([[100, 100], [200, 200], [200, 100], [100, 200]], float),
    "sliver": np.array([[100, 100], [900, 100], [900, 101], [100, 101]], float),
    "beyond_horizon": np.array([[100, 100], [200, 100], [1e6, 1e6], [100, 200]], float),
}


def test_degenerate_quads_are_recognised_and_size_nothing():
    size = (1024, 768)
    good = np.array([[[100, 100], [160, 102], [158, 161], [99, 158]]], float)
    bad = np.stack(list(_DEGENERATE.values()))
    assert detmod._sane_quads(good, size).all() and not detmod._sane_quads(bad, size).any()
    n = 10
    win = detmod._template_windows(np.concatenate([good, bad]), n, 1.0, size)
    assert (win[0] >= 0).all() and (win[1:] == -1).all()
    # the template fit's windows: one tag at most _MAX_TAG_WINDOW_PX, one batch at most the budget
    big = np.array([[0, 0], [340, 0], [340, 340], [0, 340]], float) + 10
    many = np.repeat(big[None], 300, axis=0)
    w = detmod._template_windows(many, n, 0.5, size)
    area = (w[:, 2] - w[:, 0] + 1) * (w[:, 3] - w[:, 1] + 1)
    assert (w[:, 0] >= 0).all() and area.max() <= detmod._MAX_TAG_WINDOW_PX
    batches = detmod._template_batches(w)
    assert sorted(np.concatenate(batches).tolist()) == list(range(300))
    assert max(area[b].sum() for b in batches) <= detmod._MAX_TEMPLATE_BATCH_PX
    # edge profiles: however many tags, one pass samples at most _MAX_PROFILE_SAMPLES intensities
    seen = []
    orig = detmod._refine_edges_once

    def spy(gray, corners, *a):
        seen.append(len(corners))
        return orig(gray, corners, *a)

    mp = pytest.MonkeyPatch()
    mp.setattr(detmod, "_refine_edges_once", spy)
    try:
        quads = np.repeat(np.array([[[50, 50], [110, 50], [110, 110], [50, 110]]], float), 1500, axis=0)
        refine_corners(np.full((300, 300), 128, np.uint8), quads, np.resize(BOARD.tag_ids, 1500), BOARD,
                       method="edges", sigma_px=20.0)
    finally:
        mp.undo()
    per_tag = 4 * detmod._n_cells(BOARD) * 5 * (2 * int(np.ceil(detmod._MAX_PROFILE_HALF_PX / 0.25)) + 1)
    assert max(seen) * per_tag <= detmod._MAX_PROFILE_SAMPLES and sum(seen) >= 1500
    # enlargement before decoding: at most 4x, and never beyond max_detect_px
    assert detmod._detect_scale((160, 120), 2600, 10**9) == 4.0
    assert detmod._detect_scale((2000, 1500), 2600, 10**9) == 1.0
    assert detmod._detect_scale((160, 120), 2600, 1) == 1.0


def test_refine_corners_leaves_degenerate_quads_unrefined():
    size = (800, 600)
    img, truth = render(BOARD, board_homography(BOARD, size, 900, 1.0, rx=20), size, blur=0.8, noise=1.0)
    q = np.concatenate([truth[:2, :4], np.stack(list(_DEGENERATE.values()))])
    ids = np.concatenate([BOARD.tag_ids[:2], np.full(len(_DEGENERATE), BOARD.tag_ids[2])])
    for method in ("auto", "edges", "template", "subpix"):
        c, ctr, info = refine_corners(img, q + 0.7, ids, BOARD, method=method)
        assert rms((c[:2] - truth[:2, :4]).reshape(-1, 2)) < (0.5 if method == "subpix" else 0.1), method
        np.testing.assert_array_equal(c[2:], q[2:] + 0.7)
        assert len(info["degenerate"]) == len(_DEGENERATE) and np.isfinite(ctr[:2]).all()
        # an absurd blur guess is clipped (profiles and model grids keep their bounded size)
        c, _, info = refine_corners(img, q + 0.7, ids, BOARD, method=method, sigma_px=1e9)
        assert np.isfinite(c[:2]).all() and info.get("blur_px", 0.0) <= detmod._MAX_BLUR_PX


def test_decoder_glitches_are_dropped(monkeypatch):
    """Degenerate quads with valid board ids out of the decoder are dropped and counted, never refined,
    predicted from or returned."""
    size = (800, 600)
    img, truth = render(BOARD, board_homography(BOARD, size, 900, 1.0, rx=20), size, blur=0.8, noise=1.0)
    orig = detmod._decode
    bad = np.stack(list(_DEGENERATE.values()))

    def glitchy(img_u8, board, backend, refine):
        raw = orig(img_u8, board, backend, refine)
        keep = raw.ids != 6  # tag 6's only decode is a degenerate one
        glitch_ids = np.resize(np.array([6, 13, 0]), len(bad))
        return detmod._Raw(np.concatenate([raw.ids[keep], glitch_ids]), np.concatenate([raw.corners[keep], bad]),
                           np.concatenate([raw.rejected, bad]), raw.size)

    monkeypatch.setattr(detmod, "_decode", glitchy)
    d = detect(img, BOARD, camera="rgb")
    assert len(d) == len(BOARD.tag_ids) and d.info["degenerate_dropped"] >= len(bad)
    assert d.info["recovered"] == [6]  # found again from its neighbours, not from the glitch
    assert detmod._sane_quads(d.corners, size).all() and np.isfinite(d.centres).all()
    assert rms(errors(d, BOARD, truth)) < 0.06


_MEMORY_SCRIPT = """
import json, resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
import cv2
import numpy as np
cv2.setNumThreads(1)
import rgbt.detect as D
from rgbt.board import Board, load_board
which = sys.argv[2]
if which == "tiny_crop":  # detect(160x120 crop, min_detect_px=1) once tried 8.6 GB in GaussianBlur
    d = D.detect(np.load(sys.argv[3]), load_board(sys.argv[4]), camera="rgb", min_detect_px=1)
    print("ok", len(d))
elif which == "many_big_tags":  # template fit on 40 tags of ~400 px windows: ~2 GB if not batched
    D._MAX_TEMPLATE_BATCH_PX = 500_000  # (a quarter of the default, so that this runs in seconds)
    gray = np.full((1024, 1024), 200, np.uint8)
    gray[300:620, 300:620] = 30
    q = np.array([[300, 300], [620, 300], [620, 620], [300, 620]], float) - 0.5
    Q = q[None] + np.random.default_rng(0).normal(0, 1, (40, 4, 2))
    cells = np.stack([D._tag_cells("tag36h11", 2, i) for i in range(40)])
    out = D._refine_template(gray, Q, cells, 3.0, 1e9, iterations=0)
    print("ok", int(out[2].sum()))
elif which == "real_fisheye":  # detect_file(top.png) once used 23 GB; with degenerate decoder output too
    board = load_board(sys.argv[4])
    print("ok", len(D.detect_file(sys.argv[3], board)))
    orig = D._decode
    bad = np.array(json.loads(sys.argv[5]), float)
    def glitchy(img_u8, b, backend, refine):
        raw = orig(img_u8, b, backend, refine)
        ids = np.resize(raw.ids[:3], len(bad))
        return D._Raw(np.concatenate([raw.ids, ids]), np.concatenate([raw.corners, bad]),
                      np.concatenate([raw.rejected, bad]), raw.size)
    D._decode = glitchy
    print("ok", len(D.detect_file(sys.argv[3], board)))
"""


@pytest.fixture(scope="module")
def tiny_crop(tmp_path_factory):
    """The reported case: view_002 of generate_dataset(seed=0, rgb_size=(1600, 1200)) resized to 160x120."""
    from rgbt.synthetic import generate_dataset

    out = generate_dataset(tmp_path_factory.mktemp("tiny"), n_board=3, n_facade=0, seed=0, rgb_size=(1600, 1200),
                           progress=False)
    img = cv2.imread(str(out / "board" / "rgb" / "view_002.jpg"))[..., ::-1]
    np.save(out / "small.npy", cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA))
    return out / "small.npy", out / "board.yaml"


def _run_limited(tmp_path: Path, *args: str, limit_gb: float = 2.0) -> subprocess.CompletedProcess:
    script = tmp_path / "limited.py"
    script.write_text(_MEMORY_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(Path(detmod.__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MALLOC_ARENA_MAX": "2"}
    return subprocess.run([sys.executable, str(script), str(int(limit_gb * 2**30)), *args], capture_output=True,
                          text=True, env=env, timeout=300)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS is a Linux address-space limit")
def test_memory_stays_bounded_under_an_address_space_limit(tmp_path, tiny_crop):
    """The reported blow-ups, each in a process limited to 2 GB of address space (measured peaks: 0.33 GB for
    the crop, 0.37 GB for top.png); and 40 big tags in one template fit under 1.2 GB (batched ~0.55 GB, in
    one piece they need ~2 GB)."""
    res = _run_limited(tmp_path, "tiny_crop", str(tiny_crop[0]), str(tiny_crop[1]))
    assert res.returncode == 0 and res.stdout.startswith("ok"), res.stderr[-800:]
    res = _run_limited(tmp_path, "many_big_tags", limit_gb=1.2)
    assert res.returncode == 0 and res.stdout.strip() == "ok 40", res.stderr[-800:]
    top = REALDATA / "aprilgrid_rs_tag36h11" / "top.png"
    if top.is_file():
        bad = [q.tolist() for q in _DEGENERATE.values()]
        res = _run_limited(tmp_path, "real_fisheye", str(top), str(top.parent / "aprilgrid_6x6.json"),
                           json.dumps(bad))
        assert res.returncode == 0, res.stderr[-800:]
        assert [line.split()[0] for line in res.stdout.split("\n") if line] == ["ok", "ok"], res.stdout


# ------------------------------------------------------------------------------------- the synthetic rig
@pytest.fixture(scope="session")
def rig_views(rig):
    """Three rendered board views of the project's synthetic rig (RGB 2400x1800, thermal 640x512)."""
    poses = rig.board_poses(9, seed=11)
    rng = np.random.default_rng(7)
    return [rig.render_board_view(poses[i], rng) for i in (0, 4, 7)]


def test_synthetic_rig_corner_accuracy(rig_views):
    """Targets: <= 0.3 px RMS in RGB, <= 0.5 px in thermal (strong barrel distortion, blur, inverted)."""
    errs = {"rgb": [], "thermal": []}
    for v in rig_views:
        for cam, img, ids, pts in (("rgb", v.rgb, v.rgb_ids, v.rgb_all), ("thermal", v.thermal, v.thermal_ids,
                                                                          v.thermal_all)):
            d = detect(img, v.board)
            assert d.camera == cam
            common, i_d, i_t = np.intersect1d(d.ids, ids, return_indices=True)
            assert len(common) >= 0.9 * len(ids) > 0
            errs[cam].append((d.corners[i_d] - pts[i_t, :4]).reshape(-1, 2))
            # centres: the tag model's centre follows the lens distortion, not just the diagonals
            assert rms(d.centres[i_d] - pts[i_t, 4]) < (0.2 if cam == "rgb" else 0.3)
        assert d.info["polarity"] == "inverted"
    rgb_rms, th_rms = rms(np.concatenate(errs["rgb"])), rms(np.concatenate(errs["thermal"]))
    assert rgb_rms <= 0.3 and th_rms <= 0.5
    # what is measured today: ~0.07 px RGB, ~0.09 px thermal; guard against silent regressions
    assert rgb_rms < 0.15 and th_rms < 0.2


def test_pupil_detector_is_freed_without_crashing(rig_views, tmp_path):
    """pupil-apriltags 1.0.4 segfaults when a detector that has seen a few large images is freed (at exit)."""
    pytest.importorskip("pupil_apriltags")
    names = []  # with the library's own destructor, these six images crash the process when it is freed
    for i, v in enumerate(rig_views):
        for kind, img in (("rgb", cv2.cvtColor(v.rgb, cv2.COLOR_RGB2GRAY)), ("thermal", 255 - v.thermal)):
            names.append(str(tmp_path / f"{kind}{i}.png"))
            cv2.imwrite(names[-1], img)
    script = tmp_path / "free_detector.py"
    script.write_text(
        "import gc, sys, cv2\n"
        "import rgbt.detect as D\n"
        "det = D._pupil_detector('tag36h11', 1.0)\n"
        "n = [len(det.detect(cv2.imread(p, 0))) for p in sys.argv[1:]]\n"
        "del det\n"
        "D._pupil_detector.cache_clear()\n"
        "gc.collect()\n"
        "print('freed', n)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(detmod.__file__).resolve().parents[1])}
    res = subprocess.run([sys.executable, str(script), *names], capture_output=True, text=True, env=env,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-500:]
    assert res.stdout.startswith("freed [")


# ----------------------------------------------------------------------------------- non-AprilTag boards
def test_point_boards_are_dispatched_after_thermal_preprocessing(monkeypatch):
    seen = []

    def fake_detect_pattern(gray_u8, board, **kw):
        seen.append(gray_u8)
        n = 0 if len(seen) == 1 else 6  # nothing in the first variant, six points in the next
        return Detections(np.arange(n), np.zeros((n, 0, 2)), np.ones((n, 2)), gray_u8.shape[::-1],
                          reason="" if n else "no chessboard")

    chess = Board(rows=2, cols=3, type="chessboard", square_size_m=0.03)
    fake = types.ModuleType("rgbt.patterns")
    fake.detect_pattern = fake_detect_pattern
    monkeypatch.setitem(sys.modules, "rgbt.patterns", fake)
    img16 = (np.random.default_rng(0).random((120, 160)) * 4000 + 20000).astype(np.uint16)
    d = detect(img16, chess, camera="thermal", path="c.png")
    assert all(s.dtype == np.uint8 and s.shape == (120, 160) for s in seen) and len(seen) >= 2
    assert d.is_points and len(d) == 6 and d.path == "c.png" and d.camera == "thermal"
    assert d.image_size == (160, 120) and d.info["flatten"] is False


def test_chessboard_goes_through_rgbt_patterns():
    chess = Board(rows=5, cols=7, type="chessboard", square_size_m=0.03)
    img, _ = chess.render(px_per_m=2000)
    d = detect(img, chess)
    assert d.is_points and len(d) == 35 and sorted(d.ids.tolist()) == list(range(35))
    # a 16-bit thermal picture of it (inverted, blurred) is stretched and found the same way
    th = cv2.GaussianBlur((255 - img).astype(np.uint16) * 30 + 10000, (0, 0), 1.0)
    dt = detect(th, chess)
    assert dt.camera == "thermal" and len(dt) == 35
    np.testing.assert_allclose(np.sort(dt.centres, axis=0), np.sort(d.centres, axis=0), atol=0.3)


def test_missing_pupil_apriltags_is_a_clear_error(monkeypatch, image_dir, capsys):
    detmod._pupil_detector.cache_clear()
    monkeypatch.setitem(sys.modules, "pupil_apriltags", None)  # "import pupil_apriltags" now fails
    img = np.full((100, 100), 255, np.uint8)
    with pytest.raises(ImportError, match="pip install"):
        detect(img, BOARD, backend="pupil")
    rc = main(["detect", "--board", str(image_dir / "board.yaml"), str(image_dir / "thermal_1.png"),
               "--backend", "pupil", "--no-progress"])
    assert rc == 2 and "pupil-apriltags" in capsys.readouterr().err
    detmod._pupil_detector.cache_clear()


# ---------------------------------------------------------------------------------------- files and CLI
@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("detect_images")
    size = (640, 480)
    img, _ = render(BOARD, board_homography(BOARD, size, 700, 1.0, rx=15), size, blur=0.8, invert=True)
    cv2.imwrite(str(out / "thermal_1.png"), (img.astype(np.uint16) * 100 + 3000))  # 16-bit thermal
    cv2.imwrite(str(out / "blank.png"), np.full((480, 640), 90, np.uint8))
    (out / "broken.png").write_bytes(b"\x89PNG not really")
    (out / "board.yaml").write_text(yaml.safe_dump(BOARD.to_dict()))
    return out


def test_detect_file_and_batch_skip_unreadable(image_dir, tmp_path):
    d = detect_file(image_dir / "thermal_1.png", BOARD)
    assert len(d) == len(BOARD.tag_ids) and d.path.endswith("thermal_1.png") and d.camera == "thermal"
    with pytest.raises(ImageReadError, match="broken.png"):
        detect_file(image_dir / "broken.png", BOARD)
    with pytest.raises(ImageReadError, match="missing.png"):
        detect_file(image_dir / "missing.png", BOARD)
    dets, bad = detect_files([image_dir, image_dir / "missing.png"], BOARD, progress=False,
                             debug_dir=tmp_path / "dbg")
    assert [Path(x.path).name for x in dets] == ["blank.png", "thermal_1.png"]
    assert [Path(p).name for p, _ in bad] == ["broken.png", "missing.png"] and "cannot decode" in bad[0][1]
    assert len(dets[0]) == 0 and dets[0].reason
    pic = cv2.imread(str(tmp_path / "dbg" / "thermal_1.detect.png"))
    assert pic is not None and pic.shape == (480, 640, 3)  # what the decoder saw
    assert (pic[..., 1] > 200).sum() > 1000  # green tag outlines are drawn


def test_cli_text_json_and_exit_codes(image_dir, capsys):
    board = str(image_dir / "board.yaml")
    rc = main(["detect", "--board", board, str(image_dir), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 0
    assert f"thermal_1.png: {len(BOARD.tag_ids)} tags (inverted polarity)" in out
    assert "blank.png: 0 tags: no board found" in out
    assert "broken.png" in err and "skipped" in err
    assert "2 image(s) read: 1 with tags, 1 without; 1 unreadable" in out

    rc = main(["detect", "--board", board, str(image_dir / "thermal_1.png"), str(image_dir / "broken.png"),
               "--json", "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 0 and "broken.png" in err
    data = json.loads(out)
    assert len(data) == 1 and data[0]["path"].endswith("thermal_1.png")
    assert data[0]["ids"] == BOARD.tag_ids.tolist() and np.asarray(data[0]["corners"]).shape == (19, 4, 2)

    rc = main(["detect", "--board", board, str(image_dir / "broken.png"), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 2 and "none of the 1 image(s) could be read" in err

    rc = main(["detect", "--board", str(image_dir / "nope.yaml"), str(image_dir)])
    assert rc == 2 and "nope.yaml" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- real data
@pytest.mark.skipif(not (REALDATA / "aprilgrid_rs_tag36h11").is_dir(),
                    reason=f"real images not found at {REALDATA} (see ../shared/realdata/README.md)")
def test_kalibr_aprilgrid_real_images():
    from rgbt.board import load_board

    root = REALDATA / "aprilgrid_rs_tag36h11"
    grid = load_board(root / "aprilgrid_6x6.json")
    for name in ("EuRoC.png", "TUM_VI.png"):  # 8-bit and 16-bit grey
        d = detect_file(root / name, grid)
        assert len(d) == 36, (name, d.reason)
        assert not d.info["refine"].get("unrefined")


def test_false_colour_thermal_file_is_read_through_its_palette(tmp_path):
    """A low-resolution iron-palette thermal frame: detect_file recovers the scalar and finds the tags."""
    from rgbt.board import Board as _Board
    from rgbt.detect import detect_file
    from rgbt.io import palette_lut
    from rgbt.synthetic import make_rig

    board = _Board(rows=4, cols=5, tag_size_m=0.12, tag_spacing_m=0.03)
    rig = make_rig(4, rgb_size=(800, 600), thermal_size=(320, 256), board=board)
    lut = palette_lut("iron")
    lut = (lut * 255 if lut.max() <= 1 else lut).astype(np.uint8)
    view = rig.render_board_view(rig.board_poses(1, seed=2)[0], 0)
    path = tmp_path / "ir_0001.png"
    cv2.imwrite(str(path), lut[view.thermal][..., ::-1])
    for camera in ("auto", "thermal"):
        det = detect_file(path, board, camera=camera)
        assert det.camera == "thermal" and det.info["thermal_source"]["source"] == "palette"
        truth = dict(zip(view.thermal_ids.tolist(), view.thermal_all[:, :4], strict=True))
        common = [i for i in det.ids.tolist() if i in truth]
        assert len(common) >= len(view.thermal_ids) - 1
        err = np.concatenate([det.corners[det.ids.tolist().index(i)] - truth[i] for i in common])
        assert np.sqrt((err ** 2).sum(axis=1).mean()) < 0.5
