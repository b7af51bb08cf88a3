"""``rgbt export``: registered RGBT samples as WebDataset tar shards with a manifest."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rgbt.errors import ExportError
from rgbt.export import dataset_for_export, export_dataset
from rgbt.export.distributed import ENGINES
from rgbt.export.encode import IMAGE_DTYPES
from rgbt.export.layouts import LAYOUTS, export_layout, parse_split
from rgbt.export.urls import is_url, local_path
from rgbt.sample_geometry import GEOMETRIES


def _path(text: str) -> Path:
    """A path argument: a local path or a ``file://`` URL (``rgbt.export.urls.local_path``)."""
    return local_path(text, "a path")


def _out(text: str) -> Path | str:
    """The export folder: a local path, a ``file://`` URL, or an fsspec URL (``s3://...``) kept as text."""
    return text if is_url(text) and not text.lower().startswith("file://") else local_path(text, "the export folder")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The export options (shared with ``scripts/build_dataset.py``)."""
    src = p.add_argument_group("inputs")
    src.add_argument("--rgb", type=_path, help="folder of RGB images (paired with --thermal by file name)")
    src.add_argument("--thermal", type=_path, help="folder of thermal images")
    src.add_argument("--masks", type=_path, help="folder of label masks named like the pairs (optional)")
    src.add_argument("--manifest", type=_path,
                     help="CSV with columns rgb, thermal[, mask][, distance_m][, plane_normal][, depth] instead of "
                     "the folders")
    src.add_argument("--calibration", type=_path, required=True, help="calibration JSON from `rgbt calibrate`")
    src.add_argument("--distance-m", type=float, default=None,
                     help="plane distance for the homography in metres (default: the calibration's)")
    src.add_argument("--thermal-range", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                     help="thermal values mapped to 0 and 1 (needed for float radiometric data)")
    src.add_argument("--mask-frame", choices=("thermal", "rgb"), default="thermal",
                     help="camera whose raw images the masks were drawn on (default thermal)")
    src.add_argument("--ignore-index", type=int, default=255,
                     help="mask label of pixels outside the valid region, 0..65535 (default 255)")
    geo = p.add_argument_group("geometry per sample and registration score")
    geo.add_argument("--geometry", choices=GEOMETRIES, default="fixed",
                     help="fixed (default: one plane at --distance-m for every pair), metadata (each pair's ground "
                     "or laser-range plane from its DJI XMP; pairs without it fall back to fixed, noted in the "
                     "manifest) or manifest (the CSV's distance_m / plane_normal columns)")
    geo.add_argument("--depth-dir", type=_path, default=None,
                     help="depth images registered to the RGB camera, named like the pairs (uint16 mm or float m): "
                     "each pixel warped through its own depth; pixels without depth are not valid")
    geo.add_argument("--depth-scale", type=float, default=None,
                     help="metres per depth count (default: 0.001 for 16-bit files, 1 for float files)")
    geo.add_argument("--score", action="store_true",
                     help="score each sample's registration (edge alignment, residual shift; about 0.1 s per "
                     "640x512 sample) into its json and the manifest, and draw OUT/scores.png")
    geo.add_argument("--min-score", type=float, default=None, metavar="S",
                     help="leave out samples whose registration score is below S (0..1; implies --score): they "
                     "are listed with their score and the exit code is 3")
    out = p.add_argument_group("output")
    out.add_argument("--out", type=_out, required=True,
                     help="output folder for the shards and manifest.json: a path, file:// URL, or an fsspec URL "
                     "(s3://bucket/prefix, gs://...; needs fsspec and its backend: pip install 'rgbt[fsspec]' s3fs)")
    out.add_argument("--samples-per-shard", type=int, default=100, help="samples per tar shard (default 100)")
    out.add_argument("--format", choices=LAYOUTS, default="webdataset",
                     help="webdataset: tar shards + manifest (default); mfnet: images/ (4-channel R, G, B, T PNGs), "
                     "labels/, train.txt/val.txt/test.txt as MFNet and RTFNet read them; cmx: RGB/, ModalX/, "
                     "Label/, train.txt/test.txt as CMX and Sigma read them")
    out.add_argument("--dtype", "--image-dtype", dest="dtype", choices=IMAGE_DTYPES, default="compact",
                     help="shards: compact (default: RGB 8-bit, thermal at its source precision, 8/16-bit or "
                     "float32), float32 (lossless floats) or float16; --image-dtype is the old name")
    out.add_argument("--split", default=None, metavar="NAME=FRACTION,...",
                     help="mfnet/cmx: the fractions of samples in each list, e.g. train=0.8,val=0.1,test=0.1 "
                     "(default: that for mfnet, train=0.9,test=0.1 for cmx)")
    out.add_argument("--seed", type=int, default=0, help="mfnet/cmx: seed of the split assignment (default 0)")
    out.add_argument("--engine", choices=ENGINES, default="local",
                     help="local (default: this process and --workers) or ray: one Ray task per shard on a Ray "
                     "cluster (pip install 'rgbt[ray]'; the same shards, byte for byte)")
    out.add_argument("--ray-address", default=None,
                     help="with --engine ray: the cluster to join (auto, HOST:6379, ray://HOST:10001; default: "
                     "RAY_ADDRESS or the running cluster, else a local one)")
    out.add_argument("--num-shards", type=int, default=1,
                     help="split the work into this many independent jobs (default 1)")
    out.add_argument("--shard-index", type=int, default=0,
                     help="which of the --num-shards jobs this is, 0-based: it writes the tar shards k with "
                     "k %% num-shards == shard-index (default 0); a job with no such shard (more jobs than "
                     "shards) writes nothing and exits 2")
    out.add_argument("--workers", type=int, default=0,
                     help="DataLoader worker processes reading the images (default 0: this process)")
    mode = out.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="keep finished shards in --out and write the rest")
    mode.add_argument("--overwrite", action="store_true",
                      help="write this job's shards again even if finished, replacing an earlier export in --out")
    out.add_argument("--quiet", action="store_true", help="no progress bar")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write registered RGBT samples as WebDataset tar shards with a manifest",
        description="Warp every RGB/thermal pair into the thermal camera's undistorted frame and write "
        "WebDataset tar shards (KEY.rgb.npy, KEY.thermal.npy, KEY.valid.png, KEY.mask.png, KEY.json; no pickles) "
        "and OUT/manifest.json, or with --format mfnet|cmx the folders those model repos read. "
        "Unreadable images and files without a twin are skipped and listed in the manifest; the exit "
        "code is then 3 (0 when nothing was skipped), as when --min-score leaves samples out. Exit code 2 for an "
        "error, one line, nothing written: bad settings, an existing export in --out, another export writing the "
        "same shards there (the message names its pid), or a job with no shard to write (e.g. --num-shards 8 "
        "--shard-index 3 when the samples make only 3 shards). "
        "With --resume, finished shards whose size or sha256 no longer match their record are written "
        "again; `rgbt verify OUT` checks a folder against its manifest.",
    )
    add_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.geometry == "manifest" and args.manifest is None:
        raise ExportError("--geometry manifest reads each pair's distance_m / plane_normal from a --manifest CSV")
    kwargs = {"mask_frame": args.mask_frame, "ignore_index": args.ignore_index, "geometry": args.geometry,
              "depth_dir": args.depth_dir, "depth_scale": args.depth_scale}
    if args.thermal_range is not None:
        kwargs["thermal_range"] = tuple(args.thermal_range)
    dataset, skipped_inputs = dataset_for_export(
        args.calibration, rgb_dir=args.rgb, thermal_dir=args.thermal, manifest=args.manifest,
        masks_dir=args.masks, distance_m=args.distance_m, **kwargs)
    if len(dataset) == 0:
        where = args.manifest if args.manifest is not None else f"{args.rgb} and {args.thermal}"
        raise ExportError(f"{where}: no RGB/thermal pairs to export ({len(skipped_inputs)} unpaired file(s))")
    if args.format != "webdataset":
        return _run_layout(args, dataset, skipped_inputs)
    result = export_dataset(
        dataset, args.out, samples_per_shard=args.samples_per_shard, num_shards=args.num_shards,
        shard_index=args.shard_index, workers=args.workers, resume=args.resume, overwrite=args.overwrite,
        dtype=args.dtype, skipped_inputs=skipped_inputs, calibration_source=args.calibration,
        progress=not args.quiet, engine=args.engine, ray_address=args.ray_address, score=args.score,
        min_score=args.min_score)

    written = len(result.shards_written)
    mb = result.bytes_written / 1e6
    print(f"{result.out_dir}: wrote {result.samples_written} sample(s) in {written} shard(s), {mb:.1f} MB, "
          f"{result.samples_per_second:.1f} samples/s"
          + (f"; kept {len(result.shards_resumed)} finished shard(s)" if result.shards_resumed else ""))
    state = "complete" if result.complete else "not complete yet (other jobs' shards are missing)"
    print(f"manifest: {result.manifest} ({state})")
    if result.registration is not None:
        print(_scores_line(result.registration, result.score_plot))
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    _print_skipped(result.skipped)
    return result.exit_code


def _run_layout(args: argparse.Namespace, dataset, skipped_inputs) -> int:
    """``--format mfnet|cmx``: the folder layout of those model repos."""
    if args.engine != "local" or args.num_shards != 1 or args.resume or args.score or args.min_score is not None:
        raise ExportError(f"--format {args.format} writes one folder in this process: --engine ray, --num-shards, "
                          "--resume, --score and --min-score are for the webdataset shards")
    split = parse_split(args.split) if args.split is not None else None
    result = export_layout(dataset, args.out, format=args.format, split=split, seed=args.seed,
                           overwrite=args.overwrite, skipped_inputs=skipped_inputs, progress=not args.quiet)
    counts = ", ".join(f"{name} {len(keys)}" for name, keys in result.splits.items())
    print(f"{result.out_dir}: wrote {result.samples_written} sample(s) as {args.format} ({counts})")
    _print_skipped(result.skipped)
    return result.exit_code


def _scores_line(reg: dict, plot: object) -> str:
    """``scores: 12 sample(s), median 0.95 (0.41 .. 0.97); 2 below 0.30 left out; plot OUT/scores.png``."""
    if reg["median"] is None:
        return f"scores: {reg['scored']} sample(s), none with edges to score"
    line = f"scores: {reg['scored']} sample(s), median {reg['median']:.2f} ({reg['min']:.2f} .. {reg['max']:.2f})"
    if reg.get("min_score") is not None:
        line += f"; {reg['left_out']} below {reg['min_score']:.2f} left out"
    return line + (f"; plot {plot}" if plot is not None else "; no plot (matplotlib missing)")


def _print_skipped(skipped: list) -> None:
    if skipped:
        print(f"skipped {len(skipped)} input(s) (listed in the manifest):", file=sys.stderr)
        for s in skipped[:10]:
            print(f"  {_skip_line(s)}", file=sys.stderr)
        if len(skipped) > 10:
            print(f"  ... and {len(skipped) - 10} more", file=sys.stderr)


def _skip_line(row: dict) -> str:
    """One skipped input as ``PATH: reason``, the path named once: a reader's reason already starts with (or
    names) the file, so it is not put in front again."""
    reason = str(row.get("reason") or "skipped")
    files = [str(row[k]) for k in ("path", "rgb", "thermal", "mask") if row.get(k)]
    if any(f in reason for f in files):
        return reason
    what = files[0] if files else f"sample {row.get('index')}"
    return f"{what}: {reason}"
