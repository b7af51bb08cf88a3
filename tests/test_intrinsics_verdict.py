"""The quality verdict of ``calibrate_camera`` and of the rig (``rgbt.intrinsics.verdict``): good sets stay good
and keep every number, and a wrong board file, mirrored or too-similar views and wrongly paired images are named
in plain words."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import make_views, observe

from rgbt.board import Board, pattern_symmetries
from rgbt.calibration import CameraModel, RigCalibration
from rgbt.errors import CalibrationQualityError
from rgbt.intrinsics import calibrate_camera, load_camera, save_camera
from rgbt.intrinsics.mismatch import find_board_mismatch
from rgbt.intrinsics.quality import Verdict, check_calibration_quality, format_quality
from rgbt.intrinsics.verdict import THRESHOLDS, rig_verdict
from rgbt.rig import calibrate_rig, match_keypoints
from rgbt.synthetic import rotation_matrix

CHESS = Board(rows=6, cols=9, type="chessboard", square_size_m=0.05, name="chess-9x6")


@pytest.fixture(scope="module")
def thermal(rig):
    return rig.thermal


def _chess_views(cam: CameraModel, n: int, seed: int, noise_px: float = 0.2):
    """Exact projections (+ noise) of a 9x6 chessboard: (keys, uv) per view, and the poses."""
    rng = np.random.default_rng(seed)
    keys = np.arange(CHESS.rows * CHESS.cols)
    X = CHESS.keypoint_positions(keys)
    centre = X.mean(axis=0)
    w, h = cam.image_size
    views, poses = [], []
    while len(views) < n:
        tilt, phi = math.radians(rng.uniform(10, 40)), rng.uniform(0, 2 * math.pi)
        R = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-20, 20)))
        ray = cam.undistort_points(np.array([[rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h]]),
                                   to_normalized=True)[0]
        t = np.array([ray[0], ray[1], 1.0]) * rng.uniform(0.8, 1.2) - R @ centre
        uv = cam.project(X @ R.T + t)
        if np.all((uv >= 2) & (uv <= [w - 3, h - 3])):
            views.append((keys.copy(), uv + rng.normal(0, noise_px, uv.shape)))
            poses.append((R, t))
    return views, poses


# ----------------------------------------------------------------------------------------- good sets
def test_a_good_set_is_good_and_the_verdict_changes_no_number(thermal, tmp_path):
    board = Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027)
    views = make_views(thermal, board, n=24, seed=1)
    res = calibrate_camera(views, board, image_size=thermal.image_size)
    plain = calibrate_camera(views, board, image_size=thermal.image_size, quality_check=False)
    v = res.verdict
    assert v.status == "good" and v.reasons == [] and plain.verdict is None
    assert np.array_equal(res.camera.K, plain.camera.K) and np.array_equal(res.camera.dist_coeffs,
                                                                           plain.camera.dist_coeffs)
    assert res.rms_px == plain.rms_px and np.array_equal(res.per_view_rms_px, plain.per_view_rms_px)
    assert {k: x for k, x in res.camera.extra.items() if k != "quality"} == plain.camera.extra
    ev = v.evidence
    cv = ev["cross_validation"]
    assert cv["folds"] == 5 and 0.9 < cv["ratio"] < 1.3  # held-out views predicted as well as fitted ones
    assert ev["normal_spread_deg"] > 40 and ev["focal_rel_sigma"] < 0.005 and ev["coverage_fraction"] > 0.8
    # into the file and back
    save_camera(res.camera, tmp_path / "cam.json")
    q = load_camera(tmp_path / "cam.json").extra["quality"]
    assert q["status"] == "good" and q["evidence"]["cross_validation"]["folds"] == 5
    assert "quality: good" in res.summary() and "held-out views" in res.summary()


def test_a_good_chessboard_set_is_good(thermal):
    views, _ = _chess_views(thermal, 16, seed=2)
    res = calibrate_camera(views, CHESS, image_size=thermal.image_size)
    assert res.verdict.status in ("good", "poor"), res.verdict  # boards kept near the centre: coverage may be poor
    assert all(c in ("coverage",) for c in res.verdict.causes), res.verdict.reasons
    assert find_board_mismatch(views, CHESS) is None


# ------------------------------------------------------------------------------------ wrong board file
def _tag_views_with_foreign(cam, n=14, seed=4):
    """Detections of a 6x8 tag board as a detector sees them with a 5x7 board file: only ids 0-34 are kept
    (at their 6x8 positions) and the others are reported as ids the board does not have."""
    true = Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027)
    out = []
    for keys, uv in make_views(cam, true, n=n, seed=seed):
        ids = keys // 5
        keep = ids < 35
        out.append(_Det(keys[keep], uv[keep], cam.image_size, sorted(set(ids[~keep].tolist()))))
    return out


class _Det:
    """A minimal detection: keypoints, image size and the ids the detector saw but the board does not have."""

    def __init__(self, keys, uv, size, foreign):
        self._k, self._uv, self.image_size, self.path = keys, uv, size, None
        self.info = {"foreign_ids": foreign}

    def keypoints(self, include_centres=True):
        return self._k, self._uv


def test_a_wrong_board_file_fails_and_names_both_grids(thermal):
    file_board = Board(rows=5, cols=7, tag_size_m=0.09, tag_spacing_m=0.027)
    dets = _tag_views_with_foreign(thermal)
    res = calibrate_camera(dets, file_board, image_size=thermal.image_size)
    v = res.verdict
    assert v.failed and v.causes[0] == "board_mismatch", v.reasons
    assert "the board file says 5×7 tags but the detections fit a 6×8 grid" in v.reasons[0]
    assert "ids 35–47 are not on the file's board" in v.reasons[0]
    assert v.evidence["board_file"]["inferred_grid"] == [6, 8]
    assert res.rms_px > THRESHOLDS["rms_failed_px"]  # the fit itself is garbage too
    # A detector that does not report the ids the file lacks: the columns are still found.
    plain = [(d._k, d._uv) for d in dets]
    m = find_board_mismatch(plain, file_board)
    assert m.severity == "failed" and "a grid 8 tags wide (at least 5 rows)" in m.message


def test_ids_beyond_the_file_with_a_consistent_grid_are_poor_and_named(thermal):
    """The file lacks the board's last row: the calibration works (poor), the message names the ids."""
    file_board = Board(rows=5, cols=8, tag_size_m=0.09, tag_spacing_m=0.027)
    dets = [(k, uv, f"view_{i}.png") for i, (k, uv) in enumerate(make_views(
        thermal, Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027), n=16, seed=5))]
    res = calibrate_camera(dets, file_board, image_size=thermal.image_size)
    v = res.verdict
    assert v.status == "poor" and v.causes[0] == "board_mismatch", v.reasons
    assert "tag ids 40–47 that the board file (5×8 tags, ids 0–39) does not have" in v.reasons[0]
    assert "6×8 grid" in v.reasons[0]


