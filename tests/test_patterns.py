"""Chessboards, circle grids and ChArUco: layouts, rendering, detection accuracy, label consistency.

Boards are rendered with ``Board.render`` and warped with known homographies, so the true pixel of
every keypoint is known. Labels are checked against the truth up to the board's own symmetries,
and the symmetry the detector picks must be the upright one (the same in both cameras of a rig).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rgbt.board import Board, BoardError, load_board
from rgbt.patterns import (
    detect_pattern,
    find_charuco,
    find_chessboard,
    find_circles,
    pattern_grid_shape,
    pattern_keypoint_positions,
    pattern_symmetries,
    pattern_valid_keys,
)

CHESS = Board(rows=6, cols=9, type="chessboard", square_size_m=0.03)
CODED = Board(rows=9, cols=11, type="chessboard", square_size_m=0.0505, hidden_squares=(3, 4, 4, 4))
CIRCLES = Board(rows=6, cols=9, type="circles", spacing_m=0.03)
ACIRCLES = Board(rows=11, cols=4, type="circles", spacing_m=0.02, symmetric=False)
CHARUCO = Board(rows=6, cols=8, type="charuco", square_size_m=0.03, marker_size_m=0.022, dictionary="DICT_4X4_50")


def homography(src_wh, dst_wh, rot_deg=0.0, persp=0.0, scale=1.0, shift=(0.0, 0.0)) -> np.ndarray:
    """Board image -> camera image: centre, rotate, tilt, scale, move."""
    w, h = src_wh
    W, H = dst_wh
    a = np.deg2rad(rot_deg)
    c = np.array([[1, 0, -w / 2], [0, 1, -h / 2], [0, 0, 1.0]])
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [persp / w, 0.3 * persp / h, 1]])
    T = np.array([[scale, 0, W / 2 + shift[0]], [0, scale, H / 2 + shift[1]], [0, 0, 1.0]])
    return T @ R @ c


def view(board, ppm, H, size=(640, 480), blur=1.0, noise=2.0, invert=False, contrast=1.0, seed=0):
    """Warped rendering and the true pixel of every detectable keypoint (keys ascending)."""
    img, margin = board.render(px_per_m=ppm)
    out = cv2.warpPerspective(img.astype(np.float32), H, size, flags=cv2.INTER_LINEAR, borderValue=200)
    if blur:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    out = 128 + contrast * (out - 128)
    if invert:
        out = 255 - out
    out += np.random.default_rng(seed).normal(0, noise, out.shape)
    keys = pattern_valid_keys(board)
    X = (pattern_keypoint_positions(board, keys)[:, :2] + margin) * ppm - 0.5
    return np.clip(out, 0, 255).astype(np.uint8), keys, cv2.perspectiveTransform(X[None], H)[0]


def label_error(board, res, keys, uv):
    """Median pixel error under each board symmetry (index 0 = identity), for the points found."""
    out = []
    for perm in pattern_symmetries(board):
        inv = np.full(len(perm), -1)
        inv[perm[keys]] = keys
        truth = uv[np.searchsorted(keys, inv[res.keys])]
        out.append(float(np.median(np.linalg.norm(res.points - truth, axis=1))))
    return out


def upright(board, res) -> float:
    """x axis of the board's labels, in the image: its cosine with the image's +x direction."""
    X = pattern_keypoint_positions(board, res.keys)[:, :2]
    H, _ = cv2.findHomography(X, res.points, 0)
    p = cv2.perspectiveTransform(np.array([[[0.0, 0.0], [0.01, 0.0]]]) + X.mean(0), H)[0]
    d = p[1] - p[0]
    return float(d[0] / np.linalg.norm(d))


# ------------------------------------------------------------------------------------------ layouts
def test_layouts_and_keys():
    assert pattern_grid_shape(CHESS) == (6, 9) and pattern_grid_shape(CHARUCO) == (5, 7)
    p = pattern_keypoint_positions(CHESS, [0, 1, 9])
    np.testing.assert_allclose(p, [[0.03, 0.03, 0], [0.06, 0.03, 0], [0.03, 0.06, 0]])
    assert np.allclose(CHESS.keypoint_positions([53]), [[0.27, 0.18, 0]])
    np.testing.assert_allclose(pattern_keypoint_positions(ACIRCLES, [0, 1, 4, 5])[:, :2],
                               [[0, 0], [0.04, 0], [0.02, 0.02], [0.06, 0.02]])
    # charuco keys are OpenCV's corner ids, in OpenCV's board frame
    cb = cv2.aruco.CharucoBoard((8, 6), 0.03, 0.022, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    np.testing.assert_allclose(pattern_keypoint_positions(CHARUCO, np.arange(35)), cb.getChessboardCorners(),
                               atol=1e-7)
    with pytest.raises(BoardError, match="key 54"):
        pattern_keypoint_positions(CHESS, [54])
    # corners touching the covered block of a coded board are not detectable
    assert len(pattern_valid_keys(CODED)) == 99 - 25
    assert CHESS.size_m == pytest.approx((0.30, 0.21)) and ACIRCLES.size_m == pytest.approx((0.14, 0.20))


def test_symmetries():
    assert len(pattern_symmetries(CHESS)) == 2  # identity and 180 degrees
    assert len(pattern_symmetries(Board(rows=5, cols=5, type="chessboard", square_size_m=0.02))) == 4
    assert len(pattern_symmetries(ACIRCLES)) == 1  # odd rows: no rotation maps it onto itself
    assert len(pattern_symmetries(Board(rows=6, cols=4, type="circles", spacing_m=0.02, symmetric=False))) == 2
    assert len(pattern_symmetries(CODED)) == 2
    perm = pattern_symmetries(CHESS)[1]
    assert perm[0] == 53 and perm[53] == 0


def test_board_yaml_types(tmp_path):
    (tmp_path / "c.yaml").write_text("type: chessboard\nrows: 9\ncols: 11\nsquare_size_m: 0.0505\n"
                                     "hidden_squares: [3, 4, 4, 4]\n")
    b = load_board(tmp_path / "c.yaml")
    assert b.hidden_squares == (3, 4, 4, 4) and b.name == "c"
    (tmp_path / "a.yaml").write_text("type: circles\nrows: 11\ncols: 4\nspacing_m: 0.02\nsymmetric: false\n")
    assert load_board(tmp_path / "a.yaml").symmetric is False
    (tmp_path / "x.yaml").write_text("type: charuco\nrows: 5\ncols: 7\nsquare_size_m: 0.04\nmarker_size_m: 0.03\n"
                                     "dictionary: 5x5_100\n")
    assert load_board(tmp_path / "x.yaml").dictionary == "5x5_100"
    (tmp_path / "bad.yaml").write_text("type: charuco\nrows: 5\ncols: 7\nsquare_size_m: 0.04\nmarker_size_m: 0.03\n")
    with pytest.raises(BoardError, match="dictionary"):
        load_board(tmp_path / "bad.yaml")
    (tmp_path / "bad2.yaml").write_text("type: chessboard\nrows: 5\ncols: 7\nsquare_size_m: 0.04\n"
                                        "hidden_squares: [5, 6, 4, 4]\n")
    with pytest.raises(BoardError, match="hidden_squares"):
        load_board(tmp_path / "bad2.yaml")
    with pytest.raises(BoardError, match="marker_size_m"):
        Board(rows=5, cols=7, type="charuco", square_size_m=0.04, marker_size_m=0.05, dictionary="DICT_4X4_50")


@pytest.mark.parametrize("board", [CHESS, CODED, CIRCLES, CHARUCO], ids=lambda b: b.type)
def test_render_and_print_files(tmp_path, board):
    img, margin = board.render(px_per_m=2000)
    w, h = board.size_m
    assert img.dtype == np.uint8 and img.shape[1] == int(np.ceil((w + 2 * margin) * 2000))
    svg, png = board.write_print_files(tmp_path / "b", dpi=100)
    text = svg.read_text()
    assert text.startswith("<?xml") and ("<path" in text or "<circle" in text)
    assert png.stat().st_size > 0


# -------------------------------------------------------------------------------------- chessboards
def test_rendered_chessboard_corners_are_exact():
    img, margin = CHESS.render(px_per_m=3000)
    res = find_chessboard(img, CHESS)
    assert res.info["method"] == "sb" and len(res) == 54 and not res.reason
    truth = (CHESS.keypoint_positions(res.keys)[:, :2] + margin) * 3000 - 0.5
    assert np.abs(res.points - truth).max() < 0.06


@pytest.mark.parametrize("rot", [12.0, 168.0, -95.0])
def test_warped_chessboard_accuracy_and_upright_labels(rot):
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    H = homography(img.shape[::-1], (640, 480), rot, 0.35, 1.3)
    im, keys, uv = view(CHESS, ppm, H)
    res = find_chessboard(im, CHESS)
    assert len(res) == 54
    err = label_error(CHESS, res, keys, uv)
    assert min(err) < 0.1
    # the labels chosen are those whose x axis points to the image's right
    assert upright(CHESS, res) > 0
    # and they are the truth whenever the board itself was not turned past 90 degrees
    assert (err[0] < 0.1) == (abs(rot) < 90)


def test_180_degree_turn_gives_the_same_labels_in_two_cameras():
    """A rig sees one pose in both cameras: with the board upside down, both relabel it the same way."""
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    rgb, keys, uv_rgb = view(CHESS, ppm, homography(img.shape[::-1], (640, 480), 178, 0.2, 1.5))
    th, _, uv_th = view(CHESS, ppm, homography(img.shape[::-1], (320, 256), 176, 0.25, 0.7, (5, -3)),
                        size=(320, 256), blur=1.5, noise=3, invert=True, contrast=0.4)
    a, b = find_chessboard(rgb, CHESS), find_chessboard(th, CHESS)
    assert len(a) == 54 and len(b) == 54
    # the true correspondence: truth index -> detected label, must agree between the cameras
    ia = np.argmin(np.linalg.norm(a.points[:, None] - uv_rgb[None], axis=2), axis=1)
    ib = np.argmin(np.linalg.norm(b.points[:, None] - uv_th[None], axis=2), axis=1)
    assert np.array_equal(keys[ia], keys[ib])


def test_mirrored_image_still_gets_front_facing_labels():
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    im, _, _ = view(CHESS, ppm, homography(img.shape[::-1], (640, 480), 10, 0.2, 1.5))
    res = find_chessboard(np.ascontiguousarray(im[:, ::-1]), CHESS)
    X = pattern_keypoint_positions(CHESS, res.keys)[:, :2]
    H, _ = cv2.findHomography(X, res.points, 0)
    J = H[:2, :2] - np.outer(cv2.perspectiveTransform(X.mean(0)[None, None], H)[0, 0], H[2, :2])
    assert np.linalg.det(J) > 0


@pytest.mark.parametrize("shift", [(260.0, 0.0), (0.0, 210.0), (-250.0, -60.0)])
def test_partial_chessboard_gets_true_labels(shift):
    """The board runs off the image: the grid grower finds the visible part, and the board edge in
    sight fixes which part it is."""
    ppm = 1000
    img, _ = CHESS.render(px_per_m=ppm)
    im, keys, uv = view(CHESS, ppm, homography(img.shape[::-1], (640, 480), 8, 0.2, 2.1, shift))
    res = find_chessboard(im, CHESS)
    inside = ((uv > 3) & (uv < np.array([636, 476]))).all(axis=1)
    assert res.info["method"] == "grid" and res.info["partial"] and not res.info["offset_ambiguous"]
    assert len(res) >= inside.sum() - 2 and len(res) < 54
    assert label_error(CHESS, res, keys, uv)[0] < 0.1


@pytest.mark.parametrize("rot", [15.0, 165.0])
def test_coded_board_low_resolution_thermal(rot):
    """A checkerboard with a covered block (MRT-style coded target) in a noisy 382x288 frame,
    low contrast, squares ~12 px: the covered block fixes where the lattice sits."""
    ppm = 400
    img, _ = CODED.render(px_per_m=ppm)
    H = homography(img.shape[::-1], (382, 288), rot, 0.5, 0.6)
    im, keys, uv = view(CODED, ppm, H, size=(382, 288), blur=1.2, noise=4, contrast=0.25, invert=True)
    res = find_chessboard(im, CODED)
    assert len(res) >= 0.9 * len(keys)
    err = label_error(CODED, res, keys, uv)
    assert min(err) < 0.35 and upright(CODED, res) > 0


def test_chessboard_failure_reasons():
    blank = np.full((240, 320), 128, np.uint8)
    res = find_chessboard(blank, CHESS)
    assert len(res) == 0 and "no checkerboard corners" in res.reason and "contrast" in res.reason
    big = Board(rows=3, cols=4, type="chessboard", square_size_m=0.03)
    img, _ = CHESS.render(px_per_m=1000)
    res = find_chessboard(img, big)
    assert len(res) == 0 and "does not fit" in res.reason and "inner corners" in res.reason


# ------------------------------------------------------------------------------------------ circles
@pytest.mark.parametrize("board", [CIRCLES, ACIRCLES], ids=["symmetric", "asymmetric"])
@pytest.mark.parametrize("rot,invert", [(10.0, False), (172.0, False), (-80.0, True)])
def test_circle_grids(board, rot, invert):
    ppm = 1500
    img, _ = board.render(px_per_m=ppm)
    im, keys, uv = view(board, ppm, homography(img.shape[::-1], (800, 600), rot, 0.3, 0.45),
                        size=(800, 600), blur=0.8, invert=invert)
    res = find_circles(im, board)
    assert len(res) == len(keys) and res.info["polarity"] == ("bright" if invert else "dark")
    err = label_error(board, res, keys, uv)
    assert min(err) < 0.15 and upright(board, res) > 0 or len(err) == 1 and err[0] < 0.15


def test_circles_failure_reason():
    res = find_circles(np.full((200, 300), 200, np.uint8), CIRCLES)
    assert len(res) == 0 and "no circle-like blobs" in res.reason
    img, _ = CIRCLES.render(px_per_m=1500)
    res = find_circles(img[:, : img.shape[1] // 2].copy(), CIRCLES)
    assert len(res) == 0 and "needs 54" in res.reason


# ------------------------------------------------------------------------------------------ charuco
@pytest.mark.parametrize("rot,invert", [(0.0, False), (170.0, False), (-60.0, True)])
def test_charuco(rot, invert):
    ppm = 1500
    img, _ = CHARUCO.render(px_per_m=ppm)
    im, keys, uv = view(CHARUCO, ppm, homography(img.shape[::-1], (800, 600), rot, 0.3, 0.45),
                        size=(800, 600), blur=0.8, invert=invert)
    res = find_charuco(im, CHARUCO)
    assert len(res) >= 30
    # the markers fix the labels: no symmetry is needed, even upside down
    assert label_error(CHARUCO, res, keys, uv)[0] < 0.3


# ------------------------------------------------------------------------------------- Detections
def test_detect_pattern_returns_point_detections():
    img, margin = CHESS.render(px_per_m=2000)
    det = detect_pattern(img, CHESS, path="x.png", camera="thermal", info={"flatten": True})
    assert det.corners.shape == (54, 0, 2) and det.centres.shape == (54, 2) and det.is_points
    keys, uv = det.keypoints()
    assert np.array_equal(keys, np.arange(54)) and np.array_equal(uv, det.centres)
    assert det.camera == "thermal" and det.info["flatten"] is True and det.info["method"] == "sb"
    assert det.to_json()["ids"] == list(range(54))
    none = detect_pattern(np.full((100, 100), 90, np.uint8), CHESS)
    assert len(none) == 0 and none.reason
