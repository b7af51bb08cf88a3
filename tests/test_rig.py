"""Rig calibration: pairing, the paper's homography, H(d), extrinsics, evaluation, ``rgbt calibrate``.

The maths is tested on exact projections of the synthetic rig (``CameraModel.project`` of board points
plus Gaussian noise: fast); the whole pipeline on rendered synthetic images (one session fixture).
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from rgbt.board import Board, load_board
from rgbt.calibration import CameraModel, load_calibration, save_calibration
from rgbt.cli import build_parser, main
from rgbt.rig import (
    PAPER_SWEEP_SCALES,
    PairingError,
    calibrate_rig,
    error_stats,
    format_summary,
    hartley_normalization,
    holdout_split,
    homography_from_extrinsics,
    homography_paper,
    match_keypoints,
    pair_images,
    registration_errors,
    solve_extrinsics,
)
from rgbt.synthetic import SyntheticRig, facade_board, generate_dataset, load_ground_truth, make_rig


# --------------------------------------------------------------------------------- exact projections
def _visible(cam: CameraModel, X_cam: np.ndarray, border: float = 4.0) -> np.ndarray:
    """(N, 5) bool per tag point: in front, inside the image and inside the lens model's valid field."""
    uv = cam.project(X_cam.reshape(-1, 3)).reshape(X_cam.shape[:-1] + (2,))
    back = cam.undistort_points(uv.reshape(-1, 2), to_normalized=True).reshape(uv.shape)
    xy = X_cam[..., :2] / X_cam[..., 2:3]
    w, h = cam.image_size
    return ((X_cam[..., 2] > 0) & (np.linalg.norm(back - xy, axis=-1) < 1e-6)
            & (uv[..., 0] >= border) & (uv[..., 0] <= w - 1 - border)
            & (uv[..., 1] >= border) & (uv[..., 1] <= h - 1 - border)), uv


def project_view(rig: SyntheticRig, board, R_b, t_b, rng, noise_rgb=0.15, noise_thermal=0.1, name="",
                 thermal_R=None, thermal_t=None):
    """Exact keypoints of one board pose in both cameras (+ noise) as ``PairPoints``."""
    ids = board.tag_ids
    P = board.tag_points(ids)
    X_r = P @ R_b.T + t_b
    R, t = (rig.R, rig.t) if thermal_R is None else (thermal_R, thermal_t)
    X_t = X_r @ R.T + t
    ok_r, uv_r = _visible(rig.rgb, X_r)
    ok_t, uv_t = _visible(rig.thermal, X_t)
    keys = 5 * ids[:, None] + np.arange(5)
    kr, ur = keys[ok_r.all(1)].ravel(), uv_r[ok_r.all(1)].reshape(-1, 2)
    kt, ut = keys[ok_t.all(1)].ravel(), uv_t[ok_t.all(1)].reshape(-1, 2)
    ur = ur + rng.normal(0, noise_rgb, ur.shape)
    ut = ut + rng.normal(0, noise_thermal, ut.shape)
    return match_keypoints(kr, ur, kt, ut, rig.rgb, rig.thermal, name=name)


def board_pairs(rig, n, seed, **kw):
    rng = np.random.default_rng(seed)
    return [project_view(rig, rig.board, Rb, tb, rng, name=f"view_{i:03d}", **kw)
            for i, (Rb, tb) in enumerate(rig.board_poses(n, seed=seed))]


def facade_pairs(rig, n, seed, noise_rgb=0.15):
    rng = np.random.default_rng(seed)
    fb = facade_board()
    out = []
    for i, d in enumerate(np.linspace(20, 40, n)):
        Rb, tb = rig.facade_pose(float(d), rng, fb)
        out.append(project_view(rig, fb, Rb, tb, rng, noise_rgb=noise_rgb, noise_thermal=0.0, name=f"scene_{i}"))
    return out


def rot_err_deg(Ra, Rb):
    return math.degrees(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0]))


@pytest.fixture(scope="module")
def rig0():
    return make_rig(seed=0)


@pytest.fixture(scope="module")
def exact0(rig0):
    return board_pairs(rig0, 20, seed=3), facade_pairs(rig0, 5, seed=4)


# --------------------------------------------------------------------------------------------- pairing
def _touch(folder, *names):
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")
    return folder


