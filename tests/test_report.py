"""The calibration report: plots, overlay warp conventions, plain-words warnings, ``rgbt report``."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from rgbt.calibration import RigCalibration, load_calibration, save_calibration
from rgbt.cli import main
from rgbt.errors import CalibrationError
from rgbt.report import (
    PlotDependencyError,
    overlay_checkerboard,
    overlay_edges,
    plane_homography,
    report_warnings,
    undistort_thermal,
    warp_rgb_to_thermal,
    write_report,
)
from rgbt.rig import calibrate_rig, match_keypoints
from rgbt.synthetic import facade_board, make_rig


@pytest.fixture(scope="module")
def small_rig():
    return make_rig(seed=3, rgb_size=(800, 600), thermal_size=(320, 256))


def _exact_pairs(rig, n, seed):
    """Exact tag keypoints (+ small noise) of ``n`` board poses in both cameras."""
    rng = np.random.default_rng(seed)
    out = []
    for i, (Rb, tb) in enumerate(rig.board_poses(n, seed=seed)):
        keys, px = {}, {}
        for cam in ("rgb", "thermal"):
            R_c, t_c = rig.to_camera(cam, Rb, tb)
            ids, pts = rig._true_points(rig.board, cam, R_c, t_c)
            keys[cam] = (5 * ids[:, None] + np.arange(5)).ravel()
            px[cam] = pts.reshape(-1, 2) + rng.normal(0, 0.1, (len(keys[cam]), 2))
        out.append(match_keypoints(keys["rgb"], px["rgb"], keys["thermal"], px["thermal"], rig.rgb, rig.thermal,
                                   name=f"view_{i:03d}"))
    return out


@pytest.fixture(scope="module")
def calib_file(small_rig, tmp_path_factory):
    """A calibration from exact projections with a rendered sample pair on disk (few pairs: warnings)."""
    tmp = tmp_path_factory.mktemp("report")
    rig = small_rig
    pairs = _exact_pairs(rig, 6, seed=11)
    views_r = [(p.name, *p.rgb_all) for p in pairs]
    views_t = [(p.name, *p.thermal_all) for p in pairs]
    res = calibrate_rig(pairs, rig.rgb, rig.thermal, rig.board, distance_m=30.0, holdout=0.34,
                        rgb_views=views_r, thermal_views=views_t)
    view = rig.render_board_view(rig.board_poses(1, seed=11)[0], 0)
    cv2.imwrite(str(tmp / "rgb.jpg"), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp / "thermal.png"), view.thermal)
    cal = res.calibration
    cal.rgb.views_used, cal.thermal.views_used = 6, 6
    cal.extra["sample_pair"] = {"name": "view_000", "rgb": str(tmp / "rgb.jpg"), "thermal": str(tmp / "thermal.png")}
    return save_calibration(cal, tmp / "calibration.json")


def test_write_report_files(calib_file, tmp_path):
    written = write_report(calib_file, tmp_path / "rep")
    names = {p.name for p in written}
    assert names == {"errors_scatter.png", "errors_by_distance.png", "per_view_rms.png", "coverage.png",
                     "overlay.png", "report.txt"}
    for p in written:
        assert p.stat().st_size > 1000 if p.suffix == ".png" else p.stat().st_size > 100
        if p.suffix == ".png":
            img = cv2.imread(str(p))
            assert img is not None and img.shape[0] > 200 and img.std() > 5
    text = (tmp_path / "rep" / "report.txt").read_text()
    assert "homography_paper (paper eq. 18)" in text and "warnings:" in text and "Parallax" in text


def test_warnings_in_plain_words(calib_file):
    cal = load_calibration(calib_file)
    w = report_warnings(cal)
    assert any("Only 4 image pairs" in s or "Only" in s and "pairs were used" in s for s in w)
    assert any("calibrated from only 6 views" in s for s in w)
    par = [s for s in w if s.startswith("Parallax")]
    assert par and "30 m" in par[0] and "thermal px" in par[0]
    # A hand-written file without extrinsics gets its own warning; a good big one gets none of these.
    bare = RigCalibration(rgb=cal.rgb, thermal=cal.thermal, homography=cal.homography)
    assert any("no extrinsics" in s for s in report_warnings(bare))
    # Poor coverage is named per camera.
    cal.errors["thermal"]["coverage"]["fraction"] = 0.2
    assert any("cover only 20% of the thermal image" in s for s in report_warnings(cal))


def test_report_cli(calib_file, tmp_path, capsys):
    assert main(["report", str(calib_file), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "overlay.png" in out and "warning:" in out
    assert main(["report", str(tmp_path / "missing.json"), "--out", str(tmp_path / "r2")]) == 2
    assert "missing.json" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["report", str(bad), "--out", str(tmp_path / "r3")]) == 2
    assert "bad.json: not valid JSON" in capsys.readouterr().err
    assert main(["report", str(calib_file), "--out", str(tmp_path / "r4"), "--rgb-image", "a.jpg"]) == 2
    assert "give both --rgb-image and --thermal-image" in capsys.readouterr().err


def test_missing_matplotlib_is_a_clear_error(calib_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(PlotDependencyError, match=r"pip install 'rgbt\[plots\]'"):
        write_report(calib_file, tmp_path / "r")
    assert main(["report", str(calib_file), "--out", str(tmp_path / "r")]) == 2
    assert "matplotlib" in capsys.readouterr().err


def test_overlay_warp_conventions(small_rig):
    """The warped RGB of a facade lines up with the thermal image (polarity inverted) to well under a pixel."""
    rig = small_rig
    view = rig.render_facade_view(25.0, 1, board=facade_board(1.0))
    cal = rig.calibration(distance_m=25.0)
    warped = warp_rgb_to_thermal(cal, view.rgb)
    th_u = undistort_thermal(cal, view.thermal)
    g = 255.0 - cv2.cvtColor(warped, cv2.COLOR_RGB2GRAY).astype(float)
    t = th_u.astype(float)
    valid = (warped.sum(axis=2) > 0) & (th_u > 0)
    valid = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0

    def ncc(dx: float, dy: float) -> float:
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        a = cv2.warpAffine(g, M, (g.shape[1], g.shape[0]))[valid]
        b = t[valid]
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    scores = {(dx, dy): ncc(dx, dy) for dx in (-0.5, 0, 0.5) for dy in (-0.5, 0, 0.5)}
    assert max(scores, key=scores.get) == (0, 0), scores
    assert scores[(0, 0)] > 0.3  # bricks and tags, different blur and shading per camera
    # The exact tag corners land where the thermal model puts them.
    th_true = cal.thermal.undistort_points(view.thermal_points.reshape(-1, 2))
    rgb_und = cal.rgb.undistort_points(view.rgb_points.reshape(-1, 2))
    q = cv2.perspectiveTransform(rgb_und.reshape(-1, 1, 2), cal.homography.H).reshape(-1, 2)
    assert np.abs(q - th_true).max() < 1e-6
    # Both overlays are thermal-sized RGB images; the checkerboard's even tiles are the warped RGB itself, its odd
    # tiles the thermal image through the inferno colour map; the edge overlay is the thermal image at half grey
    # with the two cameras' edges painted in.
    board_img, edges = overlay_checkerboard(warped, th_u), overlay_edges(warped, th_u)
    for img in (board_img, edges):
        assert img.shape == (*th_u.shape, 3) and img.dtype == np.uint8
    yy, xx = np.mgrid[0 : th_u.shape[0], 0 : th_u.shape[1]]
    even = (yy // 32 + xx // 32) % 2 == 0
    assert np.array_equal(board_img[even], warped[even])
    inferno = cv2.cvtColor(cv2.applyColorMap(th_u, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    assert np.array_equal(board_img[~even], inferno[~even])
    plain = (edges == edges[..., :1]).all(axis=2) & (edges[..., 0] < 128)  # grey pixels: no edge painted there
    assert plain.mean() > 0.5 and np.array_equal(edges[plain][:, 0], (th_u // 2)[plain])
    assert (edges == (0, 255, 0)).all(axis=2).any() and (edges == (255, 0, 255)).all(axis=2).any()


def test_warp_accepts_reduced_decode(small_rig):
    """A half-size decode of the RGB image warps to the same picture (the map is scaled to it)."""
    rig = small_rig
    view = rig.render_facade_view(30.0, 2, board=facade_board(1.0))
    cal = rig.calibration(distance_m=30.0)
    full = warp_rgb_to_thermal(cal, view.rgb).astype(float)
    half = cv2.resize(view.rgb, (400, 300), interpolation=cv2.INTER_AREA)
    red = warp_rgb_to_thermal(cal, half).astype(float)
    m = (full.sum(axis=2) > 0) & (red.sum(axis=2) > 0)
    assert np.abs(full - red)[m].mean() < 4.4  # measured 2.91 grey levels (the half-size decode is blurrier)
    # The two pictures are not shifted: least-squares shift of the difference along the image gradient (thermal
    # px). Measured (0.0013, -0.0008); dropping the half-pixel terms of the reduced map gives (0.30, 0.31).
    g = full.mean(axis=2)
    gx, gy = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3) / 8, cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3) / 8
    shift = np.linalg.lstsq(np.c_[gx[m], gy[m]], (red - full).mean(axis=2)[m], rcond=None)[0]
    assert np.abs(shift).max() < 0.01, shift


def test_plane_homography_is_the_calibration_one(small_rig):
    cal = small_rig.calibration(distance_m=25.0)
    n = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    H = plane_homography(cal, n, 3.0)
    # Independently: points of the plane n·X = 3 m seen by both pinhole cameras, and cv2.findHomography on them.
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.8, 0.8, (40, 2))
    X = np.c_[xy, (3.0 - xy @ n[:2]) / n[2]]
    R, t = cal.extrinsics.R, cal.extrinsics.t_m
    u_r = X @ cal.rgb.K.T
    u_t = (X @ R.T + t) @ cal.thermal.K.T
    H_pts, _ = cv2.findHomography(u_r[:, :2] / u_r[:, 2:], u_t[:, :2] / u_t[:, 2:], 0)
    np.testing.assert_allclose(H / H[2, 2], H_pts / H_pts[2, 2], rtol=1e-6, atol=1e-9)
    bare = RigCalibration(rgb=cal.rgb, thermal=cal.thermal, homography=cal.homography)
    with pytest.raises(CalibrationError, match="needs the calibration's extrinsics"):
        plane_homography(bare, n, 3.0)
