"""``rgbt calibrate-camera``: calibrate one camera from a folder of board images."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rgbt.board import load_board
from rgbt.detect import detect_files
from rgbt.intrinsics import MODELS, IntrinsicsError, format_brief, format_report, save_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid
from rgbt.utils import IMAGE_SUFFIXES
from rgbt.utils import list_images as _list_image_files

# Exit code of a calibration that failed its quality check (nothing written); 2 is a bad input (rgbt.cli),
# 3 an export that skipped files (rgbt export).
EXIT_QUALITY_FAILED = 4
# Exit code of a calibration written although some images could not be read (each named on stderr).
EXIT_SKIPPED = 3

DESCRIPTION = """\
Detect the board in every image of --images, calibrate the camera, print a summary line (with --verbose the
per-view errors, rejected corners, sigmas and the quality evidence), warnings and the quality verdict, and
write the camera's part of the calibration schema (image_size, model, camera_matrix, dist_coeffs, rms_px,
views_used, quality, ...) as JSON. Unreadable images and images without enough tags
are skipped and reported.

The verdict (good / poor / failed) comes from evidence: the RMS, the focal length's sigma, the focal length
and principal point against the image, how different the board poses are, coverage, and how well views held
out of the fit are predicted (cross-validation); it names the most likely cause in plain words (e.g. a board
file whose grid does not match the detections). A poor verdict is printed as a warning; a failed one writes
nothing unless --force.
"""

EPILOG = """\
exit codes:
  0  calibration written (a poor verdict is printed as warnings; with --force also a failed one)
  2  bad input or settings: one line naming the file or option; nothing written
  3  calibration written, but some images could not be read (each named with its reason)
  4  the calibration failed its quality check: the cause is printed, nothing is written and an existing
     --out file is left as it was; --force writes it anyway, marked "quality": {"status": "failed", ...}
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-camera",
        help="calibrate one camera (intrinsics and distortion) from a folder of board images",
        description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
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
    p.add_argument("--force", action="store_true",
                   help="write the calibration even when it fails its quality check (marked quality: failed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", action="store_true",
                   help="print the per-view table (points, RMS, status of every view), rejected corners, sigmas and "
                        "the quality evidence (default: one summary line)")
    p.set_defaults(func=run)


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder`` (``rgbt.utils.list_images``), sorted by name; a clear error when there
    are none."""
    paths = _list_image_files(folder, missing=lambda p: IntrinsicsError(f"{p}: not a folder of images"))
    if not paths:
        raise IntrinsicsError(f"{folder}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")
    return paths


def refuse(command: str, reasons: list[str], out: Path) -> int:
    """Print why a calibration failed its quality check and that nothing was written; the exit code (4)."""
    print(f"rgbt {command}: the calibration failed its quality check; {out} was not written"
          + (" (an existing file is left as it was)" if out.exists() else ""), file=sys.stderr)
    for r in reasons:
        print(f"  - {r}", file=sys.stderr)
    print("  (--force writes it anyway, marked quality: failed)", file=sys.stderr)
    return EXIT_QUALITY_FAILED


def run(args: argparse.Namespace) -> int:
    board = load_board(args.board)
    paths = list_images(args.images)
    detections, unreadable = detect_files(paths, board, camera=args.camera, progress=not args.no_progress)
    name = f"{args.images}" if args.camera == "auto" else f"{args.camera} camera ({args.images})"
    # circle grids: unbiased circle centres; any other board: calibrate_camera itself
    result = calibrate_circle_grid(detections, board, model=args.model, name=name, failures=unreadable,
                                   include_centres=args.include_centres, min_views=args.min_views)
    print(format_report(result) if args.verbose else format_brief(result))
    verdict = result.verdict
    if verdict is not None and verdict.failed:
        if not args.force:
            return refuse("calibrate-camera", verdict.reasons, args.out)
        result.camera.extra["quality"]["forced"] = True
        print("warning: the calibration failed its quality check; written anyway (--force), marked quality: failed")
    elif verdict is not None and verdict.status == "poor":
        print(f"warning: the calibration's quality is poor: {verdict.reasons[0]}")
    save_camera(result.camera, args.out)
    print(f"wrote {args.out}")
    for _, msg in unreadable:  # the message names the file
        print(f"rgbt calibrate-camera: skipped unreadable image: {msg}", file=sys.stderr)
    return EXIT_SKIPPED if unreadable else 0