def test_pair_by_stem_lists_unpaired(tmp_path):
    rgb = _touch(tmp_path / "rgb", "a.jpg", "b.JPG", "c.jpg", "notes.txt")
    th = _touch(tmp_path / "th", "a.png", "b.png", "d.png")
    res = pair_images(rgb, th)
    assert [(p.name, p.rgb.name, p.thermal.name) for p in res.pairs] == [("a", "a.jpg", "a.png"),
                                                                         ("b", "b.JPG", "b.png")]
    assert [p.name for p in res.unpaired_rgb] == ["c.jpg"]
    assert [p.name for p in res.unpaired_thermal] == ["d.png"]
    text = res.describe_unpaired()
    assert "c.jpg" in text and "d.png" in text and "no thermal image" in text
    assert res.method == "stem"


def test_pair_ignores_camera_words(tmp_path):
    rgb = _touch(tmp_path / "rgb", "0001_rgb.jpg", "0002_visible.jpg")
    th = _touch(tmp_path / "th", "0001_ir.png", "0002_thermal.tiff")
    res = pair_images(rgb, th)
    assert [p.name for p in res.pairs] == ["0001_rgb", "0002_visible"]
    assert not res.unpaired


def test_pair_dji_one_folder(tmp_path):
    d = _touch(tmp_path / "dji", "DJI_20240101120000_0001_T.JPG", "DJI_20240101120000_0001_W.JPG",
               "DJI_20240101120000_0001_Z.JPG", "DJI_20240101120005_0002_T.JPG", "DJI_20240101120005_0002_V.JPG",
               "DJI_20240101120009_0003_W.JPG", "random.jpg")
    res = pair_images(d)
    assert res.method == "dji"
    assert [(p.name, p.rgb.name[-5:], p.thermal.name[-5:]) for p in res.pairs] == [
        ("DJI_20240101120000_0001", "W.JPG", "T.JPG"), ("DJI_20240101120005_0002", "V.JPG", "T.JPG")]
    un = {p.name: res.notes[p] for p in res.unpaired_rgb}
    assert "another camera (_Z)" in un["DJI_20240101120000_0001_Z.JPG"]
    assert "no thermal" in un["DJI_20240101120009_0003_W.JPG"]
    assert [p.name for p in res.unknown] == ["random.jpg"]
    # Prefer zoom when asked.
    res_z = pair_images(d, rgb_suffixes=("Z", "W"))
    assert res_z.pairs[0].rgb.name.endswith("_Z.JPG")


def test_pair_dji_two_folders(tmp_path):
    rgb = _touch(tmp_path / "rgb", "DJI_20240101120000_0001_W.JPG", "DJI_20240101120000_0002_T.JPG")
    th = _touch(tmp_path / "th", "DJI_20240101120000_0001_T.JPG")
    res = pair_images(rgb, th)
    assert len(res.pairs) == 1
    assert "thermal image by its DJI name" in res.notes[res.unpaired_rgb[0]]


def test_pair_manifest(tmp_path):
    rgb = _touch(tmp_path / "rgb", "x1.jpg", "x2.jpg", "extra.jpg")
    th = _touch(tmp_path / "th", "y1.png", "y2.png")
    m = tmp_path / "pairs.csv"
    m.write_text("# comment\nthermal,rgb,name\ny1.png,x1.jpg,first\n\ny2.png,x2.jpg,\n")
    res = pair_images(rgb, th, manifest=m)
    assert res.method == "manifest"
    assert [(p.name, p.rgb.name, p.thermal.name) for p in res.pairs] == [("first", "x1.jpg", "y1.png"),
                                                                         ("x2", "x2.jpg", "y2.png")]
    assert [p.name for p in res.unpaired_rgb] == ["extra.jpg"]
    assert "not in the manifest" in res.notes[res.unpaired_rgb[0]]
    # No header, absolute paths, and the errors name the manifest line.
    m2 = tmp_path / "abs.csv"
    m2.write_text(f"{rgb / 'x1.jpg'},{th / 'y1.png'}\n{rgb / 'x2.jpg'},{th / 'missing.png'}\n")
    with pytest.raises(PairingError, match=r"abs\.csv:2: thermal image .*missing\.png"):
        pair_images(None, None, manifest=m2)
    m3 = tmp_path / "dup.csv"
    m3.write_text("x1.jpg,y1.png\nx1.jpg,y2.png\n")
    with pytest.raises(PairingError, match=r"dup\.csv:2: .*x1\.jpg is already paired on line 1"):
        pair_images(rgb, th, manifest=m3)


