"""Validation on real photographs: detection and calibration on every set in ``../shared/realdata``.

The sets come from public repositories (see each folder's ``SOURCE.txt``); several carry no licence,
so they are read in place and never copied into this repository. Each ``_check_<set>`` function runs
the public pipeline (``rgbt.io.read_thermal``, ``rgbt.detect.detect_file``, ``rgbt.intrinsics.
calibrate_camera``, ``rgbt.rig``) on one set and returns table rows; ``validate`` runs them all and
names the sets it could not find. ``scripts/validate_real.py`` prints the table.

Targets (issue 5): the Kalibr AprilGrid images give their known tag counts; the VimsLab heated boards
are found in 16/16 thermal and >= 14/16 RGB frames; the MRT coded checkerboard gives a calibration;
the DJI M2EA R-JPEG gives its raw 640x512 uint16 array with plausible counts. Issue 9: the discocal RGB
circle grid is found in >= 12 of 13 views and its unbiased-centre calibration lands within 0.2% of the
authors' fx at RMS <= 0.1 px.

This is a benchmark with hard-coded per-dataset counts, so it lives beside the package (``benchmarks/``),
not in the installed ``rgbt`` wheel; ``tests/test_realdata.py`` runs it where the data is present.
"""

from __future__ import annotations

import copy
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.board import Board, load_board
from rgbt.calibration import CameraModel
from rgbt.detect import detect_file
from rgbt.detect.points.chessboard import _local_contrast
from rgbt.intrinsics import calibrate_camera
from rgbt.intrinsics.circle_grid import calibrate_circle_grid
from rgbt.io import read_thermal
from rgbt.patterns import pattern_valid_keys
from rgbt.rig import board_pose, calibrate_rig, pair_points
from rgbt.utils import list_images

__all__ = ["SETS", "Row", "default_data_dir", "validate", "format_table", "board_for", "boards_for"]

SETS = (
    "aprilgrid_rs_tag36h11",
    "vimslab_thermal_rgb_checkerboard",
    "mrt_thermal_coded_checkerboard",
    "m2ea_dji_irmapper",
    "sean85914_realsense_thermal_pair",
    "discocal_rgb_circlegrid",
)

# discocal's own unbiased-conic calibration (calibration_result.yaml beside the images; SOURCE.txt)
DISCOCAL_REFERENCE = {"fx": 496.293, "fy": 496.357, "cx": 717.485, "cy": 572.079, "std_fx": 0.470, "rms_px": 0.0573}

# Expected tag counts (aprilgrid-rs tests/test_detector.rs).
APRILGRID_EXPECTED = {"iphone": 66, "EuRoC": 36, "TUM_VI": 36, "right": 36, "r45": 36, "top": 36, "two_boards": 72}

# two_boards.png shows two separate 6 x 6 Kalibr grids side by side, read off the image (every id decoded
# once, cv2.aruco, 2-bit border): the left one carries ids 0-35, the right one 36-71, each laid out like
# aprilgrid_6x6.json (tag 0 / 36 at the bottom-left, rows of 6, spacing 0.30 of the tag: measured 0.31 and
# 0.30). Not one 12 x 6 grid: id 6 sits above id 0, and the gap between the grids is two pitches wide.
# (SOURCE.txt's "ids 0..35 per board" does not match the image.)
TWO_BOARDS_FIRST_IDS = (0, 36)


@dataclass
class Row:
    """One line of the validation table. ``ok`` is None where the set has no target."""

    set: str
    item: str
    images: int
    found: str
    rms: str = ""
    reference: str = ""
    ok: bool | None = None
    note: str = ""
    values: dict[str, Any] = field(default_factory=dict)



# OpenCV's own X-corner detector at its most accurate: the reference scripts/compare_chessboard_sb.py and
# tests/test_realdata_chessboard_sb.py compare rgbt's chessboard corners with
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY


