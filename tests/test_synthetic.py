"""The synthetic rig: true points are projections, rendered pixels match them, poses cover the frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import project_by_hand

from rgbt.board import Board
from rgbt.calibration import homography_from_extrinsics
from rgbt.errors import DatasetError
from rgbt.synthetic import load_ground_truth, make_rig, rotation_matrix


def test_true_points_are_projections_of_the_board(rig):
    pose = rig.board_poses(1, seed=3)[0]
    view = rig.render_board_view(pose, 0)
    assert len(view.ids) >= 10
    X = rig.board.tag_points(view.ids).reshape(-1, 3) @ pose[0].T + pose[1]
    # The truth from the lens equations written out by hand (the generator projects through cv2.projectPoints).
    assert rig.rgb.model == rig.thermal.model == "pinhole-radtan" and rig.thermal.dist_coeffs[0] < -0.2
    np.testing.assert_allclose(project_by_hand(rig.rgb, X).reshape(-1, 5, 2), view.rgb_points, atol=1e-7)
    Xt = X @ rig.R.T + rig.t
    np.testing.assert_allclose(project_by_hand(rig.thermal, Xt).reshape(-1, 5, 2), view.thermal_points, atol=1e-7)
    w, h = rig.thermal.image_size
    assert view.thermal_points[..., 0].min() >= 0 and view.thermal_points[..., 0].max() <= w - 1
    assert view.thermal_points[..., 1].min() >= 0 and view.thermal_points[..., 1].max() <= h - 1


def test_rendered_pixels_match_truth(rig):
    """The image shows the tag where the truth says: dark ink inside a tag corner, plate outside."""
    pose = rig.board_poses(1, seed=5)[0]
    view = rig.render_board_view(pose, 1)
    grey = view.rgb.mean(axis=2)
    tl, tr, br, bl, c = view.rgb_points[0]
    inward = (c - tl) / np.linalg.norm(c - tl)
    p_in = np.round(tl + inward * 4).astype(int)
    p_out = np.round(tl - inward * 4).astype(int)
    assert grey[p_in[1], p_in[0]] < 80 < 150 < grey[p_out[1], p_out[0]]
    # Thermal polarity is inverted: tag ink is warm (bright), the metal plate dark.
    th = view.thermal.astype(float)
    tl, _, _, _, c = view.thermal_points[0]
    inward = (c - tl) / np.linalg.norm(c - tl)
    p_in = np.round(tl + inward * 2.5).astype(int)
    p_out = np.round(tl - inward * 2.5).astype(int)
    assert th[p_in[1], p_in[0]] > th[p_out[1], p_out[0]] + 40


def test_facade_homography_is_exact(rig):
    """For a fronto-parallel facade at d, H(d) maps undistorted RGB corners onto undistorted thermal ones."""
    view = rig.render_facade_view(30.0, 0)
    assert len(view.ids) >= 20
    H = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, 30.0)
    # ... and H(d) is the plane-induced homography derived by hand, K_t (R + t nᵀ / d) K_rgb⁻¹ with n = z.
    by_hand = rig.thermal.K @ (rig.R + np.outer(rig.t, [0.0, 0.0, 1.0]) / 30.0) @ np.linalg.inv(rig.rgb.K)
    np.testing.assert_allclose(H / H[2, 2], by_hand / by_hand[2, 2], rtol=1e-12, atol=1e-12)
    u_r = rig.rgb.undistort_points(view.rgb_points.reshape(-1, 2))
    u_t = rig.thermal.undistort_points(view.thermal_points.reshape(-1, 2))
    p = np.c_[u_r, np.ones(len(u_r))] @ H.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], u_t, atol=1e-6)
    # ... while the homography at infinity is off by the parallax b*f/d (a fraction of a pixel here).
    H_inf = homography_from_extrinsics(rig.rgb.K, rig.thermal.K, rig.R, rig.t, None)
    p = np.c_[u_r, np.ones(len(u_r))] @ H_inf.T
    err = np.linalg.norm(p[:, :2] / p[:, 2:] - u_t, axis=1)
    expected = np.linalg.norm(rig.t[:2]) * rig.thermal.K[0, 0] / 30.0
    assert err.mean() == pytest.approx(expected, rel=0.1)


def test_poses_reach_every_region_of_the_thermal_frame(rig):
    poses = rig.board_poses(18, seed=1)
    w, h = rig.thermal.image_size
    hits = np.zeros((3, 3), bool)
    for R_b, t_b in poses:
        R_t, t_t = rig.to_camera("thermal", R_b, t_b)
        c = np.array([*np.asarray(rig.board.size_m) / 2, 0.0])
        uv = project_by_hand(rig.thermal, (R_t @ c + t_t)[None])[0]
        hits[min(int(uv[1] / h * 3), 2), min(int(uv[0] / w * 3), 2)] = True
        assert 1.2 <= (R_b @ c + t_b)[2] <= 2.6 + 1e-9
    assert hits.all()


def test_rigs_differ_by_seed_and_respect_baseline():
    a, b = make_rig(seed=1, rgb_size=(1200, 900)), make_rig(seed=2, rgb_size=(1200, 900), baseline_m=0.05)
    assert not np.allclose(a.rgb.K, b.rgb.K)
    assert 0.02 <= np.linalg.norm(a.t) <= 0.03
    assert np.linalg.norm(b.t) == pytest.approx(0.05)
    R = rotation_matrix(0.1, -0.2, 0.3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_generated_flight_layout(flight_dir, flight_truth):
    assert (flight_dir / "board.yaml").is_file() and (flight_dir / "facade_board.yaml").is_file()
    rgb = sorted((flight_dir / "board" / "rgb").glob("*.jpg"))
    th = sorted((flight_dir / "board" / "thermal").glob("*.png"))
    assert [p.stem for p in rgb] == [p.stem for p in th] and len(rgb) == 24
    kinds = [r["kind"] for r in flight_truth["images"]]
    assert kinds.count("board") == 24 and kinds.count("facade") == 4
    calib = flight_truth["rig"]
    assert calib.extrinsics is not None and 0.02 <= calib.extrinsics.baseline_m <= 0.03
    facade_d = [r["distance_m"] for r in flight_truth["images"] if r["kind"] == "facade"]
    assert min(facade_d) == pytest.approx(20.0) and max(facade_d) == pytest.approx(40.0)


def test_bad_ground_truth_files_are_named(tmp_path):
    with pytest.raises(DatasetError, match="ground_truth.json: cannot read synthetic ground-truth file"):
        load_ground_truth(tmp_path)
    p = tmp_path / "truth.json"
    p.write_text("{not json")
    with pytest.raises(DatasetError, match="truth.json: not valid JSON"):
        load_ground_truth(p)
    p.write_text(json.dumps({"schema": "rgbt.calibration/1"}))
    with pytest.raises(DatasetError, match="truth.json: not an rgbt synthetic ground-truth file"):
        load_ground_truth(p)
    p.write_text(json.dumps({"schema": "rgbt.synthetic-truth/1", "images": [{"ids": [1]}]}))
    with pytest.raises(DatasetError, match="truth.json: malformed synthetic ground truth"):
        load_ground_truth(p)


def test_board_textures_are_shared_by_rigs_and_bounded(monkeypatch):
    """``SyntheticRig._texture``: one texture per board and resolution level for every rig of the process (read-only,
    the same render as with a fresh cache); at most ``TEXTURE_CACHE_BYTES`` kept, the least recently used go first."""
    import rgbt.synthetic as syn

    monkeypatch.setattr(syn, "_TEXTURES", type(syn._TEXTURES)())
    kw = dict(rgb_size=(160, 120), thermal_size=(80, 64))
    a, b = make_rig(seed=4, **kw), make_rig(seed=4, **kw)
    pose = a.board_poses(1, seed=4)[0]
    first = a.render_board_view(pose, rng=1)
    n = len(syn._TEXTURES)
    assert n >= 1 and all(not t.flags.writeable for t, _ in syn._TEXTURES.values())
    tex = a._texture(a.board, 3000.0)[0]
    assert b._texture(b.board, 3000.0)[0] is tex  # another rig, the same board and level: the same array
    again = b.render_board_view(pose, rng=1)
    np.testing.assert_array_equal(again.rgb, first.rgb)
    np.testing.assert_array_equal(again.thermal, first.thermal)
    other = Board(rows=2, cols=3, tag_size_m=0.09, tag_spacing_m=0.027)  # another board: its own texture
    assert a._texture(other, 3000.0)[0] is not tex
    monkeypatch.setattr(syn, "TEXTURE_CACHE_BYTES", tex.nbytes)  # room for one texture of that size
    newest = a._texture(other, 1500.0)[0]
    kept = [t for t, _ in syn._TEXTURES.values()]
    assert kept[-1] is newest and all(t is not tex for t in kept)  # the oldest made room
    assert len(kept) == 1 or sum(t.nbytes for t in kept) <= tex.nbytes


def test_rays_by_newton_are_opencvs_undistortion():
    """``synthetic_raster._undistort_normalized`` (Newton on the pinhole distortion equations) gives OpenCV's
    undistorted rays; a lens model it does not handle (fisheye, tilt) and points where the lens model folds back (no
    ray maps there) are OpenCV's own answer, bit for bit."""
    from rgbt.calibration import CameraModel
    from rgbt.synthetic_raster import _undistort_normalized

    def both(cam, u, v):
        x, y = _undistort_normalized(cam, u, v)
        ref = cam.undistort_points(np.stack([u.ravel(), v.ravel()], axis=1), to_normalized=True)
        return np.stack([x.ravel(), y.ravel()], axis=1), ref

    th = make_rig(seed=0).thermal  # k1 = -0.38: the strongest lens of the synthetic rigs
    uu, vv = np.meshgrid(np.linspace(-0.5, th.width - 0.5, 161), np.linspace(-0.5, th.height - 0.5, 129))
    rational = CameraModel(th.image_size, th.K, [-0.3, 0.1, 1e-3, -1e-3, 0.01, 0.05, 0.01, 1e-3, 1e-3, -5e-4, 8e-4,
                                                 2e-4], model="pinhole-rational")  # with a thin prism
    for cam in (th, rational):
        got, ref = both(cam, uu, vv)
        assert np.abs(got - ref).max() < 5e-15  # measured 2.0e-15 (OpenCV stops at 1e-12 px: ~1e-15 here)
    ideal = CameraModel(th.image_size, th.K, [0, 0, 0, 0, 0])  # no distortion: the pinhole rays at once
    got, _ = both(ideal, uu, vv)
    np.testing.assert_allclose(got, np.stack([(uu.ravel() - th.K[0, 2]) / th.K[0, 0],
                                              (vv.ravel() - th.K[1, 2]) / th.K[1, 1]], axis=1), rtol=0, atol=1e-16)
    fisheye = CameraModel(th.image_size, th.K, [0.1, -0.05, 0.01, 0.0], model="fisheye")
    tilted = CameraModel(th.image_size, th.K, [-0.3, 0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.01, 0.0])
    for cam in (fisheye, tilted):
        got, ref = both(cam, uu, vv)
        np.testing.assert_array_equal(got, ref)
    # k1 = -0.6: the distorted radius r (1 - 0.6 r^2) peaks at 0.497; a pixel 0.6 out has no ray
    folded = CameraModel(th.image_size, th.K, [-0.6, 0, 0, 0, 0])
    f, cx = th.K[0, 0], th.K[0, 2]
    u = cx + f * np.array([0.3, 0.45, 0.6, 0.7])
    got, ref = both(folded, u, np.full(4, th.K[1, 2]))
    assert np.abs(got[:2] - ref[:2]).max() < 5e-15
    np.testing.assert_array_equal(got[2:], ref[2:])