def test_pair_missing_folder(tmp_path):
    with pytest.raises(PairingError, match="nowhere: no such folder"):
        pair_images(tmp_path / "nowhere", tmp_path)


# ------------------------------------------------------------------------------------ correspondences
def test_match_keypoints_intersects_and_undistorts(rig0):
    kr = np.array([7, 3, 5, 9])
    ur = np.array([[100.0, 200], [300, 400], [500, 600], [700, 800]])
    kt = np.array([5, 3, 11])
    ut = np.array([[50.0, 60], [70, 80], [90, 100]])
    p = match_keypoints(kr, ur, kt, ut, rig0.rgb, rig0.thermal, name="p")
    assert p.keys.tolist() == [3, 5]
    np.testing.assert_allclose(p.rgb_px, [[300, 400], [500, 600]])
    np.testing.assert_allclose(p.thermal_px, [[70, 80], [50, 60]])
    np.testing.assert_allclose(p.rgb_und, rig0.rgb.undistort_points(p.rgb_px))
    np.testing.assert_allclose(rig0.thermal.distort_points(p.thermal_und), p.thermal_px, atol=1e-6)
    assert len(p.rgb_all[0]) == 4 and len(p.thermal_all[0]) == 3


# ------------------------------------------------------------------------------------- paper's method
def test_hartley_normalization():
    p = np.random.default_rng(0).uniform(0, 500, (40, 2))
    T, S = hartley_normalization(p)
    q = (np.c_[p, np.ones(len(p))] @ (S @ T).T)[:, :2]
    np.testing.assert_allclose(q.mean(0), 0, atol=1e-12)
    assert np.mean(np.linalg.norm(q, axis=1)) == pytest.approx(1.0)
    assert S[0, 0] == S[1, 1] and S[2, 2] == 1 and T[0, 0] == 1


def test_paper_dlt_single_pair_matches_findhomography(rig0, exact0):
    pairs, _ = exact0
    exact = board_pairs(rig0, 1, seed=3, noise_rgb=0.0, noise_thermal=0.0)[0]
    ph = homography_paper([exact], rig0.rgb.image_size, rig0.thermal.image_size)
    H_cv, _ = cv2.findHomography(exact.rgb_und, exact.thermal_und, 0)
    np.testing.assert_allclose(ph.pair_H[0], H_cv / H_cv[2, 2], rtol=1e-4, atol=1e-7)
    mapped = cv2.perspectiveTransform(exact.rgb_und.reshape(-1, 1, 2), ph.pair_H[0]).reshape(-1, 2)
    assert np.abs(mapped - exact.thermal_und).max() < 1e-5
    # With noise, the algebraic (paper) and OpenCV's refined fits agree to a small fraction of the noise.
    p = pairs[0]
    ph = homography_paper([p], rig0.rgb.image_size, rig0.thermal.image_size)
    H_cv, _ = cv2.findHomography(p.rgb_und, p.thermal_und, 0)
    a = cv2.perspectiveTransform(p.rgb_und.reshape(-1, 1, 2), ph.pair_H[0]).reshape(-1, 2)
    b = cv2.perspectiveTransform(p.rgb_und.reshape(-1, 1, 2), H_cv).reshape(-1, 2)
    assert np.abs(a - b).max() < 0.02


def test_paper_general_homography_algebra(rig0, exact0):
    pairs, _ = exact0
    ph = homography_paper(pairs, rig0.rgb.image_size, rig0.thermal.image_size)
    # Eq. 14/16: the Hadamard quotient is the per-pair scale ratio, averaged; eq. 17 and 18 as written.
    ratios = [S_r[0, 0] / S_t[0, 0] for S_r, S_t in zip(ph.S_rgb, ph.S_thermal, strict=True)]
    np.testing.assert_allclose(ph.S_G_HMD, np.diag([np.mean(ratios), np.mean(ratios), 1.0]))
    np.testing.assert_allclose(ph.S_G_rgb, ph.S_G_HMD * ph.S_G_thermal)
    H = np.linalg.inv(ph.T_G_thermal) @ np.linalg.inv(ph.S_G_thermal) @ ph.H_tilde @ ph.S_G_rgb @ ph.T_G_rgb
    np.testing.assert_allclose(ph.H_G, H / H[2, 2])
    # Eq. 13: thermal corners normalize to mean distance 1 around the image centre.
    w, h = rig0.thermal.image_size
    assert ph.T_G_thermal[:2, 2] == pytest.approx([-(w / 2 - 0.5), -(h / 2 - 0.5)])
    assert ph.S_G_thermal[0, 0] == pytest.approx(1 / math.hypot(w / 2, h / 2))
    # The stacked A's null vector: every pair's normalized points map through H_tilde with small residual.
    assert ph.singular_values[-1] < 1e-2 * ph.singular_values[-2]
    assert ph.n_points == sum(len(p) for p in pairs) and len(ph.pair_H) == len(pairs)


