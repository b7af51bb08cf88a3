"""The summary table printed at the end of ``rgbt calibrate``: the rig pose and each homography's error."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rgbt.calibration import RigCalibration

__all__ = ["format_summary"]


def format_summary(calib: RigCalibration) -> str:
    """The table printed at the end of ``rgbt calibrate``: x, y and total error per homography."""
    err = calib.errors or {}
    lines = []
    if calib.extrinsics is not None:
        e = calib.extrinsics
        ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(e.R) - 1) / 2))))
        lines.append(f"rig: baseline {e.baseline_m * 1000:.1f} mm, rotation {ang:.3f} deg, "
                     f"t = [{', '.join(f'{v * 1000:.1f}' for v in e.t_m)}] mm "
                     f"({(err.get('extrinsics') or {}).get('method', '?')})")
    bd = err.get("board_distance_m") or {}
    if bd:
        lines.append(f"board distance: {bd['min']:.2f}-{bd['max']:.2f} m (median {bd['median']:.2f} m)")

    def table(title: str, rows: list[tuple[str, dict[str, Any]]]) -> None:
        lines.append(title)
        lines.append(f"  {'homography':<34} {'points':>7} {'rms x':>7} {'rms y':>7} {'rms':>7} {'max':>7}")
        for label, r in rows:
            o = r.get("overall", r)
            if not o.get("n_points"):
                continue
            lines.append(f"  {label:<34} {o['n_points']:>7d} {o['rms_x']:>7.3f} {o['rms_y']:>7.3f} "
                         f"{o['rms']:>7.3f} {o['max']:>7.3f}")

    reg = err.get("registration") or {}
    if reg:
        d = calib.homography.distance_m if calib.homography else None
        dtxt = "infinity" if d is None else f"{d:g} m"
        table(f"registration error on {err.get('evaluated_on', 'pairs')} (thermal px, board scenes):", [
            (f"homography (extrinsics, d = {dtxt})", reg.get("homography", {})),
            ("homography_paper (paper eq. 18)", reg.get("homography_paper", {})),
            ("extrinsics, each board's own plane", reg.get("board_plane", {})),
        ])
    chk = err.get("checks")
    if chk:
        table(f"registration error on {len(chk['pairs'])} check scene(s):", [
            ("homography (extrinsics)", chk["homography"]), ("homography_paper (paper eq. 18)",
                                                             chk["homography_paper"])])
    return "\n".join(lines)
