"""``rgbt demo``: the whole pipeline on a synthetic flight, printed against the exact truth, and a ready-to-train
folder (far scenes with label masks) with the exact next commands.

What it writes (``--out``, default ``demo_out``, covered by ``.gitignore``)::

    OUT/flight/board.yaml, facade_board.yaml, ground_truth.json
    OUT/flight/board/{rgb,thermal}/view_NNN.*     board pairs: the calibration's input
    OUT/flight/facade/{rgb,thermal}/scene_NNN.*   far check scenes: the calibration's check scenes
    OUT/train/{rgb,thermal,masks}/scene_NNN.*     far scenes with label masks (thermal frame): training data
    OUT/train/classes.json, scenes.json           label names and colours; each scene's truth
    OUT/calibration.json, calibration.errors.json the calibration and its per-point evidence (sidecar)

The training scenes draw from their own random generator and never enter the calibration, so the
calibration's numbers for a seed do not depend on ``--scenes``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.calibration import load_calibration
from rgbt.commands.calibrate import positive_or_inf, print_warning, write_outputs
from rgbt.dataset import RGBTDataset
from rgbt.errors import UserError
from rgbt.pipeline import PrepOptions, prepare_calibration
from rgbt.synthetic import generate_dataset, load_ground_truth, make_rig
from rgbt.synthetic_scenes import SCENE_CLASSES, generate_training_scenes


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="render a synthetic flight, calibrate it end to end and compare with the truth",
        description="Render a small synthetic flight (board 1.2-2.6 m, facades 20-40 m) from a rig with exact "
        "ground truth, then run detection, both cameras' calibration, the rig calibration (extrinsics, the "
        "paper's homography and the depth-aware one) and the RGBT warp, and print estimates against the truth.",
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="working folder (default ./demo_out)")
    p.add_argument("--views", type=int, default=20, help="board views to render (default 20)")
    p.add_argument("--facades", type=int, default=4,
                   help="far check scenes the calibration is measured on (default 4)")
    p.add_argument("--scenes", type=int, default=24,
                   help="far training scenes with label masks, in OUT/train (default 24: three batches of 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rig and the flight (default 0)")
    p.add_argument("--rgb-size", type=_size, default=(2400, 1800), metavar="WxH",
                   help="RGB image size (default 2400x1800)")
    p.add_argument("--distance-m", type=float, default=30.0, help="working distance of the homography (default 30)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _rot_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def _camera_rows(name: str, est: Any, true: Any) -> list[tuple[str, str, str, str]]:
    rows = []
    for label, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        e, t = est.K[i, j], true.K[i, j]
        err = f"{100 * (e - t) / t:+.3f} %" if label.startswith("f") else f"{e - t:+.2f} px"
        rows.append((f"{name} {label}", f"{e:.2f}", f"{t:.2f}", err))
    for k, label in enumerate(("k1", "k2")):
        rows.append((f"{name} {label}", f"{est.dist_coeffs[k]:+.4f}", f"{true.dist_coeffs[k]:+.4f}",
                     f"{est.dist_coeffs[k] - true.dist_coeffs[k]:+.4f}"))
    rows.append((f"{name} reprojection RMS", f"{est.rms_px:.3f} px", "", f"{est.views_used} views"))
    return rows


def _distance(value: float) -> float | None:
    """The demo's working distance as ``rgbt calibrate --distance-m`` reads it (inf: the plane at infinity)."""
    try:
        return positive_or_inf(str(value))
    except argparse.ArgumentTypeError as e:
        raise UserError(f"--distance-m: {e}") from None


def _print_table(rows: list[tuple[str, str, str, str]]) -> None:
    head = ("quantity", "estimate", "truth", "error")
    w = [max(len(r[i]) for r in [*rows, head]) for i in range(4)]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("  ".join("-" * w[i] for i in range(4)))
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))


def _truth_rows(est: Any, true_cal: Any, distance_label: float) -> list[tuple[str, str, str, str]]:
    rows = _camera_rows("rgb", est.rgb, true_cal.rgb) + _camera_rows("thermal", est.thermal, true_cal.thermal)
    if est.extrinsics is not None and true_cal.extrinsics is not None:
        dR = _rot_deg(est.extrinsics.R @ true_cal.extrinsics.R.T)
        dt = 1000 * np.linalg.norm(est.extrinsics.t_m - true_cal.extrinsics.t_m)
        rows.append(("rig rotation error", f"{dR:.3f} deg", "0", ""))
        rows.append(("rig translation (mm)", np.array2string(1000 * est.extrinsics.t_m, precision=2),
                     np.array2string(1000 * true_cal.extrinsics.t_m, precision=2), f"{dt:.2f} mm"))
    checks = (est.errors or {}).get("checks") or {}
    for key, label in (("homography", f"far facades, H({distance_label:g} m)"),
                       ("homography_paper", "far facades, paper's H_G")):
        o = (checks.get(key) or {}).get("overall")
        if o:
            rows.append((label, f"{o['rms']:.2f} px RMS", "0", f"x {o['rms_x']:.2f} / y {o['rms_y']:.2f}"))
    return rows


