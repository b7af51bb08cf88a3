"""``rgbt calibrate``: board photos from both cameras -> ``calibration.json`` (the one-off prep step)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rgbt.commands.calibrate_camera import EXIT_SKIPPED, refuse
from rgbt.intrinsics import MODELS
from rgbt.pipeline import PrepOptions, PrepResult, prepare_calibration
from rgbt.report import write_report
from rgbt.sidecar import prep_evidence, save_calibration_split

DESCRIPTION = """\
Calibrate an RGB + thermal rig from pairs of board photos taken at the same moment.

Steps: pair the images (same stem, DJI naming DJI_<time>_<index>_T/_W/_V/_Z, or --manifest), detect the
board's tags in every image, calibrate each camera (or load it with --rgb-camera/--thermal-camera),
undistort and match the two cameras' points per pair, solve the rig pose R, t (X_thermal = R X_rgb + t)
with outlier pairs rejected, fit the paper's homography (homography_paper) and write the default
homography for a plane at --distance-m. A share of the pairs (--holdout) never enters any fit; the
registration errors printed at the end are measured on those.

Each camera's calibration and the rig get a quality verdict (good / poor / failed) from evidence: the
cameras' RMS, focal-length sigma, pose spread, coverage and cross-validation over views, the rig's
held-out board-plane registration error and its inlier pairs. The most likely cause is named in plain
words. A poor verdict is printed as a warning; a failed one writes nothing unless --force.
"""

EPILOG = """\
examples:
  rgbt calibrate --board board.yaml --rgb flight/rgb --thermal flight/thermal --out calibration.json --distance-m 30
  rgbt calibrate --board board.yaml --rgb dji_folder --out calibration.json      # DJI _W/_T in one folder
  rgbt calibrate --board board.yaml --manifest pairs.csv --out calibration.json --sweep
then: rgbt report calibration.json --out report/

exit codes:
  0  calibration written (a poor verdict is printed as warnings; with --force also a failed one)
  2  bad input or settings: one line naming the file or option; nothing written
  3  calibration written, but some images could not be read (each named with its reason)
  4  the calibration failed its quality check: the cause is printed, nothing is written (no report either)
     and an existing --out file is left as it was; --force writes it anyway, marked
     "quality": {"status": "failed", ...}
"""


def positive_or_inf(text: str) -> float | None:
    """``--distance-m``: a positive number of metres, or inf/infinity/none (None: the plane at infinity)."""
    if text.lower() in ("inf", "infinity", "none"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a distance in metres or 'inf', got {text!r}") from None
    if not v > 0 or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"distance must be a positive number of metres, got {text!r}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"holdout must be in [0, 1), got {text!r}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="board photo pairs -> calibration.json (cameras, rig pose, homographies)",
                       description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Every option of ``rgbt calibrate`` (also used by ``scripts/prepare_calibration.py``)."""
    io = p.add_argument_group("inputs and output")
    io.add_argument("--board", required=True, type=Path, help="board YAML of the calibration board (rgbt or Kalibr)")
    io.add_argument("--rgb", type=Path, help="folder of RGB board images (with DJI naming, may hold both cameras)")
    io.add_argument("--thermal", type=Path,
                    help="folder of thermal board images (default: the --rgb folder, for DJI-style names)")
    io.add_argument("--manifest", type=Path,
                    help="CSV with columns rgb,thermal[,name] listing the pairs explicitly; relative paths are "
                         "looked up in --rgb/--thermal, then next to the CSV")
    io.add_argument("--out", required=True, type=Path,
                    help="calibration file to write (JSON, written atomically); the per-point errors and what the "
                         "report's pictures need go into OUT.errors.json beside it (NAME.errors.json for NAME.json), "
                         "which loading the calibration never needs")
    io.add_argument("--report", type=Path, metavar="DIR", help="also write the report (plots) into DIR")
    cams = p.add_argument_group("cameras")
    cams.add_argument("--model-rgb", choices=MODELS, default="pinhole-radtan",
                      help="RGB lens model (default pinhole-radtan: k1 k2 p1 p2 k3)")
    cams.add_argument("--model-thermal", choices=MODELS, default="pinhole-radtan",
                      help="thermal lens model (default pinhole-radtan)")
    cams.add_argument("--rgb-camera", type=Path, metavar="JSON",
                      help="use this RGB calibration instead of calibrating (from 'rgbt calibrate-camera' or the "
                           "rgb part of a calibration file)")
    cams.add_argument("--thermal-camera", type=Path, metavar="JSON",
                      help="use this thermal calibration instead of calibrating (as --rgb-camera)")
    rig = p.add_argument_group("rig and homographies")
    rig.add_argument("--distance-m", type=positive_or_inf, default=None, metavar="D",
                     help="working distance of the default homography: a plane D metres in front of the rig "
                          "(default: infinity). The calibration keeps R, t, so any distance can be built later")
    rig.add_argument("--extrinsics", choices=("auto", "stereo", "joint"), default="auto",
                     help="rig pose solver: stereo = cv2.stereoCalibrate with intrinsics fixed, joint = joint "
                          "refinement of R, t and every board pose; auto (default) keeps the one that predicts "
                          "the held-out pairs better")
    rig.add_argument("--outlier-px", type=float, default=1.0,
                     help="a pair whose thermal points the rig pose predicts worse than max(this, 3 x median) "
                          "thermal px is rejected as an outlier (default 1.0)")
    rig.add_argument("--no-centres", action="store_true",
                     help="use only tag corners as points (default: corners and centres, as the paper)")
    ev = p.add_argument_group("evaluation")
    ev.add_argument("--holdout", type=_fraction, default=0.25, metavar="FRAC",
                    help="fraction of the pairs kept out of every fit and used to measure the errors "
                         "(default 0.25; 0 = evaluate on the fitted pairs)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the held-out split (default 0)")
    ev.add_argument("--check-rgb", type=Path, metavar="DIR",
                    help="optional far scenes (e.g. tags on a facade) to measure every homography on: RGB folder")
    ev.add_argument("--check-thermal", type=Path, metavar="DIR", help="thermal folder of the check scenes")
    ev.add_argument("--check-board", type=Path, metavar="YAML",
                    help="board YAML of the check scenes' tags (default: --board)")
    ev.add_argument("--sweep", action="store_true",
                    help="also run the paper's RGB resize sweep (90%% to 10%% in 5%% steps): points found and "
                         "error of the paper's method per scale (slow: 17 detections per RGB image)")
    det = p.add_argument_group("detection and behaviour")
    det.add_argument("--backend", choices=("opencv", "pupil"), default="opencv",
                     help="AprilTag decoder (default opencv; pupil needs pupil-apriltags)")
    det.add_argument("--strict", action="store_true",
                     help="stop with an error when any image has no partner (default: list them and go on; "
                          "unpaired images still help calibrate their own camera)")
    det.add_argument("--force", action="store_true",
                     help="write the calibration even when it fails its quality check (marked quality: failed)")
    det.add_argument("--no-progress", action="store_true", help="no progress bars")
    det.add_argument("--verbose", action="store_true",
                     help="print each camera's per-view table (points, RMS, status of every view), rejected corners "
                          "and sigmas (default: one summary line per camera)")


