#!/usr/bin/env python
"""rgbt's chessboard corners against OpenCV's on the real chessboards in ../shared/realdata: one table.

Usage: python scripts/compare_chessboard_sb.py [--data ../shared/realdata] [--sets vimslab sean mrt] [--json out.json]

Per camera: views and corners rgbt finds; the distance of rgbt's corners to
``findChessboardCornersSB(..., CALIB_CB_ACCURACY)`` (median / p95 / max, how many > 1 px); and one
calibration (``cv2.calibrateCamera``, the common corners of the views where SB finds the whole board) per
method -- SB, rgbt, and the classic recipe (``cornerSubPix`` with an 11 x 11 window started on SB's
corners) -- with its RMS, fx, the median leave-one-out residual (each corner against the pose fitted
without it, the camera's intrinsics fixed), the same only at the corners where rgbt and SB differ by
more than 1 px, and the leave-one-view-out RMS (the camera calibrated without a view, that view's pose
then fitted to it). SB is not ground truth: where the two disagree, the leave-one-out residuals say
whose corners the board's geometry agrees with. The MRT coded board is never found by SB; it gets rgbt's
corners and calibration only.

SB runs on the very image rgbt's finder saw (the same thermal preprocessing), then on its locally
contrast-equalised copy, for the board or a board one row or column smaller (partial views).
The photographs are read in place (several have no licence: never copy them into the repository).
Exit code: 0, or 2 when the data folder is absent.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.realdata import board_for, default_data_dir, sb_corners  # noqa: E402
from rgbt.detect import detect_file  # noqa: E402
from rgbt.detect.files import read_for_detection  # noqa: E402
from rgbt.detect.preprocess import prepare  # noqa: E402
from rgbt.utils import list_images, to_gray  # noqa: E402

VIMS = "vimslab_thermal_rgb_checkerboard"
SEAN = "sean85914_realsense_thermal_pair"
MRT = "mrt_thermal_coded_checkerboard"
CAMERAS = {  # short set name -> (set folder, [(label, image files relative to the set, camera)])
    "vimslab": (VIMS, [("vimslab thermal_5003", "thermal_5003", "thermal"),
                       ("vimslab thermal_5270", "thermal_5270", "thermal"),
                       ("vimslab rgb 640", "rgb_13020556_resized640", "rgb"),
                       ("vimslab rgb 1280", "rgb_13232653", "rgb")]),
    "sean": (SEAN, [("sean85914 thermal", "thermal0000.jpg", "thermal"), ("sean85914 rgb", "rgb0000.jpg", "rgb")]),
    "mrt": (MRT, [("mrt thermal", "images", "thermal")]),
}




def classic_corners(u8: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The classic recipe's refinement: cornerSubPix, 11 x 11 window, from ``start`` (N, 2)."""
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)
    p = cv2.cornerSubPix(u8, start.reshape(-1, 1, 2).astype(np.float32), (5, 5), (-1, -1), crit)
    return p.reshape(-1, 2).astype(np.float64)


def board_points(board: Any, keys: np.ndarray) -> np.ndarray:
    """(N, 3) float32 board coordinates of corner keys r * cols + c."""
    r, c = np.divmod(np.asarray(keys, np.int64), board.cols)
    return np.stack([c * board.square_size_m, r * board.square_size_m, np.zeros(len(r))], 1).astype(np.float32)


def calibration(objs: list[np.ndarray], imgs: list[np.ndarray], size: tuple[int, int]) -> dict[str, Any]:
    """RMS, fx, per-corner leave-one-out residuals (list per view) and the leave-one-view-out RMS."""
    imgs = [p.astype(np.float32) for p in imgs]
    rms, K, D, rv, tv = cv2.calibrateCamera(objs, imgs, size, None, None)
    loo = []
    for o, p, r, t in zip(objs, imgs, rv, tv, strict=True):
        e = np.zeros(len(p))
        for i in range(len(p)):
            keep = np.arange(len(p)) != i
            _, r2, t2 = cv2.solvePnP(o[keep], p[keep], K, D, r.copy(), t.copy(), True)
            e[i] = np.linalg.norm(cv2.projectPoints(o[i : i + 1], r2, t2, K, D)[0].reshape(2) - p[i])
        loo.append(e)
    lovo = []
    for k in range(len(objs)):
        rest = [i for i in range(len(objs)) if i != k]
        _, K2, D2, _, _ = cv2.calibrateCamera([objs[i] for i in rest], [imgs[i] for i in rest], size, None, None)
        _, r2, t2 = cv2.solvePnP(objs[k], imgs[k], K2, D2)
        pr = cv2.projectPoints(objs[k], r2, t2, K2, D2)[0].reshape(-1, 2)
        lovo.append(float(np.sqrt(np.mean(np.sum((imgs[k] - pr) ** 2, 1)))))
    return {"rms": float(rms), "fx": float(K[0, 0]), "loo": loo, "lovo": float(np.mean(lovo))}


