"""``rgbt report``: plots and plain-words warnings for a calibration file; the score plot of an export folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from rgbt.calibration import load_calibration
from rgbt.errors import PlotDependencyError, UserError
from rgbt.export.manifest import read_export_manifest
from rgbt.export.scores import SCORE_PLOT, plot_scores, score_summary
from rgbt.report import report_warnings, write_report
from rgbt.report_html import write_html_report


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rgbt report`` to the command's subparsers."""
    p = sub.add_parser(
        "report",
        help="write PNG plots and warnings that show whether a calibration is good",
        description="Write the calibration report into --out: errors_scatter.png (registration error x vs y "
        "per homography), errors_by_distance.png (per pair error vs board distance), per_view_rms.png (each "
        "camera's reprojection RMS per view), coverage.png (where the board was seen in each image), "
        "overlay.png (the sample pair's RGB warped onto the thermal image, checkerboard and edge blend) and "
        "report.txt (summary table and plain-words warnings). Given an export folder instead (one written by "
        "`rgbt export --score` or --min-score), write scores.png: the distribution of its samples' registration "
        "scores, the --min-score line, the left-out samples in red. Needs matplotlib (pip install 'rgbt[plots]').",
    )
    p.add_argument("calibration", type=Path,
                   help="calibration file written by 'rgbt calibrate', or an export folder (its manifest.json)")
    p.add_argument("--out", required=True, type=Path, help="folder for the report (created if missing)")
    p.add_argument("--rgb-image", type=Path, help="RGB image for the overlay (default: the sample pair in the file)")
    p.add_argument("--thermal-image", type=Path, help="thermal image for the overlay (with --rgb-image)")
    p.add_argument("--html", action="store_true",
                   help="also write report.html: one self-contained page (tables, warnings, the plots, and an "
                        "interactive swipe/blend overlay with zoom per held-out pair and check scene)")
    p.set_defaults(func=run)


def write_report_or_explain(calibration: Path, out: Path, rgb_image: Path | None = None,
                            thermal_image: Path | None = None) -> list[Path]:
    """``rgbt.report.write_report`` with a missing matplotlib turned into a one-line user error."""
    try:
        return write_report(calibration, out, rgb_image=rgb_image, thermal_image=thermal_image)
    except PlotDependencyError as e:
        raise UserError(str(e)) from None


def run(args: argparse.Namespace) -> int:
    """``rgbt report``: write the report, print its warnings and the files written."""
    if args.calibration.is_dir():
        return _export_report(args.calibration, args.out)
    if (args.rgb_image is None) != (args.thermal_image is None):
        raise UserError("give both --rgb-image and --thermal-image, or neither")
    calib = load_calibration(args.calibration)
    written = write_report_or_explain(args.calibration, args.out, args.rgb_image, args.thermal_image)
    if args.html:
        written.append(write_html_report(args.calibration, args.out / "report.html", plots=written))
    for w in report_warnings(calib):
        print(f"warning: {w}")
    for p in written:
        print(f"wrote {p}")
    return 0


def _export_report(folder: Path, out: Path) -> int:
    """``rgbt report EXPORT_FOLDER --out DIR``: ``DIR/scores.png`` from the export's manifest."""
    manifest = read_export_manifest(folder)
    summary = score_summary(manifest)
    if summary is None:
        raise UserError(f"{folder}: this export has no registration scores; export with --score or --min-score")
    out.mkdir(parents=True, exist_ok=True)
    try:
        plot_scores(manifest, out / SCORE_PLOT)
    except PlotDependencyError as e:
        raise UserError(str(e)) from None
    floor = summary["min_score"]
    print(f"{folder}: {summary['scored']} scored sample(s), median "
          + (f"{summary['median']:.2f}" if summary["median"] is not None else "n/a")
          + (f"; {summary['left_out']} below {floor:.2f} left out" if floor is not None else ""))
    print(f"wrote {out / SCORE_PLOT}")
    return 0