def next_commands(out: Path, distance_m: float, training: bool = True) -> list[tuple[str, str]]:
    """(what, command) for each next step after ``rgbt demo --out OUT``, with the demo's real paths (without
    ``training``: the calibration's steps only)."""
    fl, tr, cal = out / "flight", out / "train", out / "calibration.json"
    d = f"{distance_m:g}"
    steps = [
        ("calibrate again (what step 3 ran)",
         f"rgbt calibrate --board {fl / 'board.yaml'} --rgb {fl / 'board' / 'rgb'} "
         f"--thermal {fl / 'board' / 'thermal'} --check-rgb {fl / 'facade' / 'rgb'} "
         f"--check-thermal {fl / 'facade' / 'thermal'} --check-board {fl / 'facade_board.yaml'} "
         f"--distance-m {d} --out {cal}"),
        ("report: plots, report.txt and one HTML page", f"rgbt report {cal} --out {out / 'report'} --html"),
    ]
    if not training:
        return steps
    return steps + [
        ("preview what the dataset serves",
         f"rgbt preview --rgb {tr / 'rgb'} --thermal {tr / 'thermal'} --masks {tr / 'masks'} --calibration {cal} "
         f"--distance-m {d} --out {out / 'preview'} --index 0 1 2"),
        ("export shards for training",
         f"rgbt export --rgb {tr / 'rgb'} --thermal {tr / 'thermal'} --masks {tr / 'masks'} --calibration {cal} "
         f"--distance-m {d} --out {out / 'shards'} --image-dtype float16 --samples-per-shard 4"),
        ("train a tiny 4-channel network (from the rgbt source folder)",
         f"python scripts/train_segmentation.py --rgb {tr / 'rgb'} --thermal {tr / 'thermal'} --masks {tr / 'masks'} "
         f"--calibration {cal} --distance-m {d} --epochs 3"),
        ("... or from the shards",
         f"python scripts/train_segmentation.py --shards {out / 'shards'} --epochs 3 --augment --size 256 320"),
    ]


def _where(out: Path, n_scenes: int) -> list[tuple[str, Path]]:
    fl = out / "flight"
    rows = [("board pairs (calibration input)", fl / "board"), ("far check scenes", fl / "facade"),
            ("board files", fl / "board.yaml"), ("ground truth", fl / "ground_truth.json")]
    if n_scenes:
        rows += [(f"training scenes: {n_scenes} x rgb/thermal/masks", out / "train"),
                 ("mask classes", out / "train" / "classes.json")]
    return rows + [("calibration", out / "calibration.json"),
                   ("its per-point evidence (for rgbt report)", out / "calibration.errors.json")]


def _serve(out: Path, calib_path: Path, distance_m: float, n_scenes: int) -> None:
    fl, tr = out / "flight", out / "train"
    if n_scenes:
        ds = RGBTDataset.from_folders(tr / "rgb", tr / "thermal", calibration=calib_path, distance_m=distance_m,
                                      masks_dir=tr / "masks")
    else:
        ds = RGBTDataset.from_folders(fl / "facade" / "rgb", fl / "facade" / "thermal", calibration=calib_path,
                                      distance_m=distance_m)
    sample = ds[0]
    img = sample["image"]
    print(f"  {len(ds)} samples; sample 0: image {tuple(img.shape)} {img.dtype}, "
          f"valid {float(sample['valid'].float().mean()) * 100:.1f}% of pixels, "
          f"channels R,G,B,T in [{float(img.min()):.2f}, {float(img.max()):.2f}]")
    if "mask" in sample:
        m = sample["mask"]
        counts = np.bincount(m[m != 255].numpy().ravel(), minlength=len(SCENE_CLASSES))
        share = ", ".join(f"{name} {100 * c / max(m.numel(), 1):.0f}%" for name, c in zip(SCENE_CLASSES, counts,
                                                                                        strict=False))
        print(f"  mask {tuple(m.shape)} {m.dtype}: {share}")


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out: Path = args.out
    distance_m = _distance(args.distance_m)
    n_scenes = max(int(args.scenes), 0)
    print(f"[1/5] rendering a synthetic flight into {out}: {args.views} board pairs, {args.facades} facades "
          f"(RGB {args.rgb_size[0]}x{args.rgb_size[1]}, thermal 640x512)")
    fl = out / "flight"
    generate_dataset(fl, n_board=args.views, n_facade=args.facades, seed=args.seed,
                     rgb_size=args.rgb_size, progress=not args.no_progress)
    truth = load_ground_truth(fl)
    print(f"[2/5] rendering {n_scenes} training scenes with label masks into {out / 'train'} "
          f"(classes: {', '.join(f'{i} {n}' for i, n in enumerate(SCENE_CLASSES))})")
    if n_scenes:
        generate_training_scenes(out / "train", n_scenes, seed=args.seed, rig=make_rig(args.seed, args.rgb_size),
                                 progress=not args.no_progress)

    print("[3/5] rgbt calibrate: detection, both cameras, rig extrinsics, homographies")
    calib_path = out / "calibration.json"
    opts = PrepOptions(board=fl / "board.yaml", rgb=fl / "board" / "rgb", thermal=fl / "board" / "thermal",
                       distance_m=distance_m, check_rgb=fl / "facade" / "rgb", check_thermal=fl / "facade" / "thermal",
                       check_board=fl / "facade_board.yaml", progress=not args.no_progress)
    result = prepare_calibration(opts, log=print, warn=print_warning)
    write_outputs(result, calib_path)  # calibration.json and its sidecar calibration.errors.json
    est = load_calibration(calib_path)

    print("\n[4/5] estimates against the synthetic truth")
    _print_table(_truth_rows(est, truth["rig"], args.distance_m))

    print(f"\n[5/5] serving an RGBT tensor from the first {'training' if n_scenes else 'facade'} scene")
    _serve(out, calib_path, args.distance_m, n_scenes)

    print(f"\ndone in {time.perf_counter() - t0:.0f} s. Where everything is:")
    for what, path in _where(out, n_scenes):
        print(f"  {what + ':':<44} {path}")
    print("\nnext:")
    for what, cmd in next_commands(out, args.distance_m, training=bool(n_scenes)):
        print(f"  # {what}\n  {cmd}")
    return 0
