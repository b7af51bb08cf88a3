"""Show whether a rig calibration is good: plots (PNG) and plain-words warnings (``rgbt report``).

Everything is read from the calibration file that ``rgbt calibrate`` wrote (its ``errors`` and
``sample_pair``), so a report can be made later, on another machine, without the images (except the
overlay, which needs the sample pair's two images).

Plots (matplotlib, the optional ``plots`` extra, through ``rgbt.utils.optional_import``; imported only when
a plot is drawn):

- ``errors_scatter.png``: registration error x vs y (thermal pixels) of every point of the held-out
  pairs, one panel per homography (and per check scene set).
- ``errors_by_distance.png``, ``per_view_rms.png``, ``coverage.png``: drawn by ``rgbt.report_plots``
  (distance on a linear axis with the check scenes, outlier views flagged, points per cell as a heat map).
- ``overlay.png``: the sample pair's RGB warped into the thermal frame, as a checkerboard and as an
  edge blend (``cv2.remap``; the per-sample torch warp lives in ``rgbt.warp``).
- ``report.txt``: the quality verdict (rig and each camera, with its evidence), the summary table, the cameras'
  intrinsics and the warnings.

The per-point errors the scatter plot draws live in ``calibration.errors.json`` beside the calibration
(``rgbt.sidecar``); without it the plots draw from what ``calibration.json`` holds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.calibration import RigCalibration, homography_from_extrinsics, load_calibration
from rgbt.errors import CalibrationError, PlotDependencyError
from rgbt.intrinsics.quality import calibration_quality, format_quality
from rgbt.io import ImageReadError, read_image
from rgbt.report_plots import (
    OUTLIER_FACTOR,
    intrinsics_lines,
    outlier_views,
    plot_by_distance,
    plot_coverage,
    plot_per_view,
)
from rgbt.report_plots import figure as _figure
from rgbt.rig import format_summary
from rgbt.sidecar import with_full_errors
from rgbt.utils import optional_import, to_uint8

__all__ = [
    "PlotDependencyError",
    "report_warnings",
    "plane_homography",
    "warp_rgb_to_thermal",
    "undistort_thermal",
    "overlay_checkerboard",
    "overlay_edges",
    "write_report",
]

# Below these the evidence is thin; the numbers come from common calibration practice (Kalibr,
# OpenCV docs: 10-20 views), not from a measurement of this project.
MIN_PAIRS = 8
MIN_VIEWS = 10
MIN_COVERAGE = 0.5
PARALLAX_WARN_PX = 1.0

_HOMOGRAPHY_LABELS = {
    "homography": "homography (extrinsics, working distance)",
    "homography_paper": "homography_paper (paper eq. 18)",
    "board_plane": "extrinsics, each board's own plane",
}


_PLOTS = "the calibration report draws its plots"


# --------------------------------------------------------------------------------------- warnings
def _registration(calib: RigCalibration, name: str) -> dict[str, Any]:
    return ((calib.errors or {}).get("registration") or {}).get(name) or {}


def report_warnings(calib: RigCalibration) -> list[str]:
    """Plain-words warnings about what makes this calibration weak (empty when nothing stands out)."""
    err = calib.errors or {}
    out: list[str] = []
    quality = (calib.extra or {}).get("quality")
    if isinstance(quality, dict) and quality.get("status") in ("poor", "failed"):
        forced = " (written with --force)" if quality.get("forced") else ""
        out.append(f"The quality check says {quality['status']}{forced}: " + "; ".join(quality.get("reasons") or [])
                   + ".")
    ext = err.get("extrinsics") or {}
    n_pairs = len(ext.get("inlier_pairs") or [])
    if calib.extrinsics is None:
        out.append("This calibration has no extrinsics (R, t): its homography holds for one distance only "
                   "and cannot be rebuilt for another. Re-run 'rgbt calibrate' with board pairs.")
    elif n_pairs and n_pairs < MIN_PAIRS:
        out.append(f"Only {n_pairs} image pairs were used for the rig pose; take {MIN_PAIRS * 2} or more with "
                   "the board at different positions, tilts and distances for a dependable result.")
    for cam_name in ("rgb", "thermal"):
        cam = getattr(calib, cam_name)
        ev = err.get(cam_name) or {}
        n_views = cam.views_used if cam.views_used is not None else len(ev.get("per_view") or [])
        label = "RGB" if cam_name == "rgb" else "thermal"
        if n_views and n_views < MIN_VIEWS:
            out.append(f"The {label} camera was calibrated from only {n_views} views; {MIN_VIEWS}-20 views "
                       "spread over the whole frame give a much steadier lens model.")
        cov = (ev.get("coverage") or {}).get("fraction")
        if cov is None:
            cov = (cam.extra.get("coverage") or {}).get("fraction") if isinstance(cam.extra, dict) else None
        if cov is not None and cov < MIN_COVERAGE:
            out.append(f"The board's points cover only {cov:.0%} of the {label} image (cells of an 8x6 grid): "
                       "the lens distortion near the empty parts is extrapolated. Add views with the board "
                       "near the edges and corners of the frame.")
        if cam.rms_px is not None and cam.rms_px > 1.0:
            out.append(f"The {label} camera's reprojection RMS is {cam.rms_px:.2f} px (a good calibration is "
                       "well under 1 px): check for blur, a bent board or a wrong board file.")
        bad = outlier_views(calib, cam_name)  # the one rule, also the per-view plot's red bars
        if bad:
            items = ", ".join(f"{v} {r:.3f} px, {ratio:.1f}x" for v, r, ratio in bad[:5])
            out.append(f"{len(bad)} {label} view(s) fit much worse than the rest (over {OUTLIER_FACTOR:g}x the "
                       f"median per-view RMS: {items}{', ...' if len(bad) > 5 else ''}): look at them for blur "
                       "or a misdetected tag.")
    rejected = ext.get("rejected_pairs") or {}
    if rejected:
        items = ", ".join(f"{k} ({v:.1f} px)" for k, v in list(rejected.items())[:5])
        out.append(f"{len(rejected)} image pair(s) disagreed with the others and were left out of the rig pose: "
                   f"{items}. Usually the two pictures were not taken at the same moment, or were paired "
                   "wrongly.")
    if err.get("evaluated_on", "").startswith("fitted"):
        out.append("No pairs were held out, so the errors below are measured on the pairs the fit used and are "
                   "optimistic. Use --holdout 0.25 (the default) with enough pairs.")
    bp = _registration(calib, "board_plane").get("overall") or {}
    if bp.get("rms") is not None and bp["rms"] > 1.0:
        out.append(f"The rig pose predicts the held-out boards with {bp['rms']:.2f} thermal px RMS (a good rig "
                   "is under ~0.5 px): the extrinsics are poor. Check the pairing and the two cameras' "
                   "calibrations.")
    # Parallax between the board's distance and the working distance.
    bd = err.get("board_distance_m") or {}
    if calib.extrinsics is not None and bd.get("median"):
        d_b = float(bd["median"])
        d_w = calib.homography.distance_m if calib.homography is not None else None
        inv_w = 0.0 if d_w is None or not math.isfinite(d_w) else 1.0 / d_w
        f_t = float(calib.thermal.K[0, 0])
        shift = f_t * calib.extrinsics.baseline_m * abs(1.0 / d_b - inv_w)
        if shift > PARALLAX_WARN_PX:
            where = "infinity" if d_w is None else f"{d_w:g} m"
            out.append(
                f"Parallax: the board was about {d_b:.1f} m from the rig, but the working distance is {where}. "
                f"With a {calib.extrinsics.baseline_m * 1000:.0f} mm baseline the two planes differ by about "
                f"{shift:.1f} thermal px. A homography fitted directly to the board's points would be off by "
                "about that much at the working distance; rgbt's default homography is built from R, t for the "
                "working distance instead. For the same reason the board-scene errors of 'homography' include "
                "this parallax: judge the rig by the 'each board's own plane' row, or by far check scenes.")
    chk = err.get("checks") or {}
    ch = ((chk.get("homography") or {}).get("overall") or {}).get("rms")
    if ch is not None and ch > 1.0:
        out.append(f"On the check scenes the default homography is off by {ch:.2f} thermal px RMS: if they are "
                   "much nearer or farther than the working distance, pass --distance-m for them.")
    return out


# --------------------------------------------------------------------------------------- warping
def _grid(w: int, h: int) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def undistort_thermal(calib: RigCalibration, thermal: np.ndarray) -> np.ndarray:
    """The thermal image resampled into its undistorted frame (same size and camera matrix)."""
    w, h = calib.thermal.image_size
    src = calib.thermal.distort_points(_grid(w, h)).astype(np.float32).reshape(h, w, 2)
    return cv2.remap(thermal, src[..., 0], src[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def plane_homography(calib: RigCalibration, normal: np.ndarray, distance_m: float) -> np.ndarray:
    """RGB→thermal homography (3, 3) of the plane ``n·X_rgb = d`` (any orientation): ``K_t (R + t nᵀ/d) K_rgb⁻¹``.

    :func:`rgbt.calibration.homography_from_extrinsics` with the calibration's cameras and extrinsics.

    Raises:
        CalibrationError: the calibration has no extrinsics.
    """
    if calib.extrinsics is None:
        raise CalibrationError("a plane's homography needs the calibration's extrinsics")
    return homography_from_extrinsics(calib.rgb.K, calib.thermal.K, calib.extrinsics.R, calib.extrinsics.t_m,
                                      float(distance_m), normal=normal)


def warp_rgb_to_thermal(calib: RigCalibration, rgb: np.ndarray, distance_m: float | None = None,
                        H: np.ndarray | None = None) -> np.ndarray:
    """The RGB image in the undistorted thermal frame: output pixel → H⁻¹ → undistorted RGB → distorted RGB.

    ``H`` defaults to ``calib.homography_for(distance_m)``. ``rgb`` may be a reduced-size decode of the RGB
    image (e.g. 1/4): the map is scaled to it.
    """
    w, h = calib.thermal.image_size
    H = calib.homography_for(distance_m) if H is None else np.asarray(H, dtype=np.float64)
    g = _grid(w, h)
    q = np.c_[g, np.ones(len(g))] @ np.linalg.inv(H).T
    und = q[:, :2] / q[:, 2:3]
    src = calib.rgb.distort_points(und)
    W, Hh = calib.rgb.image_size
    sx, sy = rgb.shape[1] / W, rgb.shape[0] / Hh
    mx = ((src[:, 0] + 0.5) * sx - 0.5).astype(np.float32).reshape(h, w)
    my = ((src[:, 1] + 0.5) * sy - 0.5).astype(np.float32).reshape(h, w)
    return cv2.remap(rgb, mx, my, cv2.INTER_AREA if sx < 0.5 else cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def _to_u8(img: np.ndarray) -> np.ndarray:
    """uint8 images as they are; anything else stretched from its 1st to its 99th percentile."""
    return img if img.dtype == np.uint8 else to_uint8(img, 1, 99)


def _rgb3(img: np.ndarray) -> np.ndarray:
    img = _to_u8(img)
    return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img


def overlay_checkerboard(rgb_warped: np.ndarray, thermal_und: np.ndarray, tile: int = 32) -> np.ndarray:
    """Alternate tiles of the warped RGB and the (false-colour) thermal image: edges must run on across tiles."""
    t = _to_u8(thermal_und if thermal_und.ndim == 2 else cv2.cvtColor(thermal_und, cv2.COLOR_RGB2GRAY))
    tc = cv2.cvtColor(cv2.applyColorMap(t, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    r = _rgb3(rgb_warped)
    h, w = t.shape
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((yy // tile + xx // tile) % 2 == 0)[..., None]
    return np.where(mask, r, tc)


def overlay_edges(rgb_warped: np.ndarray, thermal_und: np.ndarray) -> np.ndarray:
    """The thermal image in grey with the warped RGB's edges in green and the thermal edges in magenta."""
    t = _to_u8(thermal_und if thermal_und.ndim == 2 else cv2.cvtColor(thermal_und, cv2.COLOR_RGB2GRAY))
    g = cv2.cvtColor(_rgb3(rgb_warped), cv2.COLOR_RGB2GRAY)
    e_rgb = cv2.Canny(cv2.GaussianBlur(g, (0, 0), 1.0), 40, 120) > 0
    e_t = cv2.Canny(cv2.GaussianBlur(t, (0, 0), 1.0), 20, 60) > 0
    out = np.repeat((t // 2)[..., None], 3, axis=2)
    out[e_t] = (255, 0, 255)
    out[e_rgb] = (0, 255, 0)
    out[e_rgb & e_t] = (255, 255, 255)
    return out


# ----------------------------------------------------------------------------------------- plots
def _scatter_panels(calib: RigCalibration) -> list[tuple[str, dict[str, Any]]]:
    err = calib.errors or {}
    panels = []
    on = err.get("evaluated_on", "pairs")
    for key, label in _HOMOGRAPHY_LABELS.items():
        r = _registration(calib, key)
        if r.get("dx"):
            panels.append((f"{label}\nboard scenes, {on}", r))
    chk = err.get("checks") or {}
    for key in ("homography", "homography_paper"):
        r = chk.get(key) or {}
        if r.get("dx"):
            panels.append((f"{_HOMOGRAPHY_LABELS[key]}\ncheck scenes", r))
    return panels


def _plot_scatter(calib: RigCalibration, path: Path) -> Path | None:
    panels = _scatter_panels(calib)
    if not panels:
        return None
    n = len(panels)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = _figure(figsize=(4.6 * cols, 4.4 * rows), layout="constrained")
    for i, (title, r) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        dx, dy = np.asarray(r["dx"]), np.asarray(r["dy"])
        o = r["overall"]
        ax.scatter(dx, dy, s=4, alpha=0.5, lw=0)
        lim = max(1.5, float(np.percentile(np.abs(np.concatenate([dx, dy])), 99.5)) * 1.1)
        ax.add_patch(_circle(1.0))
        ax.axhline(0, color="0.7", lw=0.5)
        ax.axvline(0, color="0.7", lw=0.5)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(lim, -lim)  # image y points down
        ax.set_aspect("equal")
        ax.set_xlabel("x error (thermal px)")
        ax.set_ylabel("y error (thermal px)")
        ax.set_title(f"{title}\nRMS x {o['rms_x']:.2f}, y {o['rms_y']:.2f}, total {o['rms']:.2f} px "
                     f"({o['n_points']} pts)", fontsize=8)
    fig.suptitle("Registration error: RGB point → undistort → H → distort vs thermal point (circle: 1 px)",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def _circle(radius: float) -> Any:
    patches = optional_import("matplotlib.patches", _PLOTS)
    return patches.Circle((0, 0), radius, fill=False, color="tab:red", lw=0.8, ls="--")


def _plot_overlay(calib: RigCalibration, path: Path, rgb_path: str | Path | None,
                  thermal_path: str | Path | None) -> tuple[Path | None, str | None]:
    sample = calib.extra.get("sample_pair") or {}
    rgb_path = rgb_path or sample.get("rgb")
    thermal_path = thermal_path or sample.get("thermal")
    if not rgb_path or not thermal_path:
        return None, "no sample pair is recorded in the calibration file, so no overlay was drawn"
    try:
        rgb = read_image(rgb_path, color=True)
        th = read_image(thermal_path)
    except ImageReadError as e:
        return None, f"overlay skipped: {e}"
    d = calib.homography.distance_m if calib.homography is not None else None
    H = None
    how = f"homography for {'infinity' if d is None else f'{d:g} m'}"
    explicit = rgb_path != sample.get("rgb")
    if not explicit and sample.get("plane_normal") is not None and calib.extrinsics is not None:
        H = plane_homography(calib, np.asarray(sample["plane_normal"]), float(sample["plane_distance_m"]))
        how = f"homography of this board's own plane ({float(sample['plane_distance_m']):.2f} m, from R, t)"
    warped = warp_rgb_to_thermal(calib, rgb, H=H)
    th_u = undistort_thermal(calib, th)
    fig = _figure(figsize=(12, 5.2), layout="constrained")
    for i, (img, title) in enumerate([
            (overlay_checkerboard(warped, th_u), "checkerboard: RGB tiles / thermal tiles (false colour)"),
            (overlay_edges(warped, th_u), "edges: RGB green, thermal magenta, both white")]):
        ax = fig.add_subplot(1, 2, i + 1)
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{Path(rgb_path).name} warped onto {Path(thermal_path).name} (undistorted thermal frame, "
                 f"{how})", fontsize=9)
    fig.savefig(path, dpi=110)
    return path, None


def write_report(calibration: str | Path | RigCalibration, out_dir: str | Path, *,
                 rgb_image: str | Path | None = None, thermal_image: str | Path | None = None) -> list[Path]:
    """Write the report's PNG plots and ``report.txt`` into ``out_dir``; returns the files written.

    Args:
        calibration: a calibration file (or a loaded ``RigCalibration``).
        rgb_image, thermal_image: a pair for the overlay (default: the sample pair recorded in the file).

    Raises:
        CalibrationError: the calibration file cannot be read.
        PlotDependencyError: matplotlib is missing.
    """
    calib = with_full_errors(load_calibration(calibration))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    notes: list[str] = []
    for fn, name in ((_plot_scatter, "errors_scatter.png"), (plot_by_distance, "errors_by_distance.png"),
                     (plot_per_view, "per_view_rms.png"), (plot_coverage, "coverage.png")):
        p = fn(calib, out / name)
        if p is not None:
            written.append(p)
    p, note = _plot_overlay(calib, out / "overlay.png", rgb_image, thermal_image)
    if p is not None:
        written.append(p)
    if note:
        notes.append(note)
    warnings = report_warnings(calib)
    text = [f"rgbt calibration report: {calib.source or 'calibration'}", ""]
    records = calibration_quality(calib)
    for key in ("rig", "rgb", "thermal"):
        if key in records or key == "rig":
            text += format_quality(records.get(key), "" if key == "rig" else f"the {key} camera")
    text += ["", format_summary(calib), "", *intrinsics_lines(calib), ""]
    text += ["warnings:", *[f"- {w}" for w in warnings]] if warnings else ["no warnings"]
    if notes:
        text += ["", *notes]
    txt = out / "report.txt"
    txt.write_text("\n".join(text) + "\n")
    written.append(txt)
    return written
