"""The report's pictures that judge the rig, and the intrinsics table of ``report.txt``.

- ``errors_by_distance.png``: per-pair RMS of each homography against the scene's distance on linear axes,
  the held-out boards and the far check scenes together, with the parallax the working-distance
  homography must show at each distance (``f_t · baseline · |1/d − 1/d_w|``).
- ``coverage.png``: per camera, a heat map of the board points per cell of the 8x6 grid, each cell's count
  written in it; empty cells are red and hatched.
- ``per_view_rms.png``: each camera's reprojection RMS per view; a view above 3x the median
  (:func:`outlier_views`) is red and named.

Every function takes a ``RigCalibration`` whose ``errors`` are the full ones (``rgbt.sidecar.with_full_errors``);
with the compact ``errors`` of ``calibration.json`` alone the plots still draw from what is there.
Matplotlib is the optional ``plots`` extra, imported only when a plot is drawn.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.calibration import RigCalibration
from rgbt.utils import optional_import

__all__ = [
    "OUTLIER_FACTOR",
    "figure",
    "intrinsics_lines",
    "outlier_views",
    "per_view",
    "plot_by_distance",
    "plot_coverage",
    "plot_per_view",
]

_PLOTS = "the calibration report draws its plots"
OUTLIER_FACTOR = 3.0
_CAMERA_LABEL = {"rgb": "RGB", "thermal": "thermal"}


def figure(*args: Any, **kwargs: Any) -> Any:
    """A matplotlib ``Figure`` with its own Agg canvas (no pyplot global state); ``PlotDependencyError`` when
    matplotlib is not installed."""
    mfigure = optional_import("matplotlib.figure", _PLOTS)
    backend_agg = optional_import("matplotlib.backends.backend_agg", _PLOTS)
    fig = mfigure.Figure(*args, **kwargs)
    backend_agg.FigureCanvasAgg(fig)  # attaches itself
    return fig


# ------------------------------------------------------------------------------------------ per view
def per_view(calib: RigCalibration, cam: str) -> list[tuple[str, float]]:
    """(view name, reprojection RMS px) of every view of camera ``cam`` (``"rgb"`` or ``"thermal"``)."""
    ev = (calib.errors or {}).get(cam) or {}
    views = [(v["view"], float(v["rms_px"])) for v in ev.get("per_view") or [] if v.get("rms_px") is not None]
    if views:
        return views
    extra = getattr(calib, cam).extra or {}
    rms, paths = extra.get("per_view_rms_px") or [], extra.get("view_paths") or []
    return [(Path(p).stem if p else f"view {i}", float(r)) for i, (p, r) in enumerate(zip(paths, rms, strict=False))]


def outlier_views(calib: RigCalibration, cam: str, factor: float = OUTLIER_FACTOR) -> list[tuple[str, float, float]]:
    """Views of ``cam`` whose reprojection RMS is above ``factor`` x the median per-view RMS:
    ``(view, rms_px, rms / median)``, worst first (none with fewer than 4 views)."""
    views = per_view(calib, cam)
    if len(views) < 4:
        return []
    med = float(np.median([r for _, r in views]))
    if med <= 0:
        return []
    bad = [(v, r, r / med) for v, r in views if r > factor * med]
    return sorted(bad, key=lambda b: -b[1])


def plot_per_view(calib: RigCalibration, path: Path) -> Path | None:
    """``per_view_rms.png``: bars per view and camera; outliers (> 3x median) red and named."""
    data = {c: per_view(calib, c) for c in ("rgb", "thermal")}
    if not any(data.values()):
        return None
    fig = figure(figsize=(max(7.0, 0.22 * max(len(v) for v in data.values()) + 2), 6), layout="constrained")
    for i, cam in enumerate(("rgb", "thermal")):
        ax = fig.add_subplot(2, 1, i + 1)
        views = data[cam]
        if not views:
            ax.set_axis_off()
            ax.set_title(f"{cam}: no per-view data")
            continue
        names, vals = zip(*views, strict=True)
        med = float(np.median(vals))
        bad = {v for v, _, _ in outlier_views(calib, cam)}
        base = "tab:blue" if cam == "rgb" else "tab:orange"
        ax.bar(range(len(vals)), vals, color=["tab:red" if n in bad else base for n in names])
        ax.axhline(med, color="k", lw=0.8, ls="--", label=f"median {med:.3f} px")
        if len(vals) >= 4:
            ax.axhline(OUTLIER_FACTOR * med, color="tab:red", lw=0.8, ls=":",
                       label=f"{OUTLIER_FACTOR:g}x median: outlier above")
        for k, (n, v) in enumerate(views):
            if n in bad:
                ax.annotate(f"{n}\n{v / med:.1f}x", (k, v), ha="center", va="bottom", fontsize=7, color="tab:red")
        ax.set_xticks(range(len(vals)))
        ax.set_xticklabels(names, rotation=90, fontsize=6)
        ax.set_ylabel("reprojection RMS (px)")
        ax.set_ylim(0, max(vals) * 1.3)
        ax.legend(fontsize=8)
        flag = f"; {len(bad)} outlier view(s) in red" if bad else "; no outlier views"
        ax.set_title(f"{_CAMERA_LABEL[cam]} camera: reprojection RMS per view (intrinsics fixed, board pose "
                     f"refitted){flag}", fontsize=9)
    fig.savefig(path, dpi=110)
    return path


# ------------------------------------------------------------------------------------------ coverage
def plot_coverage(calib: RigCalibration, path: Path) -> Path | None:
    """``coverage.png``: board points per grid cell of each camera's image, counts written, empty cells red."""
    err = calib.errors or {}
    if not any((err.get(c) or {}).get("coverage") for c in ("rgb", "thermal")):
        return None
    colors = optional_import("matplotlib.colors", _PLOTS)
    fig = figure(figsize=(11, 4.8), layout="constrained")
    for i, cam in enumerate(("rgb", "thermal")):
        ax = fig.add_subplot(1, 2, i + 1)
        cov = (err.get(cam) or {}).get("coverage") or {}
        w, h = getattr(calib, cam).image_size
        if not cov.get("counts"):
            ax.set_axis_off()
            ax.set_title(f"{_CAMERA_LABEL[cam]} {w}x{h}: no coverage recorded", fontsize=9)
            continue
        counts = np.asarray(cov["counts"], dtype=float)
        rows, cols = counts.shape
        shown = np.ma.masked_equal(counts, 0)
        vmax = max(float(counts.max()), 1.0)
        img = ax.imshow(shown, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="viridis",
                        norm=colors.Normalize(vmin=0, vmax=vmax), interpolation="nearest")
        cw, ch = w / cols, h / rows
        for r in range(rows):
            for c in range(cols):
                n = int(counts[r, c])
                x0, y0 = c * cw - 0.5, r * ch - 0.5
                if n == 0:
                    ax.add_patch(_rect(x0, y0, cw, ch))
                ax.text(x0 + cw / 2, y0 + ch / 2, str(n), ha="center", va="center", fontsize=7,
                        color="white" if n == 0 or n < 0.6 * vmax else "black", fontweight="bold" if n == 0 else None)
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_aspect("equal")
        empty = int((counts == 0).sum())
        frac = cov.get("fraction")
        head = f"{_CAMERA_LABEL[cam]} {w}x{h}"
        ax.set_title(f"{head}: {frac:.0%} of cells hold points, {empty} empty" if frac is not None else head,
                     fontsize=9)
        fig.colorbar(img, ax=ax, shrink=0.8, label="board points per cell")
    fig.suptitle("Board coverage: points detected per cell of an 8x6 grid (red, hatched: no points, the lens "
                 "model is extrapolated there)", fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def _rect(x: float, y: float, w: float, h: float) -> Any:
    patches = optional_import("matplotlib.patches", _PLOTS)
    return patches.Rectangle((x, y), w, h, facecolor="tab:red", edgecolor="white", hatch="//", lw=0.5)


# ------------------------------------------------------------------------------------------ distance
def _per_pair(section: dict[str, Any], dist: dict[str, Any]) -> np.ndarray:
    pts = [(float(dist[p["pair"]]), float(p["rms"])) for p in section.get("per_pair") or []
           if p.get("n_points") and dist.get(p["pair"]) is not None]
    return np.array(pts, dtype=float).reshape(-1, 2)


def _distance_series(calib: RigCalibration) -> list[tuple[str, str, np.ndarray, str]]:
    """(label, colour, (N, 2) distance/RMS, marker) per homography and scene kind."""
    err = calib.errors or {}
    reg = err.get("registration") or {}
    chk = err.get("checks") or {}
    board_d = err.get("pair_distance_m") or {}
    check_d = {k: v.get("distance_m") for k, v in ((calib.extra.get("evidence") or {}).get("checks") or {}).items()}
    d_w = calib.homography.distance_m if calib.homography is not None else None
    where = "infinity" if d_w is None else f"{d_w:g} m"
    out = []
    for key, label, colour in (("homography", f"H({where}) from R, t", "tab:blue"),
                               ("homography_paper", "paper's H_G", "tab:orange"),
                               ("board_plane", "each board's own plane (R, t)", "tab:green")):
        out.append((f"{label}: held-out boards", colour, _per_pair(reg.get(key) or {}, board_d), "o"))
        if key in chk:
            out.append((f"{label}: check scenes", colour, _per_pair(chk.get(key) or {}, check_d), "s"))
    return [s for s in out if len(s[2])]


def plot_by_distance(calib: RigCalibration, path: Path) -> Path | None:
    """``errors_by_distance.png``: per-pair RMS vs distance (linear), boards and check scenes, with the parallax
    the working-distance homography predicts."""
    fig = _distance_figure(calib)
    if fig is None:
        return None
    fig.savefig(path, dpi=110)
    return path


def _distance_figure(calib: RigCalibration) -> Any:
    series = _distance_series(calib)
    if not series:
        return None
    fig = figure(figsize=(8, 4.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for label, colour, pts, marker in series:
        ax.plot(pts[:, 0], pts[:, 1], marker, ms=6 if marker == "s" else 5, color=colour, label=label,
                mfc="none" if marker == "s" else colour)
    xmax = max(float(pts[:, 0].max()) for _, _, pts, _ in series) * 1.08
    if calib.extrinsics is not None:
        d_w = calib.homography.distance_m if calib.homography is not None else None
        inv_w = 0.0 if d_w is None or not math.isfinite(d_w) else 1.0 / d_w
        d = np.linspace(max(0.5, 0.8 * min(float(p[:, 0].min()) for _, _, p, _ in series)), xmax, 400)
        shift = float(calib.thermal.K[0, 0]) * calib.extrinsics.baseline_m * np.abs(1.0 / d - inv_w)
        ax.plot(d, shift, "--", color="tab:blue", lw=0.9, alpha=0.7,
                label=f"parallax of H({'inf' if d_w is None else f'{d_w:g} m'}) expected at each distance")
        if d_w is not None:
            ax.axvline(d_w, color="0.5", lw=0.8, ls=":", label=f"working distance {d_w:g} m")
    ymax = max(float(pts[:, 1].max()) for _, _, pts, _ in series)
    ax.set_xlim(0, xmax)
    ax.set_ylim(0, ymax * 1.15 + 0.05)
    ax.set_xlabel("distance from the rig (m)")
    ax.set_ylabel("per-pair RMS (thermal px)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    n_chk = len((calib.errors or {}).get("checks", {}).get("pairs") or [])
    missing = ("" if not n_chk or any("check scenes" in s[0] for s in series)
               else "; check scenes not drawn: their distances are not recorded (no calibration.errors.json)")
    ax.set_title(f"Registration error per pair vs distance (boards: {(calib.errors or {}).get('evaluated_on', 'pairs')}"
                 f", filled; check scenes: open squares){missing}", fontsize=9)
    return fig


# ------------------------------------------------------------------------------------------ intrinsics
def _sig(cam: Any, key: str) -> str:
    v = (cam.extra or {}).get(key)
    return f" ± {v:.3f}" if isinstance(v, (int, float)) else ""


def intrinsics_lines(calib: RigCalibration) -> list[str]:
    """``report.txt``'s camera block: fx, fy, cx, cy (± one sigma), distortion, RMS and views per camera, and
    the outlier views (above 3x the median per-view RMS)."""
    lines = ["cameras (pixels; ± one sigma where the calibration recorded it):"]
    for name in ("rgb", "thermal"):
        cam = getattr(calib, name)
        K = cam.K
        w, h = cam.image_size
        rms = f"{cam.rms_px:.3f} px" if cam.rms_px is not None else "n/a"
        views = f", {cam.views_used} views" if cam.views_used is not None else ""
        lines.append(f"  {_CAMERA_LABEL[name]}: {cam.model}, {w}x{h}, reprojection RMS {rms}{views}")
        lines.append(f"    fx {K[0, 0]:.3f}{_sig(cam, 'std_fx')}   fy {K[1, 1]:.3f}{_sig(cam, 'std_fy')}   "
                     f"cx {K[0, 2]:.3f}{_sig(cam, 'std_cx')}   cy {K[1, 2]:.3f}{_sig(cam, 'std_cy')}")
        names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6") if cam.model != "fisheye" else ("k1", "k2", "k3", "k4")
        dist = "  ".join(f"{n} {v:+.5f}" for n, v in zip(names, cam.dist_coeffs, strict=False))
        lines.append(f"    distortion: {dist}")
        for v, r, ratio in outlier_views(calib, name):
            lines.append(f"    outlier view: {v} {r:.3f} px ({ratio:.1f}x the median per-view RMS)")
    return lines
