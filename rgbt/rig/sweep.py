"""The paper's RGB resize sweep (Figure 7): detect the RGB images at each scale and fit the paper's method."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from rgbt.calibration import CameraModel
from rgbt.errors import RigError
from rgbt.io import read_image
from rgbt.pairing import ImagePair
from rgbt.rig.correspondences import match_keypoints
from rgbt.rig.evaluation import evaluate_homography
from rgbt.rig.paper import homography_paper

__all__ = ["PAPER_SWEEP_SCALES", "format_sweep", "resize_sweep"]

# The paper's RGB resize sweep (Figure 7): 90 % down to 10 % in 5 % steps.
PAPER_SWEEP_SCALES = tuple(round(0.90 - 0.05 * i, 2) for i in range(17))


def resize_sweep(pairs: Sequence[ImagePair], rgb: CameraModel, thermal: CameraModel,
                 thermal_points: dict[str, tuple[np.ndarray, np.ndarray]],
                 detect_rgb: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], *,
                 scales: Sequence[float] = PAPER_SWEEP_SCALES, heldout: Sequence[str] = (),
                 progress: bool = False) -> list[dict[str, Any]]:
    """The paper's RGB resize sweep (Figure 7): detect the RGB images at each scale, fit the paper's method.

    For every scale each RGB image is shrunk (``cv2.INTER_AREA``), ``detect_rgb(image) -> (keys, px)``
    runs on it, and the pixels are mapped back to the full-resolution frame
    (``u_full = (u + 0.5) / scale - 0.5``) so the homography keeps the calibration file's coordinates.
    The thermal side (``thermal_points[pair.name] = (keys, px)``) is fixed.

    Returns one row per scale: ``scale``, ``rgb_size``, ``pairs`` (with ≥ 4 common points), ``points``
    (common points found, the paper's count), ``baseline`` (eq. 11: each fitted pair through its own
    normalization) and ``general`` (H_G, eq. 18, on the ``heldout`` pairs, or on the fitted ones when
    none are held out). A detector error on one image at one scale is recorded in
    ``detection_failed`` instead of ending the sweep.
    """
    W, H = rgb.image_size
    found: dict[float, list[tuple[ImagePair, np.ndarray, np.ndarray]]] = {s: [] for s in scales}
    failed: dict[float, list[str]] = {s: [] for s in scales}
    for pr in tqdm(pairs, desc="resize sweep", unit="pair", disable=not progress):
        if pr.name not in thermal_points:
            continue
        img = read_image(pr.rgb, color=True)
        if (img.shape[1], img.shape[0]) != (W, H):
            raise RigError(f"{pr.rgb}: image is {img.shape[1]}x{img.shape[0]}, the RGB camera is {W}x{H}")
        for s in scales:
            size = (max(1, round(W * s)), max(1, round(H * s)))
            small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            try:
                keys, px = detect_rgb(small)
            except (cv2.error, ValueError) as e:  # one bad scale must not end a long sweep
                failed[s].append(f"{pr.rgb.name}: {str(e).strip().splitlines()[-1]}")
                continue
            px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
            full = (px + 0.5) * np.array([W / size[0], H / size[1]]) - 0.5
            found[s].append((pr, np.asarray(keys, dtype=np.int64), full))
    held = set(heldout)
    rows = []
    for s in scales:
        pts = []
        for pr, keys, px in found[s]:
            kt, ut = thermal_points[pr.name]
            pts.append(match_keypoints(keys, px, kt, ut, rgb, thermal, pr.name, str(pr.rgb), str(pr.thermal)))
        fit = [p for p in pts if p.name not in held and len(p) >= 4]
        test = [p for p in pts if p.name in held and len(p) >= 4] or fit
        row: dict[str, Any] = {"scale": s, "rgb_size": [max(1, round(W * s)), max(1, round(H * s))],
                               "pairs": len(fit), "points": int(sum(len(p) for p in fit))}
        if failed[s]:
            row["detection_failed"] = failed[s]
        if fit:
            ph = homography_paper(fit, rgb.image_size, thermal.image_size)
            pair_H = dict(zip(ph.names, ph.pair_H, strict=True))
            row["baseline"] = evaluate_homography(lambda p, m=pair_H: m[p.name], fit, rgb, thermal,
                                                  keep_points=False)["overall"]
            row["general"] = evaluate_homography(ph.H_G, test, rgb, thermal, keep_points=False)["overall"]
            row["general_on"] = "held-out pairs" if test is not fit else "fitted pairs"
        rows.append(row)
    return rows


def format_sweep(rows: Sequence[dict[str, Any]]) -> str:
    """The sweep as a table: scale, points found, baseline (eq. 11) and general (eq. 18) RMS."""
    lines = ["paper's RGB resize sweep (thermal px):",
             f"  {'scale':>5} {'RGB size':>11} {'pairs':>5} {'points':>7} {'eq11 x':>7} {'eq11 y':>7} "
             f"{'eq11':>7} {'H_G x':>7} {'H_G y':>7} {'H_G':>7}"]
    for r in rows:
        size = f"{r['rgb_size'][0]}x{r['rgb_size'][1]}"
        b, g = r.get("baseline") or {}, r.get("general") or {}
        if b.get("n_points"):
            lines.append(f"  {r['scale']:>5.2f} {size:>11} {r['pairs']:>5d} {r['points']:>7d} {b['rms_x']:>7.3f} "
                         f"{b['rms_y']:>7.3f} {b['rms']:>7.3f} {g['rms_x']:>7.3f} {g['rms_y']:>7.3f} {g['rms']:>7.3f}")
        else:
            lines.append(f"  {r['scale']:>5.2f} {size:>11} {r['pairs']:>5d} {r['points']:>7d}   (too few points)")
    return "\n".join(lines)