def test_subsample_rays_are_opencvs_shared_read_only_and_bounded(monkeypatch):
    """``synthetic_raster.subsample_rays``: sub-sample (k, l) of pixel (i, j) at (i + (k + 0.5) / ss - 0.5, ...)
    undistorted by OpenCV; one read-only array pair per camera, shared by rigs of one seed; at most
    ``RAY_CACHE_BYTES`` kept (a camera over the budget is computed, not kept)."""
    import cv2

    import rgbt.synthetic_raster as raster

    monkeypatch.setattr(raster, "_RAYS", type(raster._RAYS)())
    a, b = make_rig(seed=3, rgb_size=(64, 48), thermal_size=(40, 32)), make_rig(seed=3, rgb_size=(64, 48),
                                                                               thermal_size=(40, 32))
    x, y = raster.subsample_rays(a.thermal, 3)
    assert x.shape == y.shape == (96, 120) and not x.flags.writeable and not y.flags.writeable
    uv = np.array([[0, 0], [5, 7], [119, 95]], float)  # sub-sample indices (column, row)
    px = (uv + 0.5) / 3 - 0.5
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), a.thermal.K, a.thermal.dist_coeffs,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    got = np.stack([x[uv[:, 1].astype(int), uv[:, 0].astype(int)], y[uv[:, 1].astype(int), uv[:, 0].astype(int)]], 1)
    assert np.abs(got - ref).max() < 1e-9
    assert raster.subsample_rays(b.thermal, 3)[0] is x  # another rig of the same seed: the same arrays
    budget = 2 * x.nbytes + 2 * 64 * 48 * 8  # the thermal pair (2 x 92 kB) and the RGB pair at ss=1 (2 x 25 kB)
    monkeypatch.setattr(raster, "RAY_CACHE_BYTES", budget)
    raster.subsample_rays(a.rgb, 1)
    assert len(raster._RAYS) == 2
    big = raster.subsample_rays(a.rgb, 4)  # 256x192 (786 kB): over the budget, computed, not kept, nothing evicted
    assert big[0].shape == (192, 256) and len(raster._RAYS) == 2
    raster.subsample_rays(a.rgb, 2)  # 128x96 (197 kB): the oldest pairs make room, the newest is kept
    assert [(k[1], k[-1]) for k in raster._RAYS] == [((64, 48), 2)]
    assert sum(p[0].nbytes + p[1].nbytes for p in raster._RAYS.values()) <= budget