def test_paper_general_homography_exact_for_centred_similarity():
    """With no rotation, centred principal points and a scene at infinity, eq. 18 is exact."""
    K_r = np.array([[2000.0, 0, 1199.5], [0, 2000, 899.5], [0, 0, 1]])
    K_t = np.array([[700.0, 0, 319.5], [0, 700, 255.5], [0, 0, 1]])
    rgb = CameraModel((2400, 1800), K_r, np.zeros(5))
    th = CameraModel((640, 512), K_t, np.zeros(5))
    H_true = K_t @ np.linalg.inv(K_r)
    rng = np.random.default_rng(1)
    pairs = []
    for i in range(4):
        u = rng.uniform([300, 300], [2100, 1500], (30, 2))
        v = cv2.perspectiveTransform(u.reshape(-1, 1, 2), H_true).reshape(-1, 2)
        pairs.append(match_keypoints(np.arange(30), u, np.arange(30), v, rgb, th, name=f"p{i}"))
    ph = homography_paper(pairs, rgb.image_size, th.image_size)
    np.testing.assert_allclose(ph.H_tilde, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(ph.H_G, H_true, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 7])
def test_paper_far_error_is_the_image_centre_offset(seed):
    """Why H_G is several px off on far scenes: per-pair centring removes all translation from H̃, so H_G
    sends the RGB image centre to the thermal image centre. Its error is where the true homography sends
    the RGB centre (rig rotation, principal points), not the baseline's parallax (< 1 px at 20-40 m)."""
    rig = make_rig(seed=seed)
    ph = homography_paper(board_pairs(rig, 16, seed=3), rig.rgb.image_size, rig.thermal.image_size)
    e = np.concatenate([registration_errors(ph.H_G, rig.rgb, rig.thermal, p.rgb_px, p.thermal_px)
                        for p in facade_pairs(rig, 4, seed=4)])
    (W, H), (w, h) = rig.rgb.image_size, rig.thermal.image_size
    H_far = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, 30.0)
    centre = cv2.perspectiveTransform(np.array([[[W / 2 - 0.5, H / 2 - 0.5]]]), H_far).reshape(2)
    offset = np.array([w / 2 - 0.5, h / 2 - 0.5]) - centre
    assert np.linalg.norm(offset) > 5
    np.testing.assert_allclose(e.mean(axis=0), offset, atol=1.0)
    parallax = rig.thermal.K[0, 0] * np.linalg.norm(rig.t) / 20.0
    assert parallax < 1.0 < error_stats(e)["rms"] / 5


# ------------------------------------------------------------------------------------------ H(d)
def test_homography_for_distance_registers_facades_exactly(rig0):
    fac = facade_pairs(rig0, 3, seed=9, noise_rgb=0.0)
    for p, d in zip(fac, np.linspace(20, 40, 3), strict=True):
        H = homography_from_extrinsics(rig0.rgb.K, rig0.thermal.K, rig0.R, rig0.t, float(d))
        e = registration_errors(H, rig0.rgb, rig0.thermal, p.rgb_px, p.thermal_px)
        assert np.abs(e).max() < 1e-5
        # At infinity the error is the parallax f * t_xy / d (t_z/d changes the scale a little too).
        e_inf = registration_errors(homography_from_extrinsics(rig0.rgb.K, rig0.thermal.K, rig0.R, rig0.t, None),
                                    rig0.rgb, rig0.thermal, p.rgb_px, p.thermal_px)
        expected = rig0.thermal.K[0, 0] * np.linalg.norm(rig0.t[:2]) / d
        assert np.median(np.linalg.norm(e_inf, axis=1)) == pytest.approx(expected, rel=0.15)


