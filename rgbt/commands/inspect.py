"""``rgbt inspect``: what rgbt reads from image files (camera, size, drone metadata, the plane it would use), and
a summary of a calibration file. Dispatches on the file type: ``.json`` files are calibrations, others images."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from rgbt.calibration import load_calibration
from rgbt.errors import UserError
from rgbt.rig.summary import format_summary
from rgbt.sample_geometry import inspect_files
from rgbt.utils import jsonable


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rgbt inspect`` to the command's subparsers."""
    p = sub.add_parser(
        "inspect",
        help="show an image's camera, size, drone metadata and plane, or summarise a calibration file",
        description="For each image (or each RGB/thermal pair with --pair): the camera (XMP make and model), the "
        "size, the DJI drone metadata (altitudes, gimbal and flight angles, laser range, calibrated focal "
        "length and optical centre) and the plane RGBTDataset(geometry='metadata') would warp it with. For a "
        "calibration file (.json): cameras, rig pose, homographies and the error summary.",
    )
    p.add_argument("paths", nargs="+", type=Path, help="image files, or calibration.json files")
    p.add_argument("--pair", action="store_true", help="read the image paths two at a time as (RGB, thermal) pairs")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=run)


def _deg(v: float | None) -> str:
    return "-" if v is None else f"{v:+.2f}"


def _image_lines(info: dict[str, Any]) -> list[str]:
    md = info["metadata"]
    lines = [" + ".join(Path(f["path"]).name for f in info["files"])]
    for f in info["files"]:
        size = "x".join(map(str, f["size"])) if f["size"] else "size unknown"
        lines.append(f"  {Path(f['path']).name}: {f['camera'] or 'camera unknown'}, {size}")
    if not md["raw"]:
        lines.append("  no DJI drone metadata" + (f" ({'; '.join(md['problems'])})" if md["problems"] else ""))
    else:
        alt = md["relative_altitude_m"]
        lines.append(f"  altitude: relative {_deg(alt)} m, absolute {_deg(md['absolute_altitude_m'])} m")
        lines.append(f"  gimbal: pitch {_deg(md['gimbal_pitch_deg'])}, roll {_deg(md['gimbal_roll_deg'])}, yaw "
                     f"{_deg(md['gimbal_yaw_deg'])} deg; flight: pitch {_deg(md['flight_pitch_deg'])}, roll "
                     f"{_deg(md['flight_roll_deg'])}, yaw {_deg(md['flight_yaw_deg'])} deg")
        lrf, status = md["lrf_target_distance_m"], md["lrf_status"]
        if status is None and lrf is None:
            lines.append("  laser range: none")
        else:
            shown = "no distance" if lrf is None else f"{lrf:.2f} m"
            lines.append(f"  laser range: {shown} (LRFStatus {status or 'missing'})")
        cal = [md[k] for k in ("calibrated_focal_length_px", "calibrated_optical_center_x_px",
                               "calibrated_optical_center_y_px")]
        if any(v is not None for v in cal):
            lines.append("  calibrated: focal length {}, optical centre ({}, {}) px".format(
                *("-" if v is None else f"{v:.2f}" for v in cal)))
    pl = info["plane"]
    if pl is None:
        lines.append(f"  plane: none, the fixed distance would be used ({info['plane_note']})")
    else:
        n = ", ".join(f"{v:.4f}" for v in pl["normal"])
        axis = pl["axis_distance_m"]
        lines.append(f"  plane: {pl['source']}, normal ({n}) (RGB frame), distance {pl['distance_m']:.2f} m"
                     + (f", {axis:.2f} m along the optical axis" if math.isfinite(axis) else "")
                     + f" ({pl['note']})")
    return lines


def _calibration_lines(path: Path) -> tuple[list[str], dict[str, Any]]:
    calib = load_calibration(path)
    lines = [f"{path}: rgbt calibration"]
    info: dict[str, Any] = {"path": str(path), "kind": "calibration", "geometry_hash": calib.geometry_hash()}
    for name, cam in (("rgb", calib.rgb), ("thermal", calib.thermal)):
        K = cam.K
        rms = "" if cam.rms_px is None else f", reprojection RMS {cam.rms_px:.3f} px"
        lines.append(f"  {name}: {cam.model} {cam.width}x{cam.height}, fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} "
                     f"cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}, {len(cam.dist_coeffs)} distortion coefficients{rms}")
        info[name] = cam.to_dict()
    if calib.homography is not None:
        d = calib.homography.distance_m
        lines.append(f"  homography: for {'infinity' if d is None else f'{d:g} m'}")
    lines.append(f"  paper homography: {'yes' if calib.homography_paper is not None else 'no'}; "
                 f"extrinsics: {'yes' if calib.extrinsics is not None else 'no (one homography only)'}")
    summary = format_summary(calib)
    lines.extend("  " + s for s in summary.splitlines())
    info["summary"] = summary
    info["errors_keys"] = sorted(calib.errors)
    return lines, info


def run(args: argparse.Namespace) -> int:
    """``rgbt inspect``: print a block per file (or pair)."""
    paths: list[Path] = list(args.paths)
    groups: list[list[Path]] = []
    images = [p for p in paths if p.suffix.lower() != ".json"]
    if args.pair:
        if len(images) % 2:
            raise UserError(f"--pair needs an even number of images (RGB, thermal, ...), got {len(images)}")
        groups = [images[i : i + 2] for i in range(0, len(images), 2)]
    else:
        groups = [[p] for p in images]
    out: list[dict[str, Any]] = []
    blocks: list[list[str]] = []
    for p in (p for p in paths if p.suffix.lower() == ".json"):
        lines, info = _calibration_lines(p)
        blocks.append(lines)
        out.append(info)
    for g in groups:
        info = inspect_files(*g)
        blocks.append(_image_lines(info))
        out.append({"kind": "images", **info})
    if args.json:
        print(json.dumps(jsonable(out), indent=1))
    else:
        print("\n\n".join("\n".join(b) for b in blocks))
    return 0
