"""``rgbt board``: write a print/cut file of a board at true scale."""

from __future__ import annotations

import argparse
from pathlib import Path

from rgbt.board import load_board


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "board",
        help="write a board's SVG (mm, for a vinyl cutter) and PNG (at --dpi) at true scale",
        description="Write a board's print/cut files at true scale: SVG in millimetres for a vinyl cutter "
        "(black = vinyl) and a PNG at the stated DPI.",
    )
    p.add_argument("--board", required=True, type=Path, help="board YAML (rgbt or Kalibr aprilgrid.yaml)")
    p.add_argument("--out", required=True, type=Path, help="output stem: writes OUT.svg and OUT.png")
    p.add_argument("--dpi", type=float, default=300.0, help="PNG resolution in dots per inch (default 300)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    board = load_board(args.board)
    out = args.out.with_suffix("") if args.out.suffix in (".svg", ".png") else args.out
    svg, png = board.write_print_files(out, dpi=args.dpi)
    w, h = board.size_m
    what = {"apriltag_grid": f"{board.family} tags", "chessboard": "inner corners", "circles": "circles",
            "charuco": "squares (ChArUco)"}[board.type]
    print(f"{board.name}: {board.rows}x{board.cols} {what}, pattern {w * 1000:.1f} x {h * 1000:.1f} mm")
    print(f"wrote {svg} (mm, true scale) and {png} ({args.dpi:g} dpi)")
    return 0