# ------------------------------------------------------------------------------------------ extrinsics
def test_extrinsics_exact_projections(rig0, exact0):
    pairs, _ = exact0
    res = solve_extrinsics(pairs, rig0.rgb, rig0.thermal, rig0.board)
    assert rot_err_deg(res.R, rig0.R) < 0.02
    assert np.linalg.norm(res.t - rig0.t) < 0.5e-3
    assert not res.rejected and res.method in ("stereo", "joint")
    for m in ("stereo", "joint"):
        c = res.candidates[m]
        assert c["available"] and c["check_rms_px"] < 0.3
        assert rot_err_deg(c["R"], rig0.R) < 0.02 and np.linalg.norm(c["t_m"] - rig0.t) < 0.5e-3


def test_extrinsics_rejects_outlier_pairs(rig0):
    pairs = board_pairs(rig0, 14, seed=5)
    rng = np.random.default_rng(6)
    # Two pairs whose thermal frame was taken after the rig (or board) moved: 3 cm and 1 degree off.
    R_bad = cv2.Rodrigues(np.array([0.0, 0.0175, 0.0]))[0] @ rig0.R
    for j, (Rb, tb) in zip((2, 9), rig0.board_poses(14, seed=5)[2:10:7], strict=True):
        pairs[j] = project_view(rig0, rig0.board, Rb, tb, rng, name=pairs[j].name, thermal_R=R_bad,
                                thermal_t=rig0.t + [0.03, 0.0, 0.0])
    res = solve_extrinsics(pairs, rig0.rgb, rig0.thermal, rig0.board)
    assert sorted(res.rejected) == ["view_002", "view_009"]
    assert all(v > 5 for v in res.rejected.values())
    assert rot_err_deg(res.R, rig0.R) < 0.03 and np.linalg.norm(res.t - rig0.t) < 1e-3


def test_extrinsics_mixed_lens_models():
    """A fisheye thermal lens beside a pinhole RGB: stereoCalibrate cannot mix them, the joint solver can."""
    base = make_rig(seed=2)
    f = base.thermal.K[0, 0]
    th = CameraModel(base.thermal.image_size, base.thermal.K, [-0.05, 0.01, 0.0, 0.0], model="fisheye")
    rig = SyntheticRig(base.rgb, th, base.R, base.t, board=base.board)
    assert f > 0
    pairs = board_pairs(rig, 12, seed=7)
    res = solve_extrinsics(pairs, rig.rgb, rig.thermal, rig.board)
    assert res.method == "joint" and not res.candidates["stereo"]["available"]
    assert rot_err_deg(res.R, rig.R) < 0.03 and np.linalg.norm(res.t - rig.t) < 1e-3


# ------------------------------------------------------------------------------------------ evaluation
def test_holdout_split():
    names = [f"p{i}" for i in range(20)]
    fit, held = holdout_split(names, 0.25, seed=1)
    assert len(held) == 5 and len(fit) == 15 and not set(fit) & set(held)
    assert holdout_split(names, 0.25, seed=1) == (fit, held)
    assert holdout_split(names, 0.0) == (list(range(20)), [])
    assert holdout_split(names[:3], 0.5) == ([0, 1, 2], [])  # keeps 3 pairs for the fit
    with pytest.raises(ValueError, match="holdout"):
        holdout_split(names, 1.0)


def test_error_stats():
    d = np.array([[3.0, 0.0], [0.0, 4.0], [-3.0, 0.0], [0.0, -4.0]])
    s = error_stats(d)
    assert s["rms_x"] == pytest.approx(math.sqrt(4.5)) and s["rms_y"] == pytest.approx(math.sqrt(8))
    assert s["rms"] == pytest.approx(math.sqrt(12.5)) and s["max"] == 4 and s["mean_x"] == 0
    assert error_stats(np.zeros((0, 2))) == {"n_points": 0}