def test_shifted_ids_name_first_id(thermal):
    true = Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027, first_id=3)
    file_board = Board(rows=6, cols=8, tag_size_m=0.09, tag_spacing_m=0.027)
    views = [(k, uv) for k, uv in make_views(thermal, true, n=10, seed=6)]
    m = find_board_mismatch(views, file_board)
    assert m is not None and m.kind == "offset" and m.severity == "failed"
    assert "top-left tag's id is 3 (the file says first_id 0)" in m.message


def test_point_grid_bigger_than_the_file_is_named():
    class Seen:
        def __init__(self, reason):
            self.reason, self.path, self.image_size = reason, None, (640, 480)

        def keypoints(self, include_centres=True):
            return np.zeros(0, np.int64), np.zeros((0, 2))

    why = ("found a checkerboard grid of 10 x 7 corners that does not fit the board's 6 x 9 inner corners "
           "(check rows/cols in the board file: they count inner corners)")
    m = find_board_mismatch([Seen(why) for _ in range(5)], CHESS)
    assert m.severity == "failed"
    assert "the board file says 6×9 inner corners but 5 view(s) show a 10×7 grid" in m.message


# --------------------------------------------------------------------------------- scrambled / similar
def test_mirrored_views_are_named(thermal):
    """A quarter of the views labelled mirrored (as OpenCV's ordering can come back): each still fits a pose,
    but one that shows the printed board from behind; the orientation is named."""
    views, _ = _chess_views(thermal, 16, seed=7)
    mirror = next(p for p in pattern_symmetries(CHESS, proper_only=False)[len(pattern_symmetries(CHESS)):])
    views = [(mirror[k], uv, f"view_{i:02d}.png") if i % 4 == 1 else (k, uv, f"view_{i:02d}.png")
             for i, (k, uv) in enumerate(views)]
    v = calibrate_camera(views, CHESS, image_size=thermal.image_size).verdict
    assert v.status in ("poor", "failed") and v.causes[0] == "orientation", v.reasons
    assert "views disagree about the grid's orientation: 4 view(s) are labelled mirrored" in v.reasons[0]
    assert "view_01.png" in v.reasons[0]


