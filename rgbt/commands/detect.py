"""``rgbt detect``: find a board's tags in images and say per image what was found, or why not."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rgbt.board import load_board
from rgbt.detect import detect_files, image_paths
from rgbt.errors import ImageReadError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect board tags in images; per image: how many, and why not when none",
        description="Detect a board's tags (or chessboard corners / circles) in RGB and thermal images and "
        "print, per image, how many were found and, when few or none, why. Folders are expanded to the "
        "images inside them. Unreadable images (corrupt, truncated, over the pixel budget) are skipped and "
        "each is named with its reason. Exit codes: 0 every image read; 3 some images were skipped; 2 none "
        "could be read, or a bad board file.",
    )
    p.add_argument("--board", required=True, type=Path, help="board YAML (rgbt, Kalibr aprilgrid.yaml, Basalt JSON)")
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="image files or folders of images")
    p.add_argument("--json", action="store_true",
                   help='print a JSON list of {"path", "ids", "corners", ...} (one entry per readable image)')
    p.add_argument("--camera", choices=("auto", "rgb", "thermal"), default="auto",
                   help="preprocessing: thermal stretches counts and tries both polarities (default: auto)")
    p.add_argument("--backend", choices=("opencv", "pupil"), default="opencv",
                   help="tag decoder: OpenCV ArucoDetector (default) or pupil-apriltags (optional extra)")
    p.add_argument("--refine", choices=("auto", "edges", "template", "subpix", "apriltag", "none"), default="auto",
                   help="sub-pixel corner refinement at full resolution (default: auto)")
    p.add_argument("--debug-dir", type=Path, default=None,
                   help="write each preprocessed image as the decoder saw it, with detections drawn")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    board = load_board(args.board)
    files = image_paths(args.paths)
    if not files:
        raise ImageReadError(f"{', '.join(map(str, args.paths))}: no image files found")
    # without the optional pupil-apriltags, backend='pupil' raises MissingDependencyError (an RgbtError: one line)
    dets, bad = detect_files(files, board, camera=args.camera, backend=args.backend, refine=args.refine,
                             debug_dir=args.debug_dir, progress=not args.no_progress)
    for _, msg in bad:
        print(f"rgbt detect: skipped unreadable image: {msg}", file=sys.stderr)
    if not dets:
        print(f"rgbt detect: error: none of the {len(files)} image(s) could be read", file=sys.stderr)
        return 2
    if args.json:
        out = []
        for d in dets:
            j = d.to_json()
            out.append({k: j[k] for k in ("path", "ids", "corners", "centres", "image_size", "camera", "reason")})
        print(json.dumps(out))
    else:
        what = "points" if board.type != "apriltag_grid" else "tags"
        for d in dets:
            print(d.summary(full_path=True))
        with_tags = sum(1 for d in dets if len(d))
        line = f"{len(dets)} image(s) read: {with_tags} with {what}, {len(dets) - with_tags} without"
        if bad:
            line += f"; {len(bad)} unreadable (skipped)"
        print(line)
        if args.debug_dir is not None and dets:
            print(f"debug images written to {args.debug_dir}")
    return 3 if bad else 0