def _check_rig_result(rig, pairs, facades, max_paper_far=None):
    res = calibrate_rig(pairs, rig.rgb, rig.thermal, rig.board, distance_m=30.0, holdout=0.25, checks=facades)
    cal = res.calibration
    assert set(res.fit_pairs).isdisjoint(res.heldout_pairs) and len(res.heldout_pairs) == round(0.25 * len(pairs))
    assert rot_err_deg(cal.extrinsics.R, rig.R) < 0.03
    assert np.linalg.norm(cal.extrinsics.t_m - rig.t) < 1e-3
    far = cal.errors["checks"]["homography"]["overall"]
    paper_far = cal.errors["checks"]["homography_paper"]["overall"]
    assert far["rms"] < 0.5
    assert paper_far["rms"] > 3.0  # the paper's H_G has no translation of its own: several px off
    reg = cal.errors["registration"]
    assert reg["board_plane"]["overall"]["rms"] < 0.5  # held-out boards through R, t and their own plane
    # At 30 m the near boards are off by their parallax, f * |t| (1/d_board - 1/30) ~ several px.
    assert reg["homography"]["overall"]["rms"] > 2.0
    return res


def test_calibrate_rig_exact_projections(rig0, exact0, tmp_path):
    pairs, facades = exact0
    res = _check_rig_result(rig0, pairs, facades)
    cal = res.calibration
    e = cal.errors
    assert e["evaluated_on"] == "held-out pairs"
    assert {p["pair"] for p in e["registration"]["homography"]["per_pair"]} == set(res.heldout_pairs)
    assert len(e["registration"]["homography_paper"]["dx"]) == e["registration"]["homography_paper"][
        "overall"]["n_points"]
    assert e["board_distance_m"]["min"] > 1.0 and e["board_distance_m"]["max"] < 3.0
    assert cal.homography.distance_m == 30.0 and cal.homography_paper is not None
    # The file round-trips and keeps what the report needs.
    path = save_calibration(cal, tmp_path / "calibration.json")
    back = load_calibration(path)
    np.testing.assert_allclose(back.homography.H, cal.homography.H)
    np.testing.assert_allclose(back.homography_paper.H, cal.homography_paper.H)
    np.testing.assert_allclose(back.homography_for(20.0), homography_from_extrinsics(
        cal.rgb.K, cal.thermal.K, cal.extrinsics.R, cal.extrinsics.t_m, 20.0))
    assert back.errors["checks"]["homography"]["overall"]["rms"] == pytest.approx(
        e["checks"]["homography"]["overall"]["rms"])
    json.loads(path.read_text())
    table = format_summary(back)
    assert "homography (extrinsics, d = 30 m)" in table and "homography_paper (paper eq. 18)" in table
    assert "check scene" in table


def test_calibrate_rig_second_rig():
    rig = make_rig(seed=7, baseline_m=0.03, rgb_size=(2000, 1500), thermal_size=(384, 288))
    _check_rig_result(rig, board_pairs(rig, 16, seed=8), facade_pairs(rig, 4, seed=9))


def test_paper_sweep_scales():
    assert PAPER_SWEEP_SCALES[0] == 0.9 and PAPER_SWEEP_SCALES[-1] == 0.1 and len(PAPER_SWEEP_SCALES) == 17
    assert np.allclose(np.diff(PAPER_SWEEP_SCALES), -0.05)


# ============================================================================ end to end: rendered images
# Two rigs: A = the default synthetic rig (seed 0) with a smaller RGB sensor to keep the tests quick;
# B = another seed, RGB size, 3 cm baseline and the paper's 5x7 board with two holes.
PAPER_BOARD = Board(rows=5, cols=7, tag_size_m=0.08, tag_spacing_m=0.024, excluded_ids=(12, 22), name="paper")


def _calibrate_flight(out, extra=()):
    cal = out / "calibration.json"
    rc = main(["calibrate", "--board", str(out / "board.yaml"), "--rgb", str(out / "board/rgb"),
               "--thermal", str(out / "board/thermal"), "--out", str(cal), "--distance-m", "30",
               "--check-rgb", str(out / "facade/rgb"), "--check-thermal", str(out / "facade/thermal"),
               "--check-board", str(out / "facade_board.yaml"), "--no-progress", *extra])
    assert rc == 0
    return load_calibration(cal)


@pytest.fixture(scope="session")
def flight_a(tmp_path_factory):
    out = generate_dataset(tmp_path_factory.mktemp("rig_a"), n_board=14, n_facade=3, seed=0,
                           rgb_size=(1600, 1200), progress=False)
    return out, _calibrate_flight(out), load_ground_truth(out)