def compare_camera(files: list[Path], board: Any, camera: str, with_sb: bool = True) -> dict[str, Any]:
    """Detect with rgbt and SB, compare, calibrate each method. Returns the numbers of one table row."""
    views = []
    n_views = n_corners = n_sb = 0
    size = (0, 0)
    all_ours: list[tuple[np.ndarray, np.ndarray]] = []
    for f in files:
        d = detect_file(f, board, camera=camera, polarity="normal")
        img, cam, _ = read_for_detection(f, camera)
        u8 = prepare(to_gray(img), cam, False, bool(d.info.get("flatten", False)))
        size = u8.shape[::-1]
        if len(d) >= 6:
            n_views += 1
            n_corners += len(d)
            all_ours.append((board_points(board, d.ids), d.centres))
        got = sb_corners(u8, board) if with_sb else None
        if got is None or len(d) == 0:
            continue
        n_sb += 1
        q, s = got
        spacing = float(np.median(np.linalg.norm(np.diff(q.reshape(s[1], s[0], 2), axis=1), axis=2)))
        D = np.linalg.norm(d.centres[:, None] - q[None], axis=2)
        j = D.argmin(1)
        m = D[np.arange(len(j)), j] < 0.4 * spacing
        views.append({"full": s == (board.cols, board.rows), "keys": d.ids[m], "ours": d.centres[m], "sb": q[j[m]],
                      "classic": classic_corners(u8, q)[j[m]]})
    row: dict[str, Any] = {"views": n_views, "files": len(files), "corners": n_corners, "sb_views": n_sb}
    if views:
        diff = np.concatenate([np.linalg.norm(v["ours"] - v["sb"], axis=1) for v in views])
        row.update(vs_sb_median=float(np.median(diff)), vs_sb_p95=float(np.percentile(diff, 95)),
                   vs_sb_max=float(diff.max()), over_1px=int((diff > 1).sum()), matched=len(diff))
    full = [v for v in views if v["full"]]
    if len(full) >= 4:
        far = [np.linalg.norm(v["ours"] - v["sb"], axis=1) > 1.0 for v in full]
        objs = [board_points(board, v["keys"]) for v in full]
        for name in ("sb", "ours", "classic"):
            c = calibration(objs, [v[name] for v in full], size)
            loo = np.concatenate(c["loo"])
            loo_far = np.concatenate([e[f] for e, f in zip(c["loo"], far, strict=True)])
            row[name] = {"rms": c["rms"], "fx": c["fx"], "loo_median": float(np.median(loo)), "lovo": c["lovo"],
                         "loo_far_median": float(np.median(loo_far)) if len(loo_far) else None}
    elif not with_sb and len(all_ours) >= 4:
        c = calibration([o for o, _ in all_ours], [p for _, p in all_ours], size)
        row["ours"] = {"rms": c["rms"], "fx": c["fx"], "loo_median": float(np.median(np.concatenate(c["loo"]))),
                       "lovo": c["lovo"], "loo_far_median": None}
    return row


def format_rows(rows: list[tuple[str, dict[str, Any]]]) -> str:
    head = ("| camera | views | corners | vs SB median / p95 / max px | > 1 px | calibration SB / rgbt / classic: "
            "RMS px; fx; leave-one-out median px (at the > 1 px corners); leave-one-view-out RMS px |")
    lines = [head, "| --- | --- | --- | --- | --- | --- |"]
    for label, r in rows:
        vs = (f"{r['vs_sb_median']:.3f} / {r['vs_sb_p95']:.3f} / {r['vs_sb_max']:.3f}" if "vs_sb_median" in r
              else "SB finds none")
        cal = []
        for k in ("sb", "ours", "classic"):
            if k in r:
                c = r[k]
                far = f" ({c['loo_far_median']:.2f})" if c["loo_far_median"] is not None else ""
                cal.append(f"{k}: {c['rms']:.3f}; {c['fx']:.1f}; {c['loo_median']:.3f}{far}; {c['lovo']:.3f}")
        lines.append(f"| {label} | {r['views']}/{r['files']} (SB {r['sb_views']}) | {r['corners']} | {vs} | "
                     f"{r.get('over_1px', '-')} | {' / '.join(cal) or '-'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data_dir(),
                    help="folder holding the real sets (default: $RGBT_REALDATA, else ../shared/realdata)")
    ap.add_argument("--sets", nargs="+", choices=list(CAMERAS), default=list(CAMERAS))
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"compare_chessboard_sb: real-data folder {args.data} not found. Pass --data DIR.", file=sys.stderr)
        return 2
    rows = []
    for key in args.sets:
        folder, cams = CAMERAS[key]
        root = args.data / folder
        if not root.is_dir():
            print(f"compare_chessboard_sb: {root} not found, skipped", file=sys.stderr)
            continue
        board = board_for(folder)
        for label, rel, camera in cams:
            p = root / rel
            files = [p] if p.is_file() else list_images(p, (".png",)) if key == "mrt" else list_images(p)
            print(f"  {label}: {len(files)} images", file=sys.stderr, flush=True)
            rows.append((label, compare_camera(files, board, camera, with_sb=key != "mrt")))
    print(format_rows(rows))
    if args.json:
        args.json.write_text(json.dumps(dict(rows), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