def options_from_args(args: argparse.Namespace) -> PrepOptions:
    """The pipeline's options from the parsed command line."""
    return PrepOptions(
        board=args.board, rgb=args.rgb, thermal=args.thermal, manifest=args.manifest, model_rgb=args.model_rgb,
        model_thermal=args.model_thermal, rgb_camera=args.rgb_camera, thermal_camera=args.thermal_camera,
        distance_m=args.distance_m, extrinsics=args.extrinsics, outlier_px=args.outlier_px,
        include_centres=not args.no_centres, holdout=args.holdout, seed=args.seed, check_rgb=args.check_rgb,
        check_thermal=args.check_thermal, check_board=args.check_board, sweep=args.sweep, backend=args.backend,
        strict=args.strict, progress=not args.no_progress, verbose=args.verbose)


def print_warning(msg: str) -> None:
    """A run-time warning of the pipeline (unpaired or unreadable images), on stderr."""
    print(f"warning: {msg}", file=sys.stderr)


def write_outputs(result: PrepResult, out: Path, report: Path | None = None, force: bool = False) -> int:
    """Write the calibration file and its sidecar (and the report), printing the summary, the sweep and the warnings.

    ``out`` gets the calibration with compact ``errors``; ``NAME.errors.json`` beside it the per-point errors and
    the report's evidence (``rgbt.sidecar.save_calibration_split``).

    Returns the exit code: 0; 3 (``EXIT_SKIPPED``) when it was written but unreadable images were skipped; or 4
    (``EXIT_QUALITY_FAILED``: nothing written) when the calibration failed its quality check and ``force`` is
    False; with ``force`` it is written, marked ``quality: failed``.
    """
    print()
    print(result.summary)
    if result.sweep is not None:
        print(result.sweep_table)
    verdict = result.verdict
    if verdict is not None and verdict.failed:
        if not force:
            return refuse("calibrate", verdict.reasons, out)
        result.calibration.extra["quality"]["forced"] = True
    _, side = save_calibration_split(result.calibration, out, evidence=prep_evidence(result))
    for w in result.warnings:
        print(f"warning: {w}")
    if verdict is not None and verdict.failed:
        print("warning: the calibration failed its quality check; written anyway (--force), marked quality: failed")
    print(f"wrote {out}")
    print(f"wrote {side} (per-point errors and the report's evidence)")
    if report is not None:
        for p in write_report(out, report):
            print(f"wrote {p}")
    if result.unreadable:
        print(f"{len(result.unreadable)} unreadable image(s) were skipped (named above)", file=sys.stderr)
        return EXIT_SKIPPED
    return 0


def run(args: argparse.Namespace) -> int:
    result = prepare_calibration(options_from_args(args), log=print, warn=print_warning)
    return write_outputs(result, args.out, args.report, force=args.force)