@pytest.fixture(scope="session")
def flight_b(tmp_path_factory):
    out = generate_dataset(tmp_path_factory.mktemp("rig_b"), n_board=12, n_facade=3, seed=5,
                           rgb_size=(2000, 1500), baseline_m=0.03, board=PAPER_BOARD, progress=False)
    return out, _calibrate_flight(out), load_ground_truth(out)


def far_scene_errors(flight_dir, cal, truth):
    """End to end on the facades: detected RGB corner → undistort → H → distort vs the *true* thermal pixel."""
    from rgbt.detect import detect_file

    fboard = load_board(flight_dir / "facade_board.yaml")
    out = {"homography": [], "homography_paper": []}
    for rec in truth["images"]:
        if rec["kind"] != "facade":
            continue
        det = detect_file(flight_dir / rec["rgb"], fboard, camera="rgb")
        k, uv = det.keypoints(include_centres=True)
        kt = (5 * rec["thermal_ids"][:, None] + np.arange(5)).ravel()
        common, i, j = np.intersect1d(k, kt, return_indices=True)
        assert len(common) >= 20, f"{rec['rgb']}: only {len(common)} points"
        true_t = rec["thermal_all"].reshape(-1, 2)[j]
        for name, H in (("homography", cal.homography.H), ("homography_paper", cal.homography_paper.H)):
            out[name].append(registration_errors(H, cal.rgb, cal.thermal, uv[i], true_t))
    return {k: error_stats(np.concatenate(v)) for k, v in out.items()}


@pytest.mark.parametrize("flight", ["flight_a", "flight_b"])
def test_end_to_end_synthetic_rig(flight, request):
    flight_dir, cal, truth = request.getfixturevalue(flight)
    rig = truth["rig"]
    # Extrinsics within 0.3 degrees and 3 mm of the truth.
    assert rot_err_deg(cal.extrinsics.R, rig.extrinsics.R) < 0.3
    assert np.linalg.norm(cal.extrinsics.t_m - rig.extrinsics.t_m) < 3e-3
    # Far scenes (20-40 m) through the default homography for 30 m: within 0.5 px RMS, end to end.
    far = far_scene_errors(flight_dir, cal, truth)
    assert far["homography"]["rms"] < 0.5, far
    # The paper's method on the same scenes: several pixels off.
    assert far["homography_paper"]["rms"] > 3.0, far
    # What the file records: held-out evaluation for every homography, the checks, the evidence.
    e = cal.errors
    assert e["evaluated_on"] == "held-out pairs" and e["holdout"]["heldout_pairs"]
    assert not set(e["holdout"]["heldout_pairs"]) & set(e["extrinsics"]["inlier_pairs"])
    assert e["registration"]["board_plane"]["overall"]["rms"] < 0.6
    assert e["checks"]["homography"]["overall"]["rms"] < 0.6
    assert e["checks"]["homography_paper"]["overall"]["rms"] > 3.0
    for cam in ("rgb", "thermal"):
        assert e[cam]["per_view"] and 0 < e[cam]["coverage"]["fraction"] <= 1
    assert cal.homography.distance_m == 30.0 and cal.inputs_hash and cal.versions["rgbt"]
    assert cal.extra["sample_pair"]["kind"] == "check"


def test_end_to_end_report(flight_a, tmp_path):
    flight_dir, _, _ = flight_a
    assert main(["report", str(flight_dir / "calibration.json"), "--out", str(tmp_path / "rep")]) == 0
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"errors_scatter.png", "per_view_rms.png", "coverage.png", "overlay.png", "report.txt"} <= names


def test_resize_sweep(flight_a):
    from rgbt.detect import detect
    from rgbt.rig import format_sweep, pair_images, pair_points, resize_sweep

    flight_dir, cal, _ = flight_a
    board = load_board(flight_dir / "board.yaml")
    pairs = pair_images(flight_dir / "board/rgb", flight_dir / "board/thermal").pairs[:4]
    from rgbt.detect import detect_file

    th = {}
    for pr in pairs:
        k, uv = detect_file(pr.thermal, board, camera="thermal").keypoints(include_centres=True)
        th[pr.name] = (k, uv)
    rows = resize_sweep(pairs, cal.rgb, cal.thermal, th,
                        lambda img: detect(img, board, camera="rgb").keypoints(include_centres=True),
                        scales=(0.9, 0.5, 0.1), heldout=[pairs[-1].name])
    assert [r["scale"] for r in rows] == [0.9, 0.5, 0.1]
    assert rows[0]["points"] > 0 and rows[0]["baseline"]["rms"] < 1.0
    assert rows[0]["general_on"] == "held-out pairs"
    assert rows[-1]["points"] <= rows[0]["points"]  # 10 % of 1600 px leaves few tags readable
    text = format_sweep(rows)
    assert "0.90" in text and "0.10" in text
    # pair_points on the same detections matches what the sweep found at (almost) full size.
    pp = pair_points(detect_file(pairs[0].rgb, board, camera="rgb"), detect_file(pairs[0].thermal, board,
                                                                                 camera="thermal"),
                     cal.rgb, cal.thermal)
    assert len(pp) > 0


