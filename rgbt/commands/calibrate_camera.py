"""``rgbt calibrate-camera``: calibrate one camera from a folder of board images."""

from __future__ import annotations

import argparse
from pathlib import Path

from rgbt.board import load_board
from rgbt.detect import detect_files
from rgbt.intrinsics import MODELS, IntrinsicsError, format_report, save_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid
from rgbt.utils import IMAGE_SUFFIXES
from rgbt.utils import list_images as _list_image_files


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-camera",
        help="calibrate one camera (intrinsics and distortion) from a folder of board images",
        description="Detect the board in every image of --images, calibrate the camera, print per-view "
        "errors and warnings, and write the camera's part of the calibration schema (image_size, model, "
        "camera_matrix, dist_coeffs, rms_px, views_used, ...) as JSON. Unreadable images and images "
        "without enough tags are skipped and reported.",
    )
    p.add_argument("--board", required=True, type=Path, help="board YAML (rgbt or Kalibr aprilgrid.yaml)")
    p.add_argument("--images", required=True, type=Path, help="folder of board images from one camera")
    p.add_argument("--out", required=True, type=Path, help="output JSON file (one camera)")
    p.add_argument("--model", choices=MODELS, default="pinhole-radtan",
                   help="camera model (default pinhole-radtan: k1 k2 p1 p2 k3)")
    p.add_argument("--camera", choices=("auto", "rgb", "thermal"), default="auto",
                   help="which kind of camera took the images; steers detection (default auto)")
    p.add_argument("--min-views", type=int, default=4, help="fewest usable views to calibrate (default 4)")
    p.add_argument("--include-centres", action="store_true",
                   help="also use tag centres as points (off by default: they follow from the corners)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder`` (``rgbt.utils.list_images``), sorted by name; a clear error when there
    are none."""
    paths = _list_image_files(folder, missing=lambda p: IntrinsicsError(f"{p}: not a folder of images"))
    if not paths:
        raise IntrinsicsError(f"{folder}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")
    return paths


def run(args: argparse.Namespace) -> int:
    board = load_board(args.board)
    paths = list_images(args.images)
    detections, unreadable = detect_files(paths, board, camera=args.camera, progress=not args.no_progress)
    name = f"{args.images}" if args.camera == "auto" else f"{args.camera} camera ({args.images})"
    # circle grids: unbiased circle centres; any other board: calibrate_camera itself
    result = calibrate_circle_grid(detections, board, model=args.model, name=name, failures=unreadable,
                                   include_centres=args.include_centres, min_views=args.min_views)
    print(format_report(result))
    save_camera(result.camera, args.out)
    print(f"wrote {args.out}")
    return 0