def test_too_similar_views_are_named(thermal, rig):
    """Every board held at the same tilt, near the same place: the focal length is barely observable."""
    rng = np.random.default_rng(0)
    board = rig.board
    centre = np.array([*np.asarray(board.size_m) / 2, 0.0])
    views = []
    for _ in range(12):
        R = rotation_matrix(math.radians(25 + rng.uniform(-1, 1)), math.radians(rng.uniform(-1, 1)),
                            math.radians(rng.uniform(-1, 1)))
        X = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 1.8 + rng.uniform(-0.05, 0.05)])
        views.append(observe(thermal, board, (R, X - R @ centre), rng, 0.25))
    v = calibrate_camera(views, board, image_size=thermal.image_size).verdict
    assert v.status in ("poor", "failed") and v.causes[0] == "similar_views", v.reasons
    assert v.reasons[0].startswith("the views are too similar: every board normal is within")
    assert v.evidence["normal_spread_deg"] < THRESHOLDS["normal_spread_poor_deg"]
    assert "focal_sigma" in v.causes  # the symptom it explains


def test_circle_centres_biased_by_distortion_are_named(thermal):
    """Circle-grid centres from a detector are centroids of the projected discs: under the strongly distorted
    thermal lens these lie up to ~1 px from the projected centres, far more than the fit's RMS."""
    board = Board(rows=4, cols=5, type="circles", spacing_m=0.09, extra={"circle_diameter_m": 0.07})
    keys = np.arange(20)
    X = board.keypoint_positions(keys)
    rng = np.random.default_rng(1)
    w, h = thermal.image_size
    dets = []
    while len(dets) < 12:
        tilt, phi = math.radians(rng.uniform(10, 45)), rng.uniform(0, 2 * math.pi)
        R = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-20, 20)))
        ray = thermal.undistort_points(np.array([[rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h]]),
                                       to_normalized=True)[0]
        t = np.array([ray[0], ray[1], 1.0]) * rng.uniform(0.45, 0.7) - R @ X.mean(0)
        uv = thermal.project(X @ R.T + t)
        if np.all((uv >= 15) & (uv <= [w - 16, h - 16])):
            dets.append(_Det(keys, uv + rng.normal(0, 0.05, uv.shape), thermal.image_size, []))
    v = calibrate_camera(dets, board).verdict
    assert v.status == "poor" and "circle_bias" in v.causes, v.reasons
    assert v.reasons[v.causes.index("circle_bias")].startswith("circle centres are biased by lens distortion")
    assert v.evidence["circle_bias"]["bias_max_px"] > 0.5 and v.evidence["circle_bias"]["circle_diameter_m"] == 0.07
    for d in dets:  # a detector that corrected its centres says so: no bias is assumed
        d.info["unbiased_centres"] = True
    assert "circle_bias" not in calibrate_camera(dets, board).verdict.causes


# ------------------------------------------------------------------------------------------------ rig
def _chess_pairs(rig, n, seed, flip=(), shift=()):
    """Exact chessboard projections in both cameras of the rig; ``flip``: pairs whose thermal labels are turned
    by 180°; ``shift``: pairs whose thermal image belongs to the next pair (wrongly paired)."""
    rng = np.random.default_rng(seed)
    keys = np.arange(CHESS.rows * CHESS.cols)
    X = CHESS.keypoint_positions(keys)
    turn = pattern_symmetries(CHESS)[1]
    views = []
    while len(views) < n:
        tilt, phi = math.radians(rng.uniform(10, 40)), rng.uniform(0, 2 * math.pi)
        R = rotation_matrix(tilt * math.sin(phi), tilt * math.cos(phi), math.radians(rng.uniform(-15, 15)))
        t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(1.2, 1.8)]) - R @ X.mean(0)
        ur = rig.rgb.project(X @ R.T + t)
        ut = rig.thermal.project((X @ R.T + t) @ rig.R.T + rig.t)
        ok = all(np.all((u >= 2) & (u <= np.array(c.image_size) - 3)) for u, c in ((ur, rig.rgb), (ut, rig.thermal)))
        if ok:
            views.append((ur + rng.normal(0, 0.15, ur.shape), ut + rng.normal(0, 0.1, ut.shape)))
    pairs = []
    for i, (ur, ut) in enumerate(views):
        kt = turn[keys] if i in flip else keys
        ut = views[(i + 1) % n][1] if i in shift else ut
        pp = match_keypoints(keys, ur, kt, ut, rig.rgb, rig.thermal, name=f"pair_{i:02d}")
        pp.rgb_all, pp.thermal_all = (keys, ur), (kt, ut)
        pairs.append(pp)
    return pairs


