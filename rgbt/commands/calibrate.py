"""``rgbt calibrate``: board photos from both cameras -> ``calibration.json`` (the one-off prep step)."""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DESCRIPTION = """\
Calibrate an RGB + thermal rig from pairs of board photos taken at the same moment.

Steps: pair the images (same stem, DJI naming DJI_<time>_<index>_T/_W/_V/_Z, or --manifest), detect the
board's tags in every image, calibrate each camera (or load it with --rgb-camera/--thermal-camera),
undistort and match the two cameras' points per pair, solve the rig pose R, t (X_thermal = R X_rgb + t)
with outlier pairs rejected, fit the paper's homography (homography_paper) and write the default
homography for a plane at --distance-m. A share of the pairs (--holdout) never enters any fit; the
registration errors printed at the end are measured on those.
"""

EPILOG = """\
examples:
  rgbt calibrate --board board.yaml --rgb flight/rgb --thermal flight/thermal --out calibration.json --distance-m 30
  rgbt calibrate --board board.yaml --rgb dji_folder --out calibration.json      # DJI _W/_T in one folder
  rgbt calibrate --board board.yaml --manifest pairs.csv --out calibration.json --sweep
then: rgbt report calibration.json --out report/
"""


def _positive_or_inf(text: str) -> float | None:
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
    from rgbt.intrinsics import MODELS

    p = sub.add_parser("calibrate", help="board photo pairs -> calibration.json (cameras, rig pose, homographies)",
                       description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    io = p.add_argument_group("inputs and output")
    io.add_argument("--board", required=True, type=Path, help="board YAML of the calibration board (rgbt or Kalibr)")
    io.add_argument("--rgb", type=Path, help="folder of RGB board images (with DJI naming, may hold both cameras)")
    io.add_argument("--thermal", type=Path,
                    help="folder of thermal board images (default: the --rgb folder, for DJI-style names)")
    io.add_argument("--manifest", type=Path,
                    help="CSV with columns rgb,thermal[,name] listing the pairs explicitly; relative paths are "
                         "looked up in --rgb/--thermal, then next to the CSV")
    io.add_argument("--out", required=True, type=Path, help="calibration file to write (JSON, written atomically)")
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
    rig.add_argument("--distance-m", type=_positive_or_inf, default=None, metavar="D",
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
    det.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


# ------------------------------------------------------------------------------------------------ steps
def _detect(paths: Sequence[Path], board: Any, camera: str, args: argparse.Namespace) -> dict[Path, Any]:
    """Path -> Detections, or the read error's message (str) for an unreadable image."""
    from rgbt.detect import detect_files

    dets, failures = detect_files(list(paths), board, camera=camera, backend=args.backend,
                                  progress=not args.no_progress)
    by_path = {str(d.path): d for d in dets}
    bad = dict(failures)
    return {p: by_path.get(str(p), bad.get(str(p), f"{p}: not detected")) for p in paths}


def _ok(d: Any) -> bool:
    return d is not None and not isinstance(d, (str, BaseException))


def _check_sizes(dets: dict[Path, Any], label: str) -> tuple[int, int] | None:
    """All readable images of one camera must have one size; otherwise name the odd ones."""
    by_size: dict[tuple[int, int], list[Path]] = {}
    for p, d in dets.items():
        if _ok(d):
            by_size.setdefault(tuple(int(v) for v in d.image_size), []).append(p)
    if len(by_size) > 1:
        groups = sorted(by_size.items(), key=lambda kv: -len(kv[1]))
        parts = [f"{w}x{h}: {len(ps)} file(s), e.g. {', '.join(str(q) for q in ps[:3])}" for (w, h), ps in groups]
        raise ValueError(f"the {label} images do not all have the same size (one camera, one size):\n  "
                         + "\n  ".join(parts))
    return next(iter(by_size)) if by_size else None


def _camera(dets: dict[Path, Any], board: Any, model: str, given: Any, given_path: Path | None, label: str,
            size: tuple[int, int] | None, include_centres: bool) -> tuple[Any, Any]:
    from rgbt.intrinsics import calibrate_camera

    if given is not None:
        if size is not None and tuple(given.image_size) != tuple(size):
            raise ValueError(f"{given_path}: this {label} calibration is for {given.image_size[0]}x"
                             f"{given.image_size[1]} images, but the {label} images are {size[0]}x{size[1]}")
        return given, None
    res = calibrate_camera([d for d in dets.values() if _ok(d)], board, model=model, name=f"{label} camera",
                           include_centres=include_centres)
    return res.camera, res


def _rejected_keys(res: Any) -> dict[str, set[int]]:
    """Image path -> keys the camera's calibration rejected as outlier corners (none for a given camera)."""
    out: dict[str, set[int]] = {}
    for rc in getattr(res, "rejected_corners", None) or []:
        if rc.path:
            out.setdefault(str(rc.path), set()).add(int(rc.key))
    return out


def _keypoints(det: Any, path: Path, rejected: dict[str, set[int]], include_centres: bool) -> tuple[Any, Any]:
    import numpy as np

    k, uv = det.keypoints(include_centres=include_centres)
    drop = rejected.get(str(path))
    if drop:
        keep = ~np.isin(k, np.fromiter(drop, dtype=np.int64))
        k, uv = k[keep], uv[keep]
    return k, uv


def _inputs_hash(files: Sequence[Path]) -> str:
    h = hashlib.sha256()
    for f in sorted({Path(f).resolve() for f in files}):
        h.update(str(f.name).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def _versions() -> dict[str, str]:
    import cv2
    import numpy as np

    from rgbt import __version__

    v = {"rgbt": __version__, "opencv": cv2.__version__, "numpy": np.__version__,
         "python": sys.version.split()[0]}
    return v


def _describe_no_common(pairs: Sequence[Any], dets_r: dict[Path, Any], dets_t: dict[Path, Any],
                        include_centres: bool) -> str:
    lines = []
    for pr in pairs[:12]:
        dr, dt = dets_r.get(pr.rgb), dets_t.get(pr.thermal)
        nr = len(dr) if _ok(dr) else 0
        nt = len(dt) if _ok(dt) else 0
        why = []
        if _ok(dr) and getattr(dr, "reason", ""):
            why.append(f"RGB: {dr.reason}")
        if _ok(dt) and getattr(dt, "reason", ""):
            why.append(f"thermal: {dt.reason}")
        lines.append(f"  {pr.rgb.name} ({nr} tags) + {pr.thermal.name} ({nt} tags)" + (f": {'; '.join(why)}"
                                                                                        if why else ""))
    if len(pairs) > 12:
        lines.append(f"  ... and {len(pairs) - 12} more pairs")
    return "\n".join(lines)


def _check_pairs(args: argparse.Namespace, board: Any, rgb: Any, thermal: Any) -> list[Any]:
    from rgbt.board import load_board
    from rgbt.rig import pair_images, pair_points

    if args.check_rgb is None:
        return []
    cboard = load_board(args.check_board) if args.check_board else board
    res = pair_images(args.check_rgb, args.check_thermal)
    if not res.pairs:
        raise ValueError(f"{args.check_rgb}: no check scene pairs found\n{res.describe_unpaired()}")
    dr = _detect([p.rgb for p in res.pairs], cboard, "rgb", args)
    dt = _detect([p.thermal for p in res.pairs], cboard, "thermal", args)
    out = []
    for pr in res.pairs:
        if _ok(dr[pr.rgb]) and _ok(dt[pr.thermal]):
            pp = pair_points(dr[pr.rgb], dt[pr.thermal], rgb, thermal, name=pr.name,
                             include_centres=not args.no_centres)
            if len(pp):
                out.append(pp)
    if not out:
        raise ValueError(f"no check scene has tags seen by both cameras (checked {len(res.pairs)} pairs in "
                         f"{args.check_rgb} and {args.check_thermal or args.check_rgb})")
    return out


def run(args: argparse.Namespace) -> int:
    from rgbt.board import load_board
    from rgbt.calibration import save_calibration
    from rgbt.report import report_warnings
    from rgbt.rig import calibrate_rig, format_summary, format_sweep, match_keypoints, pair_images, resize_sweep

    if args.rgb is None and args.manifest is None:
        raise ValueError("give the images with --rgb DIR [--thermal DIR] or with --manifest CSV")
    from rgbt.intrinsics import load_camera

    board = load_board(args.board)
    # Given cameras are read first, so a bad file stops the run before the slow detection.
    given_rgb = load_camera(args.rgb_camera, "rgb") if args.rgb_camera else None
    given_th = load_camera(args.thermal_camera, "thermal") if args.thermal_camera else None
    pairing = pair_images(args.rgb, args.thermal, args.manifest)
    print(f"pairing ({pairing.method}): {len(pairing.pairs)} pairs")
    if pairing.unpaired:
        msg = pairing.describe_unpaired()
        if args.strict:
            raise ValueError(f"--strict: some images have no partner\n{msg}")
        print(f"warning: {msg}\n  (unpaired images still calibrate their own camera)", file=sys.stderr)
    if not pairing.pairs:
        where = f"{args.manifest}" if args.manifest else f"{args.rgb} and {args.thermal or args.rgb}"
        raise ValueError(f"no RGB/thermal image pairs found in {where}")
    include_centres = not args.no_centres

    # Detection: every image of each camera (unpaired ones help that camera's intrinsics).
    rgb_files = sorted({*[p.rgb for p in pairing.pairs], *pairing.unpaired_rgb})
    th_files = sorted({*[p.thermal for p in pairing.pairs], *pairing.unpaired_thermal})
    dets_r = _detect(rgb_files, board, "rgb", args)
    dets_t = _detect(th_files, board, "thermal", args)
    unreadable = [(p, d) for p, d in [*dets_r.items(), *dets_t.items()] if not _ok(d)]
    for _, e in unreadable:
        print(f"warning: skipped unreadable image: {e}", file=sys.stderr)
    size_r = _check_sizes(dets_r, "RGB")
    size_t = _check_sizes(dets_t, "thermal")

    # Cameras.
    rgb, res_r = _camera(dets_r, board, args.model_rgb, given_rgb, args.rgb_camera, "RGB", size_r, include_centres)
    thermal, res_t = _camera(dets_t, board, args.model_thermal, given_th, args.thermal_camera, "thermal", size_t,
                             include_centres)
    for res in (res_r, res_t):
        if res is not None:
            print(res.summary())

    # Correspondences (S_RGB ∩ S_Th per pair), without the corners each camera's calibration rejected.
    rej_r, rej_t = _rejected_keys(res_r), _rejected_keys(res_t)
    pts = []
    for pr in pairing.pairs:
        dr, dt = dets_r[pr.rgb], dets_t[pr.thermal]
        if not (_ok(dr) and _ok(dt)):
            continue
        pp = match_keypoints(*_keypoints(dr, pr.rgb, rej_r, include_centres),
                             *_keypoints(dt, pr.thermal, rej_t, include_centres), rgb, thermal, name=pr.name,
                             rgb_path=str(pr.rgb.resolve()), thermal_path=str(pr.thermal.resolve()))
        if len(pp) >= 4:
            pts.append(pp)
    if not pts:
        raise ValueError("no image pair has tags seen by both cameras, so the two cameras cannot be related. "
                         f"Pairs checked:\n{_describe_no_common(pairing.pairs, dets_r, dets_t, include_centres)}")
    print(f"{len(pts)} of {len(pairing.pairs)} pairs share tags between the cameras")

    def views(dets: dict[Path, Any], rejected: dict[str, set[int]]) -> list[tuple[str, Any, Any]]:
        return [(p.stem, *_keypoints(d, p, rejected, include_centres)) for p, d in dets.items() if _ok(d) and len(d)]

    checks = _check_pairs(args, board, rgb, thermal)
    result = calibrate_rig(pts, rgb, thermal, board, distance_m=args.distance_m, holdout=args.holdout,
                           seed=args.seed, method=args.extrinsics, outlier_px=args.outlier_px,
                           rgb_views=views(dets_r, rej_r), thermal_views=views(dets_t, rej_t), checks=checks,
                           progress=not args.no_progress)
    calib = result.calibration
    if args.sweep:
        thermal_points = {pp.name: pp.thermal_all for pp in pts if pp.thermal_all is not None}
        by_name = {pr.name: pr for pr in pairing.pairs}

        def detect_rgb(img: Any) -> tuple[Any, Any]:
            from rgbt.detect import detect

            # No further reduction of its own: the decoder works on the resized image, as in the paper's
            # experiment (tiny images are still enlarged for decoding, the detector's rule).
            det = detect(img, board, camera="rgb", backend=args.backend, max_detect_px=max(img.shape[:2]))
            return det.keypoints(include_centres=include_centres)

        rows = resize_sweep([by_name[pp.name] for pp in pts], rgb, thermal, thermal_points, detect_rgb,
                            heldout=result.heldout_pairs, progress=not args.no_progress)
        calib.errors["sweep"] = rows
    calib.versions = _versions()
    calib.inputs_hash = _inputs_hash([args.board, *rgb_files, *th_files, *([args.manifest] if args.manifest else [])])
    calib.extra["inputs"] = {"board": str(args.board), "rgb": str(args.rgb) if args.rgb else None,
                             "thermal": str(args.thermal or args.rgb) if args.rgb else None,
                             "manifest": str(args.manifest) if args.manifest else None,
                             "pairs": len(pairing.pairs), "unpaired": [str(p) for p in pairing.unpaired]}
    save_calibration(calib, args.out)
    print()
    print(format_summary(calib))
    if args.sweep:
        print(format_sweep(calib.errors["sweep"]))
    warnings = report_warnings(calib)
    for w in warnings:
        print(f"warning: {w}")
    print(f"wrote {args.out}")
    if args.report is not None:
        from rgbt.commands.report import write_report_or_explain

        for p in write_report_or_explain(args.out, args.report):
            print(f"wrote {p}")
    return 0
