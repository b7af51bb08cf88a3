"""The quality verdict: ``good`` / ``poor`` / ``failed`` from evidence, with the most likely cause in plain words.

One camera (:func:`judge_camera`, run by ``calibrate_camera``): the fit's RMS and worst view, the focal
length's sigma, the focal length and principal point against the image, the spread of board poses,
coverage, cross-validation over views, the residuals' growth towards the image edge, mirrored views, and
what the detections say against the board file (``mismatch``). The rig (:func:`rig_verdict`, run by
``rgbt.pipeline``): the worst of its cameras, the held-out board-plane registration and the extrinsics'
inlier pairs.

Every threshold is relative (to the image diagonal, the fit's own RMS, the parameters' own sigmas) or
physical (a pinhole lens cannot see 180°); none is tuned to one data set. Pixel thresholds grow with the
image diagonal beyond about 2000 px, where detection errors grow with the pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rgbt.intrinsics.evidence import (
    circle_centre_bias,
    cross_validate,
    pose_spread,
    radial_trend,
    relabelled_pairs,
    seen_from_behind,
)
from rgbt.intrinsics.fit import _Fit
from rgbt.intrinsics.mismatch import find_board_mismatch, point_grid_hint
from rgbt.intrinsics.quality import Verdict
from rgbt.intrinsics.result import Coverage, ViewReport
from rgbt.intrinsics.views import _View
from rgbt.utils.residuals import rms as _rms

__all__ = ["THRESHOLDS", "judge_camera", "rig_verdict"]

THRESHOLDS: dict[str, float] = {
    # reprojection RMS: max(px, fraction of the image diagonal)
    "rms_failed_px": 2.0, "rms_failed_diag": 1.0e-3, "rms_poor_px": 1.0, "rms_poor_diag": 5.0e-4,
    # one sigma of the focal length, relative to it
    "focal_sigma_failed": 0.05, "focal_sigma_poor": 0.01,
    # focal length / image width: below 0.1 a pinhole sees > 157° (no real lens); above 100 < 0.6°
    "focal_min_width": 0.1, "focal_max_width": 100.0,
    # |fx / fy - 1|: square pixels are 1 within a fraction of a percent
    "aspect_poor": 0.1, "aspect_failed": 0.5,
    # principal point farther from the image centre than this fraction of the width / height
    "principal_point_poor": 0.2,
    # held-out views: RMS ratio to the fit's RMS, and an absolute floor max(px, fraction of the diagonal)
    "cv_ratio_failed": 3.0, "cv_floor_failed_px": 0.5, "cv_floor_failed_diag": 2.5e-4,
    "cv_ratio_poor": 2.0, "cv_floor_poor_px": 0.3, "cv_floor_poor_diag": 1.5e-4,
    # board normals all within this angle of each other: (nearly) parallel boards
    "normal_spread_poor_deg": 8.0,
    # fraction of the coverage grid's cells reached; frame corners reached
    "coverage_poor": 0.35, "corners_poor": 1,
    # share of the usable views rejected as outliers
    "rejected_poor": 1 / 3,
    # circle grids: RMS of the centroid bias (projected circle's centroid - its centre's projection) above
    # max(this, the fit's RMS): the bias is larger than the noise the fit explains
    "circle_bias_px": 0.1,
    # residuals of the outer half of the frame against the inner half
    "radial_ratio": 2.0, "radial_outer_px": 0.3,
    # rig: held-out board-plane registration RMS, thermal px: max(px, fraction of the thermal diagonal)
    "rig_failed_px": 3.0, "rig_failed_diag": 4.0e-3, "rig_poor_px": 1.0, "rig_poor_diag": 1.5e-3,
    # rig: share of the fitted pairs the extrinsics rejected
    "rig_rejected_poor": 0.25, "rig_rejected_failed": 0.5,
}

_LEVEL = {"note": 0, "poor": 1, "failed": 2}
_CAUSE_RANK = ("board_mismatch", "orientation", "rig_orientation", "rig_pairs", "circle_bias", "lens_model",
               "similar_views", "coverage", "point_grid")
# which causes can explain which symptom (the most likely cause is named first)
_EXPLAINS = {
    "rms": {"board_mismatch", "orientation", "circle_bias", "lens_model", "point_grid"},
    "cross_validation": {"board_mismatch", "circle_bias", "lens_model", "similar_views", "coverage", "point_grid"},
    "focal_sigma": {"similar_views", "coverage", "board_mismatch"},
    "principal_point": {"similar_views", "coverage", "board_mismatch", "circle_bias"},
    "focal_length": {"board_mismatch", "similar_views", "point_grid"},
    "aspect": {"board_mismatch", "similar_views"},
    "rejected_views": {"board_mismatch", "orientation", "point_grid"},
    "camera": set(),
    "rig_registration": {"rig_pairs", "rig_orientation"},
}


@dataclass
class _Finding:
    code: str
    level: str  # "failed", "poor" or "note" (a possible cause that alone does not lower the status)
    text: str
    cause: bool


def _label(path: str) -> str:
    return Path(path).name or path


def _diag(size: tuple[int, int]) -> float:
    return math.hypot(*size)


def _px(name: str, size: tuple[int, int]) -> float:
    """A pixel threshold: max(``<name>_px``, ``<name>_diag`` x the image diagonal)."""
    return max(THRESHOLDS[f"{name}_px"], THRESHOLDS[f"{name}_diag"] * _diag(size))


def _assemble(findings: list[_Finding], evidence: dict[str, Any]) -> Verdict:
    """Status = the worst level; reasons: the causes that explain the worst symptom first, then the symptoms
    (worst first), then the other causes. Notes only appear next to a poor or failed status."""
    worst = max((_LEVEL[f.level] for f in findings), default=0)
    status = ("good", "poor", "failed")[worst]
    if worst == 0:
        return Verdict("good", [], evidence, [])
    symptoms = sorted((f for f in findings if not f.cause and f.level != "note"), key=lambda f: -_LEVEL[f.level])
    causes = sorted((f for f in findings if f.cause), key=lambda f: (-_LEVEL[f.level], _CAUSE_RANK.index(f.code)))
    top = symptoms[0].code if symptoms else None
    explain = _EXPLAINS.get(top, set()) if top else set()
    first = [c for c in causes if c.code in explain or c.level == "failed"]
    ordered = first + symptoms + [c for c in causes if c not in first]
    return Verdict(status, [f.text for f in ordered], evidence, [f.code for f in ordered])


# ------------------------------------------------------------------------------------------- one camera
def _fit_findings(ev: dict[str, Any], size: tuple[int, int], K: np.ndarray, std: dict[str, Any]) -> list[_Finding]:
    """RMS, focal sigma, focal length, aspect, principal point."""
    T, w, h = THRESHOLDS, size[0], size[1]
    out: list[_Finding] = []
    rms = ev["rms_px"]
    if rms > _px("rms_failed", size):
        out.append(_Finding("rms", "failed", f"the reprojection RMS is {rms:.2f} px (a usable calibration is well "
                            f"under {_px('rms_failed', size):.1f} px)", False))
    elif rms > _px("rms_poor", size):
        out.append(_Finding("rms", "poor", f"the reprojection RMS is {rms:.2f} px (a good calibration is under "
                            f"{_px('rms_poor', size):.1f} px)", False))
    fx, fy = float(K[0, 0]), float(K[1, 1])
    rel = ev["focal_rel_sigma"]
    if not math.isfinite(rel) or rel > T["focal_sigma_failed"]:
        out.append(_Finding("focal_sigma", "failed", f"the focal length is not determined (one sigma ±{rel:.1%})",
                            False))
    elif rel > T["focal_sigma_poor"]:
        out.append(_Finding("focal_sigma", "poor", f"the focal length is uncertain (one sigma ±{rel:.1%})", False))
    f_rel = min(fx, fy) / w
    if not (T["focal_min_width"] <= f_rel and max(fx, fy) / w <= T["focal_max_width"]):
        out.append(_Finding("focal_length", "failed", f"the focal length {fx:.1f} px is implausible for a {w} px wide "
                            f"image ({fx / w:.3g} x the width; no lens gives that)", False))
    aspect = abs(fx / fy - 1) if fy > 0 else math.inf
    if aspect > T["aspect_failed"]:
        out.append(_Finding("aspect", "failed", f"fx {fx:.1f} and fy {fy:.1f} px differ by {aspect:.0%} (pixels are "
                            "square to a fraction of a percent)", False))
    elif aspect > T["aspect_poor"]:
        out.append(_Finding("aspect", "poor", f"fx {fx:.1f} and fy {fy:.1f} px differ by {aspect:.0%}", False))
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0 <= cx <= w - 1 and 0 <= cy <= h - 1):
        out.append(_Finding("principal_point", "failed", f"the principal point ({cx:.1f}, {cy:.1f}) lies outside the "
                            f"{w}x{h} image", False))
    elif max(abs(ev["principal_point_offset"][0]), abs(ev["principal_point_offset"][1])) > T["principal_point_poor"]:
        out.append(_Finding("principal_point", "poor", f"the principal point ({cx:.1f}, {cy:.1f}) is far from the "
                            f"image centre ({(w - 1) / 2:.1f}, {(h - 1) / 2:.1f})", False))
    return out


def _cv_findings(cv: dict[str, Any], rms: float, size: tuple[int, int]) -> list[_Finding]:
    T = THRESHOLDS
    held = cv.get("heldout_rms_px")
    if held is None:
        return []
    ratio = held / max(rms, 1e-12)
    cv["ratio"] = ratio
    worst = f"; worst {_label(cv['worst_view'])} at {cv['worst_view_rms_px']:.3g} px" if cv.get("worst_view") else ""
    text = (f"views held out of the fit are predicted with {held:.3g} px RMS, {ratio:.3g}x the fit's {rms:.3g} px "
            f"({cv['folds']}-fold cross-validation{worst}): the model does not generalise")
    if ratio > T["cv_ratio_failed"] and held > _px("cv_floor_failed", size):
        return [_Finding("cross_validation", "failed", text, False)]
    if ratio > T["cv_ratio_poor"] and held > _px("cv_floor_poor", size):
        return [_Finding("cross_validation", "poor", text, False)]
    return []


def _cause_findings(ev: dict[str, Any], board: Any, model: str, coverage: Coverage,
                    behind: list[str]) -> list[_Finding]:
    """Plain-words causes: mirrored views, distortion-biased circles or a lens model too stiff, parallel
    boards, coverage."""
    T = THRESHOLDS
    out: list[_Finding] = []
    if behind:
        shown = ", ".join(_label(b) for b in behind[:4]) + (f" and {len(behind) - 4} more" if len(behind) > 4 else "")
        out.append(_Finding("orientation", "poor", f"views disagree about the grid's orientation: {len(behind)} "
                            f"view(s) are labelled mirrored (their poses show the board from behind: {shown})", True))
    cb = ev.get("circle_bias") or {}
    if cb and cb["bias_rms_px"] > max(T["circle_bias_px"], ev["rms_px"]):
        out.append(_Finding("circle_bias", "poor", "circle centres are biased by lens distortion: under this lens "
                            f"model the centroid of a projected circle lies up to {cb['bias_max_px']:.2f} px (RMS "
                            f"{cb['bias_rms_px']:.2f} px) from its centre's projection, more than the fit's "
                            f"{ev['rms_px']:.2f} px RMS; the focal length and distortion absorb that bias", True))
    rad = ev.get("radial") or {}
    if rad.get("outer_rms_px") is not None and not any(f.code == "circle_bias" for f in out):
        ratio = rad["outer_rms_px"] / max(rad["inner_rms_px"], 1e-12)
        if ratio > T["radial_ratio"] and rad["outer_rms_px"] > T["radial_outer_px"] and rad["rank_correlation"] > 0.2:
            if getattr(board, "type", "") == "circles":
                out.append(_Finding("circle_bias", "poor", "circle centres are biased by lens distortion: residuals "
                                    f"grow from {rad['inner_rms_px']:.2f} px near the image centre to "
                                    f"{rad['outer_rms_px']:.2f} px towards the edges", True))
            else:
                out.append(_Finding("lens_model", "note", f"residuals grow from {rad['inner_rms_px']:.2f} px near the "
                                    f"image centre to {rad['outer_rms_px']:.2f} px towards the edges: the {model} "
                                    "lens model may not fit the distortion there", True))
    spread = ev.get("normal_spread_deg")
    if spread is not None and spread < T["normal_spread_poor_deg"]:
        out.append(_Finding("similar_views", "poor", f"the views are too similar: every board normal is within "
                            f"{spread:.1f}° of the others, so the focal length is barely observable; tilt the board "
                            "20-45° in different directions", True))
    reached = 4 - len(coverage.missing_corners)
    if coverage.fraction < T["coverage_poor"] or reached < T["corners_poor"]:
        out.append(_Finding("coverage", "poor", f"too few views reach the corners of the frame ({reached} of 4 corners "
                            f"reached, {coverage.fraction:.0%} of the image covered): the distortion there is a guess",
                            True))
    elif coverage.missing_corners:
        out.append(_Finding("coverage", "note", f"too few views reach the corners of the frame (not reached: "
                            f"{', '.join(coverage.missing_corners)})", True))
    return out


def judge_camera(model: str, size: tuple[int, int], board: Any, items: list[Any], views: list[_View],
                 reports: list[ViewReport], fit: _Fit, residuals: list[np.ndarray], rms: float,
                 std: dict[str, Any], coverage: Coverage, folds: int = 5) -> Verdict:
    """The verdict on one camera's calibration (``calibrate_camera`` calls it after solving; it changes nothing).

    Args:
        items: the raw inputs (detections) as given to ``calibrate_camera``, for the board-file check.
        views, fit, residuals: the used views, the final fit and its residuals (same order).
        rms: the fit's RMS over all used points; std: the parameters' sigmas; coverage: of the used points.
        folds: cross-validation folds over views.
    """
    w, h = size
    K = fit.K
    poses = [(cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0], np.asarray(t).reshape(3))
             for r, t in zip(fit.rvecs, fit.tvecs, strict=True)]
    per_view = np.array([_rms(r) for r in residuals])
    n_rej = sum(r.status == "rejected" for r in reports)
    ev: dict[str, Any] = {
        "rms_px": rms, "views_used": len(views), "views_rejected": n_rej,
        "per_view_rms_px": {"median": float(np.median(per_view)), "max": float(per_view.max())},
        "focal_rel_sigma": float(max(std["fx"] / K[0, 0], std["fy"] / K[1, 1])),
        "focal_over_width": float(K[0, 0] / w), "aspect": float(K[0, 0] / K[1, 1]),
        "principal_point_offset": [float((K[0, 2] - (w - 1) / 2) / w), float((K[1, 2] - (h - 1) / 2) / h)],
        "coverage_fraction": coverage.fraction, "corners_reached": 4 - len(coverage.missing_corners),
        "thresholds": {"rms_failed_px": _px("rms_failed", size), "rms_poor_px": _px("rms_poor", size)},
    }
    if model != "fisheye":
        ev["horizontal_fov_deg"] = float(np.degrees(2 * math.atan2(w / 2, K[0, 0])))
    ev.update(pose_spread(views, poses))
    ev["radial"] = radial_trend(views, residuals, size)
    # Circle centres from a detector (centroids, unless it says it corrected them; plain arrays: unknown).
    infos = [i.info for i in items if isinstance(getattr(i, "info", None), dict)]
    if infos and not any(i.get("unbiased_centres") for i in infos):
        cb = circle_centre_bias(board, model, views, poses, K, fit.D, size)
        if cb is not None:
            ev["circle_bias"] = cb
    cv = cross_validate(model, views, fit, size, folds)
    ev["cross_validation"] = cv
    findings = _fit_findings(ev, size, K, std) + _cv_findings(cv, rms, size)
    # A pose seen from behind only says something about the labels when the fit itself is sound.
    behind = seen_from_behind(views, poses) if rms <= _px("rms_failed", size) else []
    findings += _cause_findings(ev, board, model, coverage, behind)
    usable = len(views) + n_rej
    if n_rej and n_rej >= max(2, THRESHOLDS["rejected_poor"] * usable):
        findings.append(_Finding("rejected_views", "poor", f"{n_rej} of {usable} usable views were rejected as "
                                 "outliers", False))
    mismatch = find_board_mismatch(items, board)
    if mismatch is not None:
        ev["board_file"] = mismatch.evidence
        findings.append(_Finding("board_mismatch", mismatch.severity, mismatch.message, True))
    elif any(f.level != "note" for f in findings):
        hint = point_grid_hint(items, board)
        if hint:
            findings.append(_Finding("point_grid", "note", hint, True))
    return _assemble(findings, ev)


# ------------------------------------------------------------------------------------------------- rig
def _camera_findings(cameras: dict[str, Any]) -> tuple[list[_Finding], dict[str, str]]:
    out, statuses = [], {}
    for name, v in cameras.items():
        q = v.to_dict() if isinstance(v, Verdict) else v
        if not isinstance(q, dict) or "status" not in q:
            statuses[name] = "unknown"
            continue
        statuses[name] = q["status"]
        label = "RGB" if name == "rgb" else name
        first = (q.get("reasons") or [""])[0]
        if q["status"] == "failed":
            out.append(_Finding("camera", "failed", f"the {label} camera's calibration failed its quality check"
                                + (f": {first}" if first else ""), False))
        elif q["status"] == "poor":
            out.append(_Finding("camera", "poor", f"the {label} camera's calibration is poor"
                                + (f": {first}" if first else ""), False))
    return out, statuses


def _heldout_pairs(board_plane: dict[str, Any], fail_px: float, n_inliers: int,
                   n_rejected: int) -> tuple[float | None, list[tuple[str, float]], int, int]:
    """(registration RMS over the held-out pairs that agree with the rig, the held-out pairs that disagree
    (name, RMS), number of held-out pairs, number of those far off).

    Held-out pairs far off (beyond ``fail_px``) disagree with the rig, like the pairs the extrinsics rejected,
    when the pairs that agree (the extrinsics' inliers and the other held-out pairs, at least one of those)
    outnumber all that disagree; otherwise the rig itself is off and every pair counts.
    """
    per = [p for p in board_plane.get("per_pair") or [] if p.get("rms") is not None and p.get("n_points")]
    if not per:
        return (board_plane.get("overall") or {}).get("rms"), [], 0, 0
    off = [(p["pair"], float(p["rms"])) for p in per if p["rms"] > fail_px]
    n_off = len(off)
    good = [p for p in per if p["rms"] <= fail_px]
    if not good or n_inliers + len(good) <= n_rejected + len(off):
        good, off = per, []
    n = sum(p["n_points"] for p in good)
    return math.sqrt(sum(p["rms"] ** 2 * p["n_points"] for p in good) / n), off, len(per), n_off


def rig_verdict(calib: Any, cameras: dict[str, Any], pairs: list[Any] = (), board: Any = None) -> Verdict:
    """The rig's verdict: the worst of its cameras' (``Verdict``s or ``quality`` dicts; None = a given camera
    without a record) and the rig's own evidence in ``calib.errors``: the held-out board-plane registration
    RMS (held-out pairs far off, a minority, count as disagreeing pairs) and the pairs the extrinsics rejected.
    With ``pairs`` (the ``PairPoints`` the rig was solved from) and a symmetric ``board``, disagreeing pairs
    whose thermal labels fit after a symmetry relabelling are named as such."""
    T = THRESHOLDS
    findings, statuses = _camera_findings(cameras)
    err = calib.errors or {}
    ext = err.get("extrinsics") or {}
    inl, rej = list(ext.get("inlier_pairs") or []), dict(ext.get("rejected_pairs") or {})
    size = calib.thermal.image_size
    fail_px, poor_px = _px("rig_failed", size), _px("rig_poor", size)
    bp, off, n_held, n_off = _heldout_pairs((err.get("registration") or {}).get("board_plane") or {}, fail_px, len(inl),
                                     len(rej))
    ev: dict[str, Any] = {"cameras": statuses, "board_plane_rms_px": bp, "evaluated_on": err.get("evaluated_on"),
                          "pairs_inlier": len(inl), "pairs_rejected": len(rej), "heldout_pairs_off": dict(off),
                          "thresholds": {"rig_failed_px": fail_px, "rig_poor_px": poor_px}}
    if bp is not None:
        text = f"the rig pose predicts the held-out boards with {bp:.2f} thermal px RMS"
        if bp > fail_px:
            findings.append(_Finding("rig_registration", "failed", text + f" (a usable rig is well under "
                                     f"{fail_px:.1f} px)", False))
        elif bp > poor_px:
            findings.append(_Finding("rig_registration", "poor", text + f" (a good rig is under {poor_px:.1f} px)",
                                     False))
    bad = list(rej) + [name for name, _ in off]
    n_all = len(inl) + len(rej) + (n_held if err.get("evaluated_on") == "held-out pairs" else 0)
    rig_off = bp is not None and bp > fail_px
    if (bad or rig_off) and n_all:
        flipped = []
        if pairs and board is not None and calib.extrinsics is not None:
            names = set(bad) | (set(p.name for p in pairs) if rig_off else set())
            flipped = relabelled_pairs([p for p in pairs if p.name in names], board, calib.rgb, calib.thermal,
                                       calib.extrinsics.R, calib.extrinsics.t_m, 2 * poor_px)
            ev["relabelled_pairs"] = flipped
        share = len(bad) / n_all
        level = "failed" if rig_off or share > T["rig_rejected_failed"] or len(inl) < 3 else "poor"
        if flipped:
            names = ", ".join(f["pair"] for f in flipped[:4]) + (" ..." if len(flipped) > 4 else "")
            findings.append(_Finding("rig_orientation", level, f"views disagree about the grid's orientation: in "
                                     f"{len(flipped)} image pair(s) ({names}) the thermal labels fit the rig only "
                                     f"after {flipped[0]['symmetry']} of the board", True))
        rest = [b for b in bad if b not in {f["pair"] for f in flipped}]
        if rig_off and len(flipped) < n_all:
            findings.append(_Finding("rig_pairs", level, f"the image pairs do not agree on one rig pose ({n_off} of "
                                     f"{n_held} held-out pairs are off by more than {fail_px:.1f} px, {len(rej)} "
                                     "fitted pairs were rejected): the RGB and thermal images are probably paired "
                                     "wrongly (or were not taken at the same moment)", True))
        elif rest:
            names = ", ".join(rest[:4]) + (" ..." if len(rest) > 4 else "")
            findings.append(_Finding("rig_pairs", level, f"{len(rest)} of {n_all} image pairs disagree with the rig "
                                     f"pose the others give ({names}): those RGB and thermal images are probably "
                                     "paired wrongly (or were not taken at the same moment)", True))
    return _assemble(findings, ev)
