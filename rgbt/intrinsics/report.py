"""Step 4c: plain words: warnings about a calibration, and why there were too few usable views."""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from rgbt.intrinsics.result import Coverage, ViewReport

__all__: list[str] = []


def _too_few_message(name: str, reports: list[ViewReport], n_items: int, min_views: int) -> str:
    used = [r for r in reports if r.status == "used"]
    bad = [r for r in reports if r.status != "used"]
    msg = (f"{name}: only {len(used)} usable view{'s' if len(used) != 1 else ''} of {n_items} "
           f"(need at least {min_views})")
    if bad:
        # Group identical reasons so a folder of 200 empty images gives one readable line.
        groups: dict[str, list[str]] = {}
        for r in bad:
            key = re.sub(r"\d+(\.\d+)? px", "N px", r.reason) if r.status == "rejected" else r.reason
            key = re.sub(r"^only \d+ points", "too few points", key)
            groups.setdefault(key, []).append(r.label)
        parts = []
        for why, labels in groups.items():
            shown = ", ".join(labels[:4]) + (f" and {len(labels) - 4} more" if len(labels) > 4 else "")
            parts.append(f"{why}: {shown}")
        msg += "; not usable: " + "; ".join(parts)
    return msg


def _warnings(cov: Coverage, n_used: int, n_items: int, reports: list[ViewReport], std: dict[str, Any],
              K: np.ndarray, low_views: int, grid: tuple[int, int]) -> list[str]:
    out = []
    missing = cov.missing_corners
    if missing:
        which = "any corner" if len(missing) == 4 else "the " + ", ".join(missing) + " corner" + (
            "s" if len(missing) > 1 else "")
        out.append(f"the board never reached {which} of the frame: distortion there is a guess "
                   "(extrapolated from the covered area); add views with the board in those corners")
    if cov.fraction < 0.6:
        out.append(f"detected points touched only {cov.fraction:.0%} of a {grid[0]}x{grid[1]} grid over the "
                   "image; distortion outside the covered area is poorly known")
    if n_used < low_views:
        out.append(f"only {n_used} views were used (of {n_items}); 15-30 views at varied distances, tilts "
                   "and positions give a reliable calibration")
    rejected = [r for r in reports if r.status == "rejected"]
    if rejected and len(rejected) >= max(2, 0.25 * (len(rejected) + n_used)):
        out.append(f"{len(rejected)} views were rejected as outliers: check the board file (tag size, ids) "
                   "and the detections")
    rel = max(std["fx"] / K[0, 0], std["fy"] / K[1, 1])
    if rel > 0.005:
        out.append(f"the focal length is uncertain (±{rel:.1%}, one sigma): add views with the board tilted "
                   "by 20-45 degrees")
    return out