def test_rig_good_then_turned_and_wrongly_paired_pairs_are_named(rig):
    good = _chess_pairs(rig, 16, seed=8)
    calib = calibrate_rig(good, rig.rgb, rig.thermal, CHESS).calibration
    v = rig_verdict(calib, {"rgb": None, "thermal": None}, good, CHESS)
    assert v.status == "good" and v.evidence["cameras"] == {"rgb": "unknown", "thermal": "unknown"}
    assert v.evidence["board_plane_rms_px"] < 0.5

    turned = _chess_pairs(rig, 16, seed=8, flip=(2, 9, 13))
    calib = calibrate_rig(turned, rig.rgb, rig.thermal, CHESS).calibration
    v = rig_verdict(calib, {"rgb": None, "thermal": None}, turned, CHESS)
    assert v.status in ("poor", "failed") and v.causes[0] == "rig_orientation", v.reasons
    assert "views disagree about the grid's orientation: in 3 image pair(s)" in v.reasons[0]
    assert "after a 180° turn of the board" in v.reasons[0]

    shuffled = _chess_pairs(rig, 16, seed=8, shift=range(16))
    calib = calibrate_rig(shuffled, rig.rgb, rig.thermal, CHESS).calibration
    v = rig_verdict(calib, {"rgb": None, "thermal": None}, shuffled, CHESS)
    assert v.failed and v.causes[:2] == ["rig_pairs", "rig_registration"], v.reasons
    assert v.reasons[0].startswith("the image pairs do not agree on one rig pose") and "paired wrongly" in v.reasons[0]

    one = _chess_pairs(rig, 16, seed=8, shift=(3,))  # one wrongly paired image: named, the rig still good
    calib = calibrate_rig(one, rig.rgb, rig.thermal, CHESS).calibration
    v = rig_verdict(calib, {"rgb": None, "thermal": None}, one, CHESS)
    assert v.status == "poor" and v.reasons[0].startswith("1 of 16 image pairs disagree") and "pair_03" in v.reasons[0]
    assert v.evidence["board_plane_rms_px"] < 0.5


def test_rig_takes_the_worst_camera(rig):
    pairs = _chess_pairs(rig, 12, seed=9)
    calib = calibrate_rig(pairs, rig.rgb, rig.thermal, CHESS).calibration
    bad = Verdict("failed", ["the board file says 5×7 tags but the detections fit a 6×8 grid"], {}, ["board_mismatch"])
    v = rig_verdict(calib, {"rgb": {"status": "poor", "reasons": ["too few views reach the corners"]},
                            "thermal": bad}, pairs, CHESS)
    assert v.failed and v.evidence["cameras"] == {"rgb": "poor", "thermal": "failed"}
    assert v.reasons[0] == ("the thermal camera's calibration failed its quality check: the board file says 5×7 "
                            "tags but the detections fit a 6×8 grid")


# --------------------------------------------------------------------------------- files and refusal
def test_check_calibration_quality_refuses_a_failed_file(rig):
    calib = rig.calibration()
    assert check_calibration_quality(calib) == "unknown"
    calib.extra["quality"] = {"status": "poor", "reasons": ["too few views reach the corners"]}
    assert check_calibration_quality(calib) == "poor"
    calib.thermal.extra["quality"] = {"status": "failed", "reasons": ["the reprojection RMS is 108 px"]}
    calib.source = "cal.json"
    with pytest.raises(CalibrationQualityError, match=r"cal.json \(its thermal camera\) failed its quality check: "
                                                      r"the reprojection RMS is 108 px.*accept_failed_calibration"):
        check_calibration_quality(calib)
    try:
        check_calibration_quality(calib)
    except CalibrationQualityError as e:
        assert isinstance(e, ValueError) and e.verdict["status"] == "failed"
    assert check_calibration_quality(calib, accept=True) == "failed"
    calib.thermal.extra.pop("quality")
    cam = CameraModel((640, 512), np.eye(3), np.zeros(5), extra={"quality": {"status": "failed"}})
    with pytest.raises(CalibrationQualityError):
        check_calibration_quality(cam, what="thermal.json")
    assert isinstance(calib, RigCalibration)


def test_verdict_record_round_trip_and_text():
    v = Verdict("poor", ["the views are too similar"], {"rms_px": 0.2, "normal_spread_deg": 3.0,
                                                        "cross_validation": {"heldout_rms_px": 0.21, "ratio": 1.05,
                                                                             "folds": 5}}, ["similar_views"])
    assert Verdict.from_dict(v.to_dict()) == v
    lines = format_quality(v.to_dict(), "the thermal camera")
    assert lines[0].startswith("quality of the thermal camera: poor: RMS 0.2 px; held-out views 0.21 px")
    assert lines[1] == "  - the views are too similar"
    assert format_quality(None)[0].startswith("quality: not recorded")
    with pytest.raises(ValueError):
        Verdict("great")
