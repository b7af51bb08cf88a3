"""Board symmetries: how many relabelings map a board's points onto themselves."""

from __future__ import annotations

from helpers import ACIRCLES, CHESS, CODED

from rgbt.board import Board, pattern_symmetries


def test_symmetries():
    assert len(pattern_symmetries(CHESS)) == 2  # identity and 180 degrees
    assert len(pattern_symmetries(Board(rows=5, cols=5, type="chessboard", square_size_m=0.02))) == 4
    assert len(pattern_symmetries(ACIRCLES)) == 1  # odd rows: no rotation maps it onto itself
    assert len(pattern_symmetries(Board(rows=6, cols=4, type="circles", spacing_m=0.02, symmetric=False))) == 2
    assert len(pattern_symmetries(CODED)) == 2
    perm = pattern_symmetries(CHESS)[1]
    assert perm[0] == 53 and perm[53] == 0
