"""detect() end to end against exact truth: pixel convention, thermal preprocessing and polarity, scales,
degenerate decodes, the synthetic rig, point boards dispatched after the same preprocessing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import DEGENERATE_QUADS, board_homography, corner_errors, render_board_image, rig_board_views, rms_px
from helpers import TAG_BOARD as BOARD

from rgbt.board import Board
from rgbt.detect import Detections, backends, detect, detector
from rgbt.detect.geometry import sane_quads


@pytest.fixture(scope="module")
def rig_views(rig):
    """Three rendered board views of the project's synthetic rig (RGB 2400x1800, thermal 640x512)."""
    return rig_board_views(rig)


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.25, -0.4), (-0.5, 0.5)])
def test_subpixel_shift_moves_corners_by_the_shift(shift):
    size = (800, 600)
    H0 = board_homography(BOARD, size, 900, 0.9, rx=15, ry=-20, rz=8)
    img0, truth0 = render_board_image(BOARD, H0, size, blur=0.8, noise=1.0)
    img1, truth1 = render_board_image(BOARD, board_homography(BOARD, size, 900, 0.9, rx=15, ry=-20, rz=8, shift=shift),
                                      size, blur=0.8, noise=1.0)
    np.testing.assert_allclose(truth1 - truth0, np.broadcast_to(shift, truth0.shape), atol=1e-9)
    d0, d1 = detect(img0, BOARD, camera="rgb"), detect(img1, BOARD, camera="rgb")
    assert len(d0) == len(d1) == len(BOARD.tag_ids) and not d0.reason
    assert rms_px(corner_errors(d0, BOARD, truth0)) < 0.05 and rms_px(corner_errors(d1, BOARD, truth1)) < 0.05
    moved = (d1.corners - d0.corners).reshape(-1, 2).mean(axis=0)
    np.testing.assert_allclose(moved, shift, atol=0.02)
    k = np.searchsorted(BOARD.tag_ids, d0.ids)
    assert rms_px(d0.centres - truth0[k, 4]) < 0.05


def thermal_like(dtype=np.uint8, lo=30.0, hi=200.0, seed=0):
    size = (640, 512)
    H = board_homography(BOARD, size, 700, 1.3, rx=25, ry=-30, rz=15)
    # tags bright on a dark plate, blurred, noisy, on an uneven background
    return render_board_image(BOARD, H, size, blur=1.2, noise=2.5 * (hi - lo) / 170, invert=True, lo=lo, hi=hi,
                              ramp=0.25, dtype=dtype, seed=seed)


def test_thermal_16bit_auto_polarity_and_accuracy():
    img16, truth = thermal_like(np.uint16, lo=21000.0, hi=21000.0 + 170 * 40)
    d = detect(img16, BOARD)
    assert d.camera == "thermal" and d.info["polarity"] == "inverted"
    assert d.info["counts"]["normal@1"] == 0 and d.info["counts"]["inverted@1"] == len(BOARD.tag_ids)
    assert len(d) == len(BOARD.tag_ids) and d.reason == ""
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.2
    # the same scene at 8 bits, and in float kelvins
    img8, _ = thermal_like(np.uint8)
    d8 = detect(img8, BOARD)
    assert len(d8) == len(BOARD.tag_ids) and rms_px(corner_errors(d8, BOARD, truth)) < 0.2
    imgf = (img16.astype(np.float32) / 1000.0 + 270.0)
    imgf[0, :5] = np.nan  # dead pixels do not break the stretch
    df = detect(imgf, BOARD)
    assert len(df) == len(BOARD.tag_ids) and rms_px(corner_errors(df, BOARD, truth)) < 0.2
    # the normal polarity (dark tags) is recognised as such
    dn = detect(255 - img8, BOARD)
    assert dn.info["polarity"] == "normal" and len(dn) == len(BOARD.tag_ids)
    # forcing the wrong polarity finds nothing, and says so
    dw = detect(img8, BOARD, polarity="normal")
    assert len(dw) == 0 and "normal polarity" in dw.reason


def test_rgb_with_inverted_tags_is_found_and_reported():
    size = (800, 600)
    img, truth = render_board_image(BOARD, board_homography(BOARD, size, 900, 1.0, rx=10), size, blur=0.7, invert=True)
    rgb = np.repeat(img[..., None], 3, axis=2)
    rgb[..., 0] = np.clip(rgb[..., 0].astype(int) + 20, 0, 255)  # colour, so "auto" means rgb
    d = detect(rgb, BOARD)
    assert d.camera == "rgb" and d.info["polarity"] == "inverted" and len(d) == len(BOARD.tag_ids)
    assert "inverted polarity" in d.reason
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.1


def test_small_sensor_is_enlarged_and_mapped_back():
    size = (160, 120)
    H = board_homography(BOARD, size, 170, 0.8, rx=10, ry=10)  # ~2 px per tag cell
    img, truth = render_board_image(BOARD, H, size, blur=0.6, noise=1.0, invert=True)
    d = detect(img, BOARD)
    assert d.info["scale"] == 4.0 and d.image_size == (160, 120)
    assert len(d) == len(BOARD.tag_ids)
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.2
    assert detect(img, BOARD, min_detect_px=0).info["scale"] == 1.0


