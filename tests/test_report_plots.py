"""rgbt.report_plots: the pictures that judge the rig (distance, coverage, outlier views) and report.txt's cameras."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="the report's plots need matplotlib (the plots extra)")

from helpers import report_calibration, small_report_rig  # noqa: E402

from rgbt.report import report_warnings, write_report  # noqa: E402
from rgbt.report_html import _warnings_html  # noqa: E402
from rgbt.report_plots import (  # noqa: E402
    _distance_figure,
    intrinsics_lines,
    outlier_views,
    plot_coverage,
    plot_per_view,
)
from rgbt.synthetic import make_rig  # noqa: E402


def _calib(per_view_thermal=None, counts=None, evidence=None):
    calib = make_rig(0).calibration(30.0)
    calib.thermal.rms_px, calib.thermal.views_used = 0.059, 20
    views = per_view_thermal or [0.04] * 20
    row = {"n_points": 200, "rms_x": 9.0, "rms_y": 2.0, "rms": 9.6, "max": 13.0}
    calib.errors = {
        "evaluated_on": "held-out pairs",
        "registration": {"homography": {"overall": row, "per_pair": [{"pair": "view_000", **row},
                                                                     {"pair": "view_001", **row, "rms": 8.0}]},
                         "board_plane": {"overall": row, "per_pair": [{"pair": "view_000", **row, "rms": 0.05}]}},
        "pair_distance_m": {"view_000": 1.6, "view_001": 2.4},
        "checks": {"pairs": ["scene_0", "scene_1"],
                   "homography": {"overall": row, "per_pair": [{"pair": "scene_0", **row, "rms": 0.2},
                                                               {"pair": "scene_1", **row, "rms": 0.25}]}},
        "thermal": {"per_view": [{"view": f"view_{i:03d}", "n_points": 100, "rms_px": r} for i, r in enumerate(views)],
                    "coverage": {"fraction": 0.9, "counts": counts if counts is not None else [[5] * 8] * 6}},
    }
    if evidence is not None:
        calib.extra["evidence"] = evidence
    return calib


def test_a_view_at_4x_the_median_is_an_outlier():
    views = [0.04] * 18 + [0.10, 0.19]  # 2.5x is not an outlier, 4.75x is
    calib = _calib(views)
    bad = outlier_views(calib, "thermal")
    assert [(v, round(ratio, 2)) for v, _, ratio in bad] == [("view_019", 4.75)]
    assert outlier_views(calib, "rgb") == []
    text = "\n".join(intrinsics_lines(calib))
    assert "outlier view: view_019 0.190 px (4.8x the median per-view RMS)" in text
    # One rule: the plain-words warnings (rgbt calibrate, report.txt, report.html) flag the same view, once.
    (warning,) = [w for w in report_warnings(calib) if "fit much worse" in w]
    assert warning.startswith("1 thermal view(s)") and "view_019 0.190 px, 4.8x" in warning
    assert "view_018" not in warning
    assert _warnings_html(calib).count("view_019") == 1
    assert f"fx {calib.thermal.K[0, 0]:.3f}" in text and "k1 " in text and "RMS 0.059 px, 20 views" in text


def test_per_view_plot_marks_the_outlier_red(tmp_path):
    path = plot_per_view(_calib([0.04] * 19 + [0.19]), tmp_path / "per_view.png")
    img = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).astype(int)
    red = (np.abs(img - (214, 39, 40)).sum(axis=2) < 40).sum()
    clean = cv2.cvtColor(cv2.imread(str(plot_per_view(_calib(), tmp_path / "clean.png"))), cv2.COLOR_BGR2RGB)
    assert red > 200 > (np.abs(clean.astype(int) - (214, 39, 40)).sum(axis=2) < 40).sum()


def test_coverage_heat_map_shows_empty_cells(tmp_path):
    counts = [[5] * 8 for _ in range(6)]
    counts[0][0] = counts[5][7] = 0
    img = cv2.cvtColor(cv2.imread(str(plot_coverage(_calib(counts=counts), tmp_path / "a.png"))), cv2.COLOR_BGR2RGB)
    full = cv2.cvtColor(cv2.imread(str(plot_coverage(_calib(), tmp_path / "b.png"))), cv2.COLOR_BGR2RGB)

    def reds(x):
        return int((np.abs(x.astype(int) - (214, 39, 40)).sum(axis=2) < 60).sum())

    assert reds(img) > 1000 and reds(full) < 50


def test_distance_plot_is_linear_and_includes_the_check_scenes():
    ev = {"checks": {"scene_0": {"distance_m": 20.0}, "scene_1": {"distance_m": 40.0}}}
    fig = _distance_figure(_calib(evidence=ev))
    ax = fig.axes[0]
    assert ax.get_xscale() == "linear" and ax.get_yscale() == "linear"
    labels = [line.get_label() for line in ax.get_lines()]
    assert any("check scenes" in s for s in labels) and any("held-out boards" in s for s in labels)
    xs = np.concatenate([line.get_xdata() for line in ax.get_lines() if "check scenes" in line.get_label()])
    assert sorted(xs.tolist()) == [20.0, 40.0] and ax.get_xlim()[1] > 40
    # no recorded distances (no sidecar): boards only, and the title says why
    ax = _distance_figure(_calib()).axes[0]
    assert not any("check scenes" in line.get_label() for line in ax.get_lines())
    assert "not recorded" in ax.get_title()


def test_write_report_uses_the_sidecar_and_writes_intrinsics(tmp_path):
    path = report_calibration(small_report_rig(), tmp_path, n_pairs=10, n_checks=2, render=False)
    written = {p.name for p in write_report(path, tmp_path / "rep")}
    assert {"errors_scatter.png", "errors_by_distance.png", "per_view_rms.png", "coverage.png"} <= written
    text = (tmp_path / "rep" / "report.txt").read_text()
    assert "cameras (pixels" in text and "distortion: k1" in text and "thermal: pinhole-radtan, 160x128" in text