@pytest.mark.parametrize("kind", ["board", "facade"])
def test_rendering_band_by_band_is_rendering_the_whole_image(monkeypatch, kind):
    """The shading works through bands of ``RENDER_BAND_ROWS`` sub-sample rows: the images are the same, byte for
    byte, as with one band over the whole image (supersampled thermal, plain and supersampled RGB; band sizes that
    are and are not multiples of the supersampling)."""
    import rgbt.synthetic as synthetic

    def render(rows: int, rgb_ss: int) -> tuple[np.ndarray, np.ndarray]:
        monkeypatch.setattr(synthetic, "RENDER_BAND_ROWS", rows)
        rig = make_rig(seed=2, rgb_size=(320, 240), thermal_size=(160, 128))
        rig.supersample["rgb"] = rgb_ss
        if kind == "board":
            view = rig.render_board_view(rig.board_poses(1, seed=2)[0], 7)
        else:
            view = rig.render_facade_view(25.0, 7)
        return view.rgb, view.thermal

    for rgb_ss in (1, 2):
        whole = render(10**6, rgb_ss)
        assert whole[0].std() > 5 and whole[1].std() > 5  # something was drawn
        for rows in (1, 7, 32):
            banded = render(rows, rgb_ss)
            assert np.array_equal(banded[0], whole[0]) and np.array_equal(banded[1], whole[1]), (rows, rgb_ss)
