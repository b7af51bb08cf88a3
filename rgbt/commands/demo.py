"""``rgbt demo``: the whole pipeline on a synthetic flight, printed against the exact truth."""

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
from rgbt.synthetic import generate_dataset, load_ground_truth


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
    p.add_argument("--facades", type=int, default=4, help="facade scenes to render (default 4)")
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


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out: Path = args.out
    distance_m = _distance(args.distance_m)
    print(f"[1/4] rendering a synthetic flight into {out}: {args.views} board pairs, {args.facades} facades "
          f"(RGB {args.rgb_size[0]}x{args.rgb_size[1]}, thermal 640x512)")
    generate_dataset(out / "flight", n_board=args.views, n_facade=args.facades, seed=args.seed,
                     rgb_size=args.rgb_size, progress=not args.no_progress)
    truth = load_ground_truth(out / "flight")
    true_cal = truth["rig"]

    print("[2/4] rgbt calibrate: detection, both cameras, rig extrinsics, homographies")
    fl = out / "flight"
    calib_path = out / "calibration.json"
    opts = PrepOptions(board=fl / "board.yaml", rgb=fl / "board" / "rgb", thermal=fl / "board" / "thermal",
                       distance_m=distance_m, check_rgb=fl / "facade" / "rgb", check_thermal=fl / "facade" / "thermal",
                       check_board=fl / "facade_board.yaml", progress=not args.no_progress)
    write_outputs(prepare_calibration(opts, log=print, warn=print_warning), calib_path)
    est = load_calibration(calib_path)

    print("\n[3/4] estimates against the synthetic truth")
    rows = _camera_rows("rgb", est.rgb, true_cal.rgb) + _camera_rows("thermal", est.thermal, true_cal.thermal)
    if est.extrinsics is not None and true_cal.extrinsics is not None:
        dR = _rot_deg(est.extrinsics.R @ true_cal.extrinsics.R.T)
        dt = 1000 * np.linalg.norm(est.extrinsics.t_m - true_cal.extrinsics.t_m)
        rows.append(("rig rotation error", f"{dR:.3f} deg", "0", ""))
        rows.append(("rig translation (mm)", np.array2string(1000 * est.extrinsics.t_m, precision=2),
                     np.array2string(1000 * true_cal.extrinsics.t_m, precision=2), f"{dt:.2f} mm"))
    checks = (est.errors or {}).get("checks") or {}
    for key, label in (("homography", f"far facades, H({args.distance_m:g} m)"),
                       ("homography_paper", "far facades, paper's H_G")):
        o = (checks.get(key) or {}).get("overall")
        if o:
            rows.append((label, f"{o['rms']:.2f} px RMS", "0", f"x {o['rms_x']:.2f} / y {o['rms_y']:.2f}"))
    w = [max(len(r[i]) for r in rows + [("quantity", "estimate", "truth", "error")]) for i in range(4)]
    head = ("quantity", "estimate", "truth", "error")
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("  ".join("-" * w[i] for i in range(4)))
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))

    print("\n[4/4] serving an RGBT tensor from the first facade scene")
    ds = RGBTDataset.from_folders(fl / "facade" / "rgb", fl / "facade" / "thermal", calibration=calib_path,
                                  distance_m=args.distance_m)
    sample = ds[0]
    img = sample["image"]
    print(f"  {len(ds)} samples; sample 0: image {tuple(img.shape)} {img.dtype}, "
          f"valid {float(sample['valid'].float().mean()) * 100:.1f}% of pixels, "
          f"channels R,G,B,T in [{float(img.min()):.2f}, {float(img.max()):.2f}]")
    print(f"\ndone in {time.perf_counter() - t0:.0f} s; calibration: {calib_path}; "
          f"plots: rgbt report {calib_path} --out {out / 'report'}")
    return 0
