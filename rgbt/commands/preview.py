"""``rgbt preview``: PNG panels of what the dataset serves (RGB | thermal | overlay | mask | valid) per sample."""

from __future__ import annotations

import argparse
from pathlib import Path

from rgbt.dataset import RGBTDataset
from rgbt.errors import UserError
from rgbt.preview import save_preview


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "preview",
        help="save PNG panels of chosen samples as the dataset serves them (RGB, thermal, overlay, mask, valid)",
        description="Build the RGBTDataset the training would use and write one PNG per chosen sample into --out: "
        "the warped RGB, the thermal channel, an edge overlay (RGB edges green, thermal edges magenta, white "
        "where they meet: they should lie on each other), the label mask colour-coded (with --masks) and the "
        "valid pixels. Everything is in the thermal camera's undistorted frame, exactly what dataset[i] returns.",
    )
    p.add_argument("--rgb", type=Path, help="folder of RGB images (paired with --thermal by file name)")
    p.add_argument("--thermal", type=Path, help="folder of thermal images")
    p.add_argument("--masks", type=Path, help="folder of label masks named like the pairs (optional)")
    p.add_argument("--manifest", type=Path, help="CSV with columns rgb, thermal[, mask][, distance_m] instead")
    p.add_argument("--calibration", type=Path, required=True, help="calibration JSON from `rgbt calibrate`")
    p.add_argument("--distance-m", type=float, default=None,
                   help="plane distance for the homography in metres (default: the calibration's)")
    p.add_argument("--mask-frame", choices=("thermal", "rgb"), default="thermal",
                   help="camera whose raw images the masks were drawn on (default thermal)")
    p.add_argument("--classes", type=Path,
                   help="classes.json with each label's name and colour (default: MASKS/classes.json if present)")
    p.add_argument("--index", type=int, nargs="+", default=[0], metavar="I",
                   help="sample indices to draw (default 0; negative counts from the end)")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs (created if missing)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.manifest is None and (args.rgb is None or args.thermal is None):
        raise UserError("give --rgb DIR and --thermal DIR, or --manifest CSV")
    kw = {"distance_m": args.distance_m, "mask_frame": args.mask_frame}
    if args.manifest is not None:
        ds = RGBTDataset.from_manifest(args.manifest, calibration=args.calibration, **kw)
    else:
        ds = RGBTDataset.from_folders(args.rgb, args.thermal, calibration=args.calibration, masks_dir=args.masks, **kw)
    classes = args.classes
    if classes is None and args.masks is not None:
        for guess in (args.masks / "classes.json", args.masks.parent / "classes.json"):
            if guess.is_file():
                classes = guess
                break
    for p in save_preview(ds, args.index, args.out, classes=classes):
        print(f"wrote {p}")
    return 0