def test_uneven_heating_needs_flattening():
    """A hot spot wider than the board: plain stretching loses tags, the flattened variant finds them."""
    size = (640, 512)
    H = board_homography(BOARD, size, 700, 1.1, rx=15, ry=10)
    img, truth = render_board_image(BOARD, H, size, blur=1.0, invert=True, lo=0.0, hi=60.0, dtype=np.float64)
    yy, xx = np.mgrid[0:512, 0:640]
    hot = 400.0 * np.exp(-(((xx - 250) / 160.0) ** 2 + ((yy - 230) / 140.0) ** 2))
    raw = (img + hot + np.random.default_rng(1).normal(0, 1.0, img.shape)).astype(np.float32)
    plain = detect(raw, BOARD, flatten=False)
    auto = detect(raw, BOARD)
    assert len(auto) == len(BOARD.tag_ids) > len(plain)
    assert auto.info["counts"]["inverted+flat@1"] == len(BOARD.tag_ids)
    assert rms_px(corner_errors(auto, BOARD, truth)) < 0.2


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
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.3


def test_kalibr_style_two_cell_border():
    kal = Board(rows=3, cols=4, tag_size_m=0.088, tag_spacing_m=0.0264, border_bits=2, id_order="bottom_up")
    size = (800, 600)
    H = board_homography(kal, size, 800, 0.8, rx=20, ry=-15)
    img, truth = render_board_image(kal, H, size, blur=0.8, noise=1.0)
    d = detect(img, kal)
    assert len(d) == len(kal.tag_ids)
    assert rms_px(corner_errors(d, kal, truth)) < 0.1


def test_decoder_glitches_are_dropped(monkeypatch):
    """Degenerate quads with valid board ids out of the decoder are dropped and counted, never refined,
    predicted from or returned."""
    size = (800, 600)
    img, truth = render_board_image(BOARD, board_homography(BOARD, size, 900, 1.0, rx=20), size, blur=0.8, noise=1.0)
    orig = detector.decode
    bad = np.stack(list(DEGENERATE_QUADS.values()))

    def glitchy(img_u8, board, backend, refine):
        raw = orig(img_u8, board, backend, refine)
        keep = raw.ids != 6  # tag 6's only decode is a degenerate one
        glitch_ids = np.resize(np.array([6, 13, 0]), len(bad))
        return backends.Raw(np.concatenate([raw.ids[keep], glitch_ids]), np.concatenate([raw.corners[keep], bad]),
                           np.concatenate([raw.rejected, bad]), raw.size)

    monkeypatch.setattr(detector, "decode", glitchy)
    d = detect(img, BOARD, camera="rgb")
    assert len(d) == len(BOARD.tag_ids) and d.info["degenerate_dropped"] >= len(bad)
    assert d.info["recovered"] == [6]  # found again from its neighbours, not from the glitch
    assert sane_quads(d.corners, size).all() and np.isfinite(d.centres).all()
    assert rms_px(corner_errors(d, BOARD, truth)) < 0.06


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
            assert rms_px(d.centres[i_d] - pts[i_t, 4]) < (0.2 if cam == "rgb" else 0.3)
        assert d.info["polarity"] == "inverted"
    rgb_rms, th_rms = rms_px(np.concatenate(errs["rgb"])), rms_px(np.concatenate(errs["thermal"]))
    assert rgb_rms <= 0.3 and th_rms <= 0.5
    # what is measured today: ~0.07 px RGB, ~0.09 px thermal; guard against silent regressions
    assert rgb_rms < 0.15 and th_rms < 0.2


def test_point_boards_are_dispatched_after_thermal_preprocessing(monkeypatch):
    seen = []

    def fake_detect_pattern(gray_u8, board, **kw):
        seen.append(gray_u8)
        n = 0 if len(seen) == 1 else 6  # nothing in the first variant, six points in the next
        return Detections(np.arange(n), np.zeros((n, 0, 2)), np.ones((n, 2)), gray_u8.shape[::-1],
                          reason="" if n else "no chessboard")

    chess = Board(rows=2, cols=3, type="chessboard", square_size_m=0.03)
    monkeypatch.setattr(detector, "detect_pattern", fake_detect_pattern)
    img16 = (np.random.default_rng(0).random((120, 160)) * 4000 + 20000).astype(np.uint16)
    d = detect(img16, chess, camera="thermal", path="c.png")
    assert all(s.dtype == np.uint8 and s.shape == (120, 160) for s in seen) and len(seen) >= 2
    assert d.is_points and len(d) == 6 and d.path == "c.png" and d.camera == "thermal"
    assert d.image_size == (160, 120) and d.info["flatten"] is False


def test_chessboard_goes_through_the_point_target_finders():
    chess = Board(rows=5, cols=7, type="chessboard", square_size_m=0.03)
    img, _ = chess.render(px_per_m=2000)
    d = detect(img, chess)
    assert d.is_points and len(d) == 35 and sorted(d.ids.tolist()) == list(range(35))
    # a 16-bit thermal picture of it (inverted, blurred) is stretched and found the same way
    th = cv2.GaussianBlur((255 - img).astype(np.uint16) * 30 + 10000, (0, 0), 1.0)
    dt = detect(th, chess)
    assert dt.camera == "thermal" and len(dt) == 35
    np.testing.assert_allclose(np.sort(dt.centres, axis=0), np.sort(d.centres, axis=0), atol=0.3)