def sb_corners(u8: np.ndarray, board: Any) -> tuple[np.ndarray, tuple[int, int]] | None:
    """``findChessboardCornersSB(ACCURACY)``'s corners (N, 2) and the (cols, rows) it found, on the image or its
    contrast-equalised copy, for the board or a board one row or column smaller (partial views); None if not."""
    sizes = [(board.cols, board.rows), (board.cols - 1, board.rows), (board.cols, board.rows - 1),
             (board.cols - 1, board.rows - 1)]
    for img in (u8, _local_contrast(u8)):
        for s in sizes:
            ok, p = cv2.findChessboardCornersSB(img, s, flags=SB_FLAGS)
            if ok:
                return p.reshape(-1, 2).astype(np.float64), s
    return None


def default_data_dir() -> Path:
    """``../shared/realdata`` relative to the repository root (``$RGBT_REALDATA`` overrides it, e.g. for a
    git worktree that sits elsewhere)."""
    env = os.environ.get("RGBT_REALDATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def board_for(set_name: str, data: Path | None = None, item: str = "") -> Board:
    """The board of a real set, from its SOURCE.txt (and its own board file where it ships one).

    For an image with several boards (``two_boards``) this is the first; :func:`boards_for` gives all.
    """
    return boards_for(set_name, data, item)[0]


def boards_for(set_name: str, data: Path | None = None, item: str = "") -> list[Board]:
    """Every board in one image of a real set (one, except ``two_boards``: two 6 x 6 grids, ids 0-35 and
    36-71, detected separately and their tags summed)."""
    if set_name == "aprilgrid_rs_tag36h11" and item == "two_boards":
        grid = _board_for(set_name, data, "")
        return [replace(grid, first_id=fid, name=f"kalibr-aprilgrid-6x6-ids{fid}-{fid + 35}")
                for fid in TWO_BOARDS_FIRST_IDS]
    return [_board_for(set_name, data, item)]


def _board_for(set_name: str, data: Path | None, item: str) -> Board:
    if set_name == "aprilgrid_rs_tag36h11":
        if item == "iphone":  # an 11 x 6 Kalibr AprilGrid shown on a monitor; size unknown, ids matter
            return Board(rows=6, cols=11, border_bits=2, tag_size_m=0.088, tag_spacing_m=0.0264,
                         id_order="right_to_left", name="kalibr-aprilgrid-11x6")
        if data is not None and (data / set_name / "aprilgrid_6x6.json").is_file():
            return load_board(data / set_name / "aprilgrid_6x6.json")  # Basalt's file, Kalibr layout
        return Board(rows=6, cols=6, border_bits=2, tag_size_m=0.088, tag_spacing_m=0.0264,
                     id_order="right_to_left", name="kalibr-aprilgrid")
    if set_name == "vimslab_thermal_rgb_checkerboard":  # MATLAB checkerboard 10 x 7 squares, 23.1 mm
        return Board(rows=6, cols=9, type="chessboard", square_size_m=0.0231, name="vimslab-9x6")
    if set_name == "mrt_thermal_coded_checkerboard":
        # 12 x 10 squares of 50.5 mm (11 x 9 inner corners); the ArUco marker covers the 4 x 4 squares
        # at rows 3-6, columns 4-7 (read off targets/60x45cm_11x9Features_AruCo3x3_4Overlap.png).
        return Board(rows=9, cols=11, type="chessboard", square_size_m=0.0505, hidden_squares=(3, 4, 4, 4),
                     name="mrt-coded-11x9")
    if set_name == "discocal_rgb_circlegrid":  # 4 x 3 symmetric grid, radius 0.035 m, spacing 0.09 m (SOURCE.txt)
        return Board(rows=3, cols=4, type="circles", spacing_m=0.09, extra={"circle_diameter_m": 0.07},
                     name="discocal-4x3")
    if set_name == "sean85914_realsense_thermal_pair":
        # 8 x 6 squares -> 7 x 5 inner corners; the square size is not stated (30 mm assumed: only
        # the scale of the poses depends on it, no number in the table does).
        return Board(rows=5, cols=7, type="chessboard", square_size_m=0.03, name="sean85914-7x5")
    raise KeyError(f"no board for set {set_name!r}")


# ---------------------------------------------------------------------------------------- helpers
def _log(progress: bool, msg: str) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


_DETECTIONS: dict[tuple[Any, ...], Any] = {}


def _detect(path: Path, board: Board, camera: str, **kw: Any) -> Any:
    """``detect_file``, remembered for this process: the table's checks and the real-data tests read the same
    photographs several times (each caller gets its own copy)."""
    if board.type != "apriltag_grid":
        kw.setdefault("polarity", "normal")  # a chessboard reads the same in both polarities
    p = Path(path).resolve()
    st = p.stat() if p.is_file() else None
    key = (str(p), st and (st.st_size, st.st_mtime_ns), repr(board), camera, tuple(sorted(kw.items())))
    if key not in _DETECTIONS:
        _DETECTIONS[key] = detect_file(path, board, camera=camera, **kw)
    return copy.deepcopy(_DETECTIONS[key])


def _calibrate(dets: Sequence[Any], board: Board, model: str, size: tuple[int, int], min_views: int = 4) -> Any:
    items = [d for d in dets if len(d) >= 6]
    if len(items) < min_views:
        return None
    try:
        return calibrate_camera(items, board, model, image_size=size, min_views=min_views)
    except ValueError as e:
        return str(e)


def _fmt_cal(res: Any) -> tuple[str, str, dict[str, Any]]:
    if res is None:
        return "", "too few views to calibrate", {}
    if isinstance(res, str):
        return "", f"calibration failed: {res}", {}
    K = res.camera.K
    vals = {"rms_px": res.rms_px, "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
            "cy": float(K[1, 2]), "views_used": int(res.camera.views_used or 0)}
    return f"{res.rms_px:.3f}", f"fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} cx {K[0, 2]:.1f} cy {K[1, 2]:.1f}", vals


def _frame_homography_px(det_a: Any, det_b: Any) -> tuple[float, int]:
    """Mean residual (px in b) of one homography a -> b fitted to the common keypoints of one frame."""
    ka, ua = det_a.keypoints(include_centres=False)
    kb, ub = det_b.keypoints(include_centres=False)
    common, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    if len(common) < 6:
        return math.nan, len(common)
    H, _ = cv2.findHomography(ua[ia], ub[ib], 0)
    if H is None:
        return math.nan, len(common)
    e = np.linalg.norm(cv2.perspectiveTransform(ua[ia][None], H)[0] - ub[ib], axis=1)
    return float(e.mean()), len(common)


# ------------------------------------------------------------------------------------------- sets
def _check_aprilgrid(root: Path, progress: bool) -> list[Row]:
    rows: list[Row] = []
    dets: dict[str, Any] = {}
    for name, expected in APRILGRID_EXPECTED.items():
        p = root / f"{name}.png"
        if not p.is_file():
            rows.append(Row("aprilgrid", name, 0, "missing", ok=False, note=f"{p.name} not found"))
            continue
        boards = boards_for("aprilgrid_rs_tag36h11", root.parent, name)
        per = [_detect(p, board, "auto") for board in boards]  # one detection per board in the image
        dets[name] = per[0]
        n = sum(len(d) for d in per)
        ids = sorted(int(i) for d in per for i in d.ids)
        found = f"{n} tags"
        if len(per) > 1:
            found += f" ({' + '.join(str(len(d)) for d in per)} on {len(per)} boards)"
        note = "; ".join(f"{b.name}: {d.reason}" if len(per) > 1 else d.reason for b, d in zip(boards, per, strict=True)
                         if d.reason)
        _log(progress, f"  aprilgrid {name}: {found}")
        rows.append(Row("aprilgrid", name, 1, found, reference=f"expected {expected}", ok=n == expected, note=note,
                        values={"tags": n, "expected": expected, "ids": ids,
                                "time_s": round(sum(float(d.info.get("time_s", 0.0)) for d in per), 3)}))
    # Kalibr's id layout, measured: one homography board -> image per grid, per id order.
    board = board_for("aprilgrid_rs_tag36h11", root.parent)
    res = {}
    for order in ("right_to_left", "bottom_up", "top_down"):
        b = replace(board, id_order=order)
        errs = []
        for name in ("EuRoC", "TUM_VI", "r45"):
            d = dets.get(name)
            if d is None or len(d) < 4:
                continue
            keys, uv = d.keypoints(include_centres=False)
            X = b.keypoint_positions(keys)[:, :2]
            H, _ = cv2.findHomography(X, uv, 0)
            if H is not None:
                errs.append(float(np.median(np.linalg.norm(cv2.perspectiveTransform(X[None], H)[0] - uv, axis=1))))
        res[order] = float(np.median(errs)) if errs else math.nan
    if all(math.isfinite(v) for v in res.values()):
        rows.append(Row("aprilgrid", "Kalibr id layout", 3, "homography median px",
                        rms=f"{res['right_to_left']:.2f}",
                        reference=f"bottom_up {res['bottom_up']:.1f}, top_down {res['top_down']:.1f}",
                        ok=res["right_to_left"] < 0.2 * min(res["bottom_up"], res["top_down"]),
                        note="right_to_left (rgbt's Kalibr layout) fits; lens distortion explains the rest",
                        values=res))
    # The four TUM-VI frames are one fisheye camera: a (weak, 4-view) calibration.
    tum = [dets[n] for n in ("TUM_VI", "right", "r45", "top") if n in dets]
    if len(tum) == 4:
        cal = _calibrate(tum, board, "fisheye", tum[0].image_size)
        rms, ref, vals = _fmt_cal(cal)
        rows.append(Row("aprilgrid", "TUM-VI fisheye calibration", 4, f"{sum(len(d) for d in tum)} tags", rms=rms,
                        reference=ref, note="4 views only: a smoke test, not a calibration to use", values=vals))
    return rows


def _check_vimslab(root: Path, progress: bool) -> list[Row]:
    board = board_for("vimslab_thermal_rgb_checkerboard")
    cams = {"thermal_5003": "thermal", "thermal_5270": "thermal", "rgb_13020556_resized640": "rgb",
            "rgb_13232653": "rgb"}
    rows: list[Row] = []
    dets: dict[str, dict[str, Any]] = {}
    models: dict[str, Any] = {}
    n_found = {"thermal": 0, "rgb": 0}
    n_total = {"thermal": 0, "rgb": 0}
    for cam, kind in cams.items():
        files = list_images(root / cam, (".pgm", ".png"))
        dets[cam] = {}
        for f in files:
            d = _detect(f, board, kind)
            dets[cam][f.stem] = d
        found = [d for d in dets[cam].values() if len(d) >= 6]
        n_found[kind] += len(found)
        n_total[kind] += len(files)
        _log(progress, f"  vimslab {cam}: {len(found)}/{len(files)} boards")
        size = found[0].image_size if found else (0, 0)
        cal = _calibrate(found, board, "pinhole-radtan", size) if found else None
        if cal is not None and not isinstance(cal, str):
            models[cam] = cal.camera
        rms, ref, vals = _fmt_cal(cal)
        full = sum(len(d) == 54 for d in found)
        rows.append(Row("vimslab", cam, len(files), f"{len(found)}/{len(files)} ({full} complete)", rms=rms,
                        reference=ref, values={"found": len(found), **vals},
                        note="; ".join(sorted({d.reason for d in dets[cam].values() if not len(d) and d.reason}))))
    for kind, need in (("thermal", n_total["thermal"]), ("rgb", max(0, n_total["rgb"] - 2))):
        rows.append(Row("vimslab", f"all {kind} frames", n_total[kind], f"{n_found[kind]}/{n_total[kind]}",
                        reference=f"target >= {need}", ok=n_found[kind] >= need))
    # Registration: thermal_5003 <-> rgb_13020556 (left), thermal_5270 <-> rgb_13232653 (right).
    for th, rgb in (("thermal_5003", "rgb_13020556_resized640"), ("thermal_5270", "rgb_13232653")):
        frames = sorted(set(dets[th]) & set(dets[rgb]))
        per = [(_frame_homography_px(dets[rgb][f], dets[th][f]), f) for f in frames]
        per = [(e, n, f) for (e, n), f in per if math.isfinite(e)]
        vals: dict[str, Any] = {"frames": len(per)}
        note = ""
        rig_txt = ""
        if th in models and rgb in models:
            pairs = [pair_points(dets[rgb][f], dets[th][f], models[rgb], models[th], name=f) for _, _, f in per]
            pairs = [p for p in pairs if len(p) >= 6]
            try:
                rr = calibrate_rig(pairs, models[rgb], models[th], board, holdout=0.25, seed=0)
                reg = rr.calibration.errors["registration"]
                bp = reg["board_plane"]["overall"]
                hp = reg["homography_paper"]["overall"]
                vals.update(board_plane_rms=bp.get("rms"), paper_rms=hp.get("rms"),
                            t_m=rr.calibration.extrinsics.t_m.tolist())
                base_cm = float(np.linalg.norm(rr.calibration.extrinsics.t_m)) * 100
                rig_txt = (f"rig held-out: board-plane H {bp.get('rms', math.nan):.2f} px RMS, paper's one H "
                           f"{hp.get('rms', math.nan):.2f} px; baseline {base_cm:.1f} cm")
            except (ValueError, np.linalg.LinAlgError) as e:
                note = f"rig calibration failed: {e}"
        mean = float(np.mean([e for e, _, _ in per])) if per else math.nan
        vals["per_frame_h_mean_px"] = mean
        rows.append(Row("vimslab", f"registration {rgb} -> {th}", len(frames),
                        f"{len(per)} pairs, {sum(n for _, n, _ in per)} common corners",
                        rms=f"{mean:.2f}" if per else "", reference=rig_txt or "per-frame homography only",
                        note=note or "RMS column: mean residual of one homography per frame (thermal px)",
                        values=vals))
    return rows


def _check_mrt(root: Path, progress: bool, step: int = 1) -> list[Row]:
    board = board_for("mrt_thermal_coded_checkerboard")
    files = list_images(root / "images", (".png",))[::step]
    dets = []
    for i, f in enumerate(files):
        dets.append(_detect(f, board, "thermal"))
        if progress and i % 10 == 9:
            _log(progress, f"  mrt {i + 1}/{len(files)}")
    found = [d for d in dets if len(d) >= 6]
    n_pts = sum(len(d) for d in found)
    size = found[0].image_size if found else (0, 0)
    cal = _calibrate(found, board, "pinhole-radtan", size) if found else None
    rms, ref, vals = _fmt_cal(cal)
    n_valid = len(pattern_valid_keys(board))
    per = n_pts / max(1, len(found))
    return [Row("mrt", "coded checkerboard (thermal)", len(files),
                f"{len(found)}/{len(files)} frames, {n_pts} corners ({per:.0f}/{n_valid} per frame)",
                rms=rms, reference=ref, ok=cal is not None and not isinstance(cal, str),
                note="" if cal is None or isinstance(cal, str) else f"{vals['views_used']} views used",
                values={"frames": len(found), "corners": n_pts, **vals})]


def _check_m2ea(root: Path, progress: bool) -> list[Row]:
    p = root / "M2EA_IR.JPG"
    if not p.is_file():
        return [Row("m2ea", "R-JPEG", 0, "missing", ok=False, note=f"{p.name} not found")]
    raw, info = read_thermal(p, "raw")
    pal, pinfo = read_thermal(p, "palette")
    ra = np.argsort(np.argsort(raw.ravel())).astype(np.float64)
    rp = np.argsort(np.argsort(pal.ravel())).astype(np.float64)
    rank = float(np.corrcoef(ra, rp)[0, 1])
    plausible = raw.shape == (512, 640) and raw.dtype == np.uint16 and 1000 < int(raw.min()) < int(raw.max()) < 60000
    ref = ""
    fs = cv2.FileStorage(str(root / "cam_calib_m2t_opencv.xml"), cv2.FILE_STORAGE_READ)
    if fs.isOpened():
        K = fs.getNode("Camera_Matrix").mat()
        if K is not None:
            ref = f"reference thermal fx {K[0, 0]:.1f} cx {K[0, 2]:.1f} cy {K[1, 2]:.1f} (no board images to compare)"
        fs.release()
    _log(progress, f"  m2ea: raw {raw.shape} {raw.dtype} {raw.min()}..{raw.max()}")
    return [Row("m2ea", "R-JPEG raw (APP3)", 1,
                f"{raw.shape[1]}x{raw.shape[0]} {raw.dtype}, counts {int(raw.min())}..{int(raw.max())}",
                reference=ref, ok=plausible,
                note=f"{info.get('camera', '')}; {info['segments']} APP3 segments; visible palette -> scalar "
                     f"({pinfo['palette']}) rank-correlates {rank:.3f} with the raw counts",
                values={"shape": list(raw.shape), "min": int(raw.min()), "max": int(raw.max()), "rank_corr": rank})]


def _check_sean(root: Path, progress: bool) -> list[Row]:
    board = board_for("sean85914_realsense_thermal_pair")
    th_p, rgb_p = root / "thermal0000.jpg", root / "rgb0000.jpg"
    if not (th_p.is_file() and rgb_p.is_file()):
        return [Row("sean85914", "pair", 0, "missing", ok=False)]
    dt = _detect(th_p, board, "thermal")
    dr = _detect(rgb_p, board, "rgb")
    cam_t = CameraModel((640, 512), [[767.94273, 0, 317.24475], [0, 767.06879, 231.64493], [0, 0, 1]],
                        [-0.50404, 0.26894, 0.00345, -0.00075, 0.0])
    cam_r = CameraModel((640, 480), [[612.71576, 0, 323.80862], [0, 612.72723, 238.39876], [0, 0, 1]], [0, 0, 0, 0, 0])
    rows = []
    for name, d, cam in (("thermal", dt, cam_t), ("rgb", dr, cam_r)):
        rms = ""
        if len(d) >= 4:
            keys, uv = d.keypoints(include_centres=False)
            try:
                rms = f"{board_pose(cam, keys, uv, board)[2]:.3f}"
            except ValueError:
                rms = ""
        rows.append(Row("sean85914", name, 1, f"{len(d)}/35 corners" + (" (partial)" if d.info.get("partial") else ""),
                        rms=rms, reference="RMS: one pose with the author's intrinsics", ok=len(d) >= 20,
                        note=d.reason))
    e, n = _frame_homography_px(dr, dt)
    rows.append(Row("sean85914", "registration rgb -> thermal", 1, f"{n} common corners",
                    rms=f"{e:.2f}" if math.isfinite(e) else "", ok=math.isfinite(e) and e < 2.0,
                    note="one homography on the common corners. The RGB view is partial: its column offset "
                         "comes from the board-edge evidence (info offset_evidence), and a view shifted by one "
                         "column would fit a homography as well, so this residual does not check the offset"))
    return rows


def _check_discocal(root: Path, progress: bool) -> list[Row]:
    """Circle grid of big circles (diameter 0.78 of the spacing), hand-held close: views found, the plain
    centroid calibration (biased) and the unbiased one against the authors' reference."""
    board = board_for("discocal_rgb_circlegrid")
    files = list_images(root, (".png",))
    dets = [_detect(f, board, "rgb") for f in files]
    found = [d for d in dets if len(d) == board.rows * board.cols]
    _log(progress, f"  discocal: {len(found)}/{len(files)} grids")
    ref = DISCOCAL_REFERENCE
    rows = [Row("discocal", "circle grid views", len(files), f"{len(found)}/{len(files)}",
                reference=f"target >= {len(files) - 1}", ok=len(found) >= len(files) - 1,
                note="; ".join(sorted({d.reason for d in dets if not len(d) and d.reason})),
                values={"found": len(found)})]
    if len(found) < 4:
        return rows
    size = found[0].image_size
    for item, fn in (("centroid calibration (biased)", calibrate_camera),
                     ("unbiased circle centres", calibrate_circle_grid)):
        res = fn(found, board, "pinhole-radtan", image_size=size)
        rms, txt, vals = _fmt_cal(res)
        d_fx = (vals["fx"] / ref["fx"] - 1) * 100
        vals["fx_error_pct"] = d_fx
        unbiased = fn is calibrate_circle_grid
        ok = (abs(d_fx) <= 0.2 and vals["rms_px"] <= 0.1 and vals["views_used"] >= len(files) - 1) if unbiased else None
        note = f"fx {d_fx:+.2f}% of the reference ({(vals['fx'] - ref['fx']) / ref['std_fx']:+.1f} sigma)"
        if unbiased:
            cc = res.camera.extra.get("circle_centres", {})
            note += (f"; centroid corrections {cc.get('mean_correction_px', 0):.2f} px mean, "
                     f"{cc.get('max_correction_px', 0):.2f} px max; radius {cc.get('radius_m')} m "
                     f"(images say {cc.get('radius_estimated_m')} m)")
        rows.append(Row("discocal", item, len(found), f"{vals['views_used']} views", rms=rms, ok=ok, note=note,
                        reference=f"{txt}; reference fx {ref['fx']:.2f} ± {ref['std_fx']:.2f}, RPE {ref['rms_px']}",
                        values=vals))
    return rows


_CHECKS: dict[str, Callable[..., list[Row]]] = {
    "aprilgrid_rs_tag36h11": _check_aprilgrid,
    "vimslab_thermal_rgb_checkerboard": _check_vimslab,
    "mrt_thermal_coded_checkerboard": _check_mrt,
    "m2ea_dji_irmapper": _check_m2ea,
    "sean85914_realsense_thermal_pair": _check_sean,
    "discocal_rgb_circlegrid": _check_discocal,
}


def validate(data: str | Path | None = None, sets: Sequence[str] | None = None,
             progress: bool = False) -> tuple[list[Row], list[str]]:
    """Run every set's checks; returns ``(rows, missing)`` where ``missing`` names the sets not found."""
    root = Path(data) if data is not None else default_data_dir()
    rows: list[Row] = []
    missing: list[str] = []
    for name in sets or SETS:
        if name not in _CHECKS:
            raise ValueError(f"unknown real set {name!r}; known: {', '.join(SETS)}")
        folder = root / name
        if not folder.is_dir():
            missing.append(name)
            continue
        _log(progress, f"{name} ...")
        rows.extend(_CHECKS[name](folder, progress))
    return rows, missing


def format_table(rows: Sequence[Row], missing: Sequence[str] = ()) -> str:
    """A Markdown table: set, item, images, found, RMS px, reference, status; then notes and missing sets."""
    head = ["set", "item", "images", "found", "RMS px", "reference", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        status = "" if r.ok is None else ("ok" if r.ok else "MISSED")
        lines.append("| " + " | ".join([r.set, r.item, str(r.images), r.found, r.rms, r.reference, status]) + " |")
    notes = [f"- {r.set} {r.item}: {r.note}" for r in rows if r.note]
    if notes:
        lines += ["", "Notes:", *notes]
    if missing:
        lines += ["", "Sets not found: " + ", ".join(missing)]
    return "\n".join(lines)