# ------------------------------------------------------------------------------------------- CLI inputs
def test_calibrate_help_documents_every_option(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    p = sub.choices["calibrate"]
    for action in p._actions:
        assert action.help and action.help.strip(), action.option_strings
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    text = capsys.readouterr().out
    for opt in ("--board", "--rgb", "--thermal", "--out", "--distance-m", "--model-rgb", "--model-thermal",
                "--sweep", "--manifest", "--holdout", "--extrinsics", "--rgb-camera", "--check-rgb"):
        assert opt in text


def _mini_flight(flight_dir, tmp, n=3):
    """A copy of the first ``n`` board pairs of a flight, plus the true cameras as one-camera files."""
    import shutil

    from rgbt.intrinsics import save_camera

    rgb, th = tmp / "rgb", tmp / "thermal"
    rgb.mkdir()
    th.mkdir()
    for i in range(n):
        shutil.copy(flight_dir / f"board/rgb/view_{i:03d}.jpg", rgb)
        shutil.copy(flight_dir / f"board/thermal/view_{i:03d}.png", th)
    truth = load_ground_truth(flight_dir)["rig"]
    save_camera(truth.rgb, tmp / "rgb_cam.json")
    save_camera(truth.thermal, tmp / "thermal_cam.json")
    return rgb, th


def _run(capsys, *argv):
    rc = main(["calibrate", *map(str, argv), "--no-progress"])
    return rc, capsys.readouterr().err


def test_calibrate_bad_inputs(flight_a, tmp_path, capsys):
    flight_dir, _, _ = flight_a
    rgb, th = _mini_flight(flight_dir, tmp_path)
    board = flight_dir / "board.yaml"
    cams = ["--rgb-camera", tmp_path / "rgb_cam.json", "--thermal-camera", tmp_path / "thermal_cam.json"]
    out = tmp_path / "cal.json"
    # Unpaired files: listed by name; --strict stops.
    (rgb / "view_099.jpg").write_bytes((rgb / "view_000.jpg").read_bytes())
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, "--strict", *cams)
    assert rc == 2 and "view_099.jpg" in err and "no thermal image" in err
    (rgb / "view_099.jpg").unlink()
    # An unreadable calibration is named.
    bad = tmp_path / "broken.json"
    bad.write_text("{")
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, "--rgb-camera", bad)
    assert rc == 2 and "broken.json" in err
    # No common tags in any pair (the thermal images show nothing): every pair is named.
    blank = tmp_path / "blank"
    blank.mkdir()
    for p in th.iterdir():
        cv2.imwrite(str(blank / p.name), np.full((512, 640), 90, np.uint8))
    (blank / "lonely.png").write_bytes((blank / "view_000.png").read_bytes())
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", blank, "--out", out, *cams)
    assert rc == 2 and "no image pair has tags seen by both cameras" in err
    assert "view_000.jpg" in err and "view_002.png" in err
    assert "warning: 1 thermal file(s) without a partner" in err and "lonely.png" in err  # listed, not fatal
    # Mismatched image sizes within one camera: the odd file is named.
    img = cv2.imread(str(rgb / "view_001.jpg"))
    cv2.imwrite(str(rgb / "view_001.jpg"), cv2.resize(img, (800, 600)))
    rc, err = _run(capsys, "--board", board, "--rgb", rgb, "--thermal", th, "--out", out, *cams)
    assert rc == 2 and "do not all have the same size" in err and "view_001.jpg" in err and "800x600" in err
    # Nothing to pair at all.
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, err = _run(capsys, "--board", board, "--rgb", empty, "--thermal", th, "--out", out)
    assert rc == 2 and "no RGB/thermal image pairs" in err
    assert not out.exists()
