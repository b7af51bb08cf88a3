"""The registration scores of an export: their summary in the manifest and ``scores.png``, their distribution.

An export that scores its samples (``export_dataset(score=True)`` / ``min_score=``, ``rgbt export --score`` /
``--min-score S``) has each sample's ``score`` and ``shift_px`` in its manifest row; samples left out for a low
score are the manifest's ``skipped`` rows of stage ``"score"`` (with their score). From those rows:

- :func:`score_summary`: ``{"scored", "kept", "left_out", "min_score", "min", "median", "max", "plot"}`` (the
  manifest's ``"registration"``);
- :func:`plot_scores`: ``scores.png``, a histogram of the scores in [0, 1], kept samples in blue and the
  left-out ones stacked in red (each also marked by a triangle, named when there are at most ten), the
  ``min_score`` as a dashed line. ``rgbt report EXPORT_FOLDER --out DIR`` draws it from a finished export.

Matplotlib is the optional ``plots`` extra (``rgbt.report_plots.figure``); an export without it writes no plot
and says so in its notes.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.report_plots import figure
from rgbt.utils import optional_import

__all__ = ["SCORE_PLOT", "plot_scores", "score_rows", "score_summary"]

SCORE_PLOT = "scores.png"
_PLOTS = "the export draws its score plot"


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def score_rows(manifest: dict[str, Any]) -> tuple[list[tuple[str, float]], list[tuple[str, float | None]]]:
    """(kept: ``(key, score)`` of every written sample with a score, left out: ``(name, score or None)`` of every
    sample skipped for its score), from an export manifest."""
    kept = [(str(s.get("key")), f) for s in manifest.get("samples", []) if (f := _finite(s.get("score"))) is not None]
    out = [(Path(str(s.get("rgb") or s.get("path") or f"sample {s.get('index')}")).name, _finite(s.get("score")))
           for s in manifest.get("skipped", []) if s.get("stage") == "score"]
    return kept, out


def score_summary(manifest: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest's ``"registration"`` entry, or None when the export did not score its samples."""
    settings = manifest.get("settings") or {}
    if not settings.get("score"):
        return None
    kept, out = score_rows(manifest)
    vals = [v for _, v in kept] + [v for _, v in out if v is not None]
    stats = ({"min": float(np.min(vals)), "median": float(np.median(vals)), "max": float(np.max(vals))} if vals
             else {"min": None, "median": None, "max": None})
    return {"scored": len(kept) + len(out), "kept": len(kept), "left_out": len(out),
            "min_score": settings.get("min_score"), **stats, "plot": SCORE_PLOT}


def plot_scores(manifest: dict[str, Any], path: str | Path | None = None) -> bytes:
    """``scores.png`` of an export manifest (see the module docstring): its PNG bytes, also written to ``path``.

    Raises:
        PlotDependencyError: matplotlib is not installed (``pip install 'rgbt[plots]'``).
    """
    kept, out = score_rows(manifest)
    floor = _finite((manifest.get("settings") or {}).get("min_score"))
    fig = figure(figsize=(8, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    bins = np.linspace(0.0, 1.0, 51)
    low = [v for _, v in out if v is not None]
    ax.hist([[v for _, v in kept], low], bins=bins, stacked=True, color=["tab:blue", "tab:red"],
            label=[f"kept ({len(kept)})", f"left out ({len(out)})"])
    top = max(1.0, ax.get_ylim()[1])
    if floor is not None:
        ax.axvline(floor, color="k", ls="--", lw=1.0, label=f"--min-score {floor:g}")
    for name, v in out:  # each left-out sample: a triangle above the bars, named when there are few
        x = 0.0 if v is None else v
        ax.plot([x], [top * 1.06], marker="v", color="tab:red", ms=6, ls="none")
        if len(out) <= 10:
            ax.annotate(f"{name} {'no score' if v is None else f'{v:.2f}'}", (x, top * 1.1), fontsize=7,
                        color="tab:red", rotation=50, ha="left", va="bottom")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, top * (1.7 if out and len(out) <= 10 else 1.15))
    ax.yaxis.set_major_locator(optional_import("matplotlib.ticker", _PLOTS).MaxNLocator(integer=True))
    ax.set_xlabel("registration score (edge alignment inside valid; 1 = every edge lines up)")
    ax.set_ylabel("samples")
    vals = [v for _, v in kept] + low
    med = f", median {np.median(vals):.2f}" if vals else ""
    ax.set_title(f"Registration score of {len(kept) + len(out)} sample(s){med}", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data
