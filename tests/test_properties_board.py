"""Property-based tests (hypothesis) of the boards: keypoint keys <-> board positions, and symmetry labelling.

Each property names, in a comment, the planted bug it catches (checked with scripts/mutation_check.py).
"""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rgbt.board import Board
from rgbt.board.layout import grid_xy, hidden_mask, pattern_valid_keys
from rgbt.board.symmetry import D4, pattern_symmetries, symmetry_perms


@st.composite
def apriltag_boards(draw):
    rows, cols = draw(st.integers(1, 7)), draw(st.integers(1, 7))
    first = draw(st.integers(0, 20))
    return Board(rows=rows, cols=cols, tag_size_m=draw(st.sampled_from([0.03, 0.088, 0.1])),
                 tag_spacing_m=draw(st.sampled_from([0.006, 0.0264, 0.03])), first_id=first,
                 id_order=draw(st.sampled_from(["top_down", "bottom_up", "right_to_left"])))


@given(apriltag_boards(), st.data())
def test_apriltag_keys_are_tag_corners(board, data):
    # key = 5 * tag_id + k: corners TL, TR, BR, BL, then the centre, of the tag at (row, col) in the board image,
    # derived here from the id order by hand. Catches: a swapped divmod, TR/BL swapped, the centre at s instead
    # of s / 2, pitch without the spacing, or a wrong id order (bottom_up / right_to_left reversed).
    ids = board.tag_ids
    np.testing.assert_array_equal(ids, np.arange(board.first_id, board.first_id + board.rows * board.cols))
    for outside in (board.first_id - 1, board.first_id + board.rows * board.cols):
        try:
            board.tag_grid_position(outside)
            raise AssertionError(f"tag {outside} is not on the board")
        except KeyError:
            pass
    tid = int(data.draw(st.sampled_from(list(ids))))
    k = tid - board.first_id
    r, c = divmod(k, board.cols)
    if board.id_order == "bottom_up":
        r = board.rows - 1 - r
    elif board.id_order == "right_to_left":
        c = board.cols - 1 - c
    s, p = board.tag_size_m, board.tag_size_m + board.tag_spacing_m
    x0, y0 = c * p, r * p
    expect = np.array([[x0, y0, 0], [x0 + s, y0, 0], [x0 + s, y0 + s, 0], [x0, y0 + s, 0],
                       [x0 + s / 2, y0 + s / 2, 0]])
    np.testing.assert_allclose(board.keypoint_positions([5 * tid + j for j in range(5)]), expect, atol=1e-12)
    # every key of the board: distinct positions (keys <-> positions is one-to-one), all inside the outline
    keys = (5 * ids[:, None] + np.arange(5)).reshape(-1)
    pos = board.keypoint_positions(keys)
    assert len(np.unique(np.round(pos / 1e-6).astype(np.int64), axis=0)) == len(keys)
    w, h = board.size_m
    assert pos[:, 0].min() >= -1e-12 and pos[:, 0].max() <= w + 1e-12
    assert pos[:, 1].min() >= -1e-12 and pos[:, 1].max() <= h + 1e-12


@st.composite
def pattern_boards(draw):
    t = draw(st.sampled_from(["chessboard", "circles", "acircles", "charuco"]))
    rows, cols = draw(st.integers(2, 9)), draw(st.integers(2, 9))
    if t == "chessboard":
        hidden = ()
        if draw(st.booleans()) and rows >= 3 and cols >= 3:
            r0, c0 = draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))
            hidden = (r0, c0, draw(st.integers(1, rows + 1 - r0)), draw(st.integers(1, cols + 1 - c0)))
        return Board(rows=rows, cols=cols, type="chessboard", square_size_m=0.025, hidden_squares=hidden)
    if t in ("circles", "acircles"):
        return Board(rows=rows, cols=cols, type="circles", spacing_m=0.02, symmetric=t == "circles")
    return Board(rows=rows, cols=cols, type="charuco", square_size_m=0.04, marker_size_m=0.03,
                 dictionary="DICT_4X4_50")


def _expected_xy(board: Board) -> np.ndarray:
    """The layout of rgbt.board.layout's docstring, by hand (charuco: OpenCV's own corners)."""
    if board.type == "charuco":
        cb = cv2.aruco.CharucoBoard((board.cols, board.rows), board.square_size_m, board.marker_size_m,
                                    cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
        return np.asarray(cb.getChessboardCorners(), dtype=np.float64)[:, :2]
    out = []
    for r in range(board.rows):
        for c in range(board.cols):
            if board.type == "chessboard":
                out.append(((c + 1) * board.square_size_m, (r + 1) * board.square_size_m))
            elif board.symmetric:
                out.append((c * board.spacing_m, r * board.spacing_m))
            else:
                out.append(((2 * c + r % 2) * board.spacing_m, r * board.spacing_m))
    return np.array(out)


@given(pattern_boards())
def test_pattern_keys_are_the_documented_layout(board):
    # Catches: row-major vs column-major keys, (c + 1) -> c (origin at the first corner), the asymmetric grid's
    # r % 2 offset lost or on the wrong axis, charuco keys not OpenCV's corner ids, a hidden mask off by a square.
    xy = _expected_xy(board)
    keys = np.arange(len(xy))
    np.testing.assert_allclose(board.keypoint_positions(keys)[:, :2], xy, atol=1e-12)
    np.testing.assert_allclose(board.keypoint_positions(keys)[:, 2], 0)
    np.testing.assert_allclose(grid_xy(board), xy, atol=1e-12)
    # hidden corners: exactly those touching a hidden square (corner (r, c) touches squares r, r+1 x c, c+1)
    hid = hidden_mask(board)
    if board.hidden_squares:
        r0, c0, nr, nc = board.hidden_squares
        sq = {(i, j) for i in range(r0, r0 + nr) for j in range(c0, c0 + nc)}
        for k in keys:
            r, c = divmod(int(k), board.cols)
            assert hid[k] == bool(sq & {(r, c), (r + 1, c), (r, c + 1), (r + 1, c + 1)}), (k, r, c)
    else:
        assert not hid.any()
    np.testing.assert_array_equal(pattern_valid_keys(board), np.flatnonzero(~hid))


def _d4_of_point_set(board: Board, proper_only: bool) -> list[np.ndarray]:
    """By brute force: the D4 maps (about the bounding box's centre) taking the valid points onto themselves."""
    keys = pattern_valid_keys(board)
    xy = grid_xy(board)[keys]
    c = (xy.min(0) + xy.max(0)) / 2
    unit = max(board.square_size_m, board.spacing_m) / 2
    pts = {tuple(v) for v in np.round((xy - c) / unit).astype(int)}
    return [M for M in (D4[:4] if proper_only else D4)
            if {tuple(v) for v in np.round((xy - c) @ M.T / unit).astype(int)} == pts]


@given(pattern_boards(), st.booleans())
def test_symmetries_relabel_points_onto_themselves(board, proper_only):
    # Every perm maps key k to the key whose position is the D4 image of k's (about the pattern's centre), the
    # identity comes first, hidden keys map to -1, perms compose within the set (a group), and there are as many
    # as brute force finds. Catches: a reflection among the proper ones, the wrong centre, perm[j] = k instead of
    # perm[k] = j (the inverse, different for 90 degree turns), -1 fill changed, a map dropped or duplicated.
    perms = pattern_symmetries(board, proper_only)
    assert not any(p.flags.writeable for p in symmetry_perms(board, proper_only))  # the cache is read-only
    assert all(p.flags.writeable for p in perms)  # copies for the caller
    found = _d4_of_point_set(board, proper_only)
    assert len(perms) == len(found)
    keys = pattern_valid_keys(board)
    xy = grid_xy(board)
    c = (xy[keys].min(0) + xy[keys].max(0)) / 2
    np.testing.assert_array_equal(perms[0][keys], keys)  # identity first
    hidden = np.flatnonzero(hidden_mask(board))
    for perm, M in zip(perms, found, strict=True):
        np.testing.assert_array_equal(perm[hidden], -1)
        np.testing.assert_allclose(xy[perm[keys]] - c, (xy[keys] - c) @ M.T.astype(float), atol=1e-9)
        assert sorted(perm[keys]) == sorted(keys)
    as_sets = {tuple(p[keys]) for p in perms}
    if np.linalg.matrix_rank(xy[keys] - c, tol=1e-9) == 2:  # on a line (or one point) two maps can coincide
        assert len(as_sets) == len(perms)
    for p in perms:
        for q in perms:
            assert tuple(p[q[keys]]) in as_sets  # closed under composition


def test_hidden_keys_have_no_image():
    # An example the property may not draw in few examples: the coded chessboard's hidden corners map to -1
    # under every symmetry (catches a changed fill value), the others onto valid keys.
    board = Board(rows=9, cols=11, type="chessboard", square_size_m=0.0505, hidden_squares=(3, 4, 4, 4))
    hidden = np.flatnonzero(hidden_mask(board))
    assert len(hidden) == 25
    for perm in pattern_symmetries(board, proper_only=False):
        assert np.all(perm[hidden] == -1)
        assert set(perm[pattern_valid_keys(board)]) == set(pattern_valid_keys(board))
