"""Property-based tests (hypothesis) of the calibration: the plane homography H(n, d), its composition and
inverse, ``RigCalibration.homography_for``, and the calibration file's JSON round trip (with its sidecar).

Each property names, in a comment, the planted bug it catches (checked with scripts/mutation_check.py).
References are derived by hand (pinhole projection with numpy), not with the code under test.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rgbt.calibration import (
    CameraModel,
    Extrinsics,
    Homography,
    RigCalibration,
    homography_from_extrinsics,
    load_calibration,
    save_calibration,
)
from rgbt.sidecar import load_sidecar, save_calibration_split, sidecar_path, with_full_errors

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def rigs(draw):
    """(K_rgb, K_thermal, R, t): plausible cameras and a rig rotation of a few degrees, baseline up to 20 cm."""
    def K(w, h):
        f = draw(st.floats(0.5, 2.0)) * w
        return np.array([[f, 0, draw(st.floats(0.4, 0.6)) * w], [0, f * draw(st.floats(0.98, 1.02)),
                                                                  draw(st.floats(0.4, 0.6)) * h], [0, 0, 1]])
    rvec = np.array([draw(st.floats(-0.1, 0.1)) for _ in range(3)])
    t = np.array([draw(st.floats(-0.2, 0.2)) for _ in range(3)])
    return K(2400, 1800), K(640, 512), cv2.Rodrigues(rvec)[0], t


def _project(K, X):
    x = X @ K.T
    return x[:, :2] / x[:, 2:3]


def _apply(H, uv):
    q = np.c_[uv, np.ones(len(uv))] @ H.T
    return q[:, :2] / q[:, 2:3]


def _plane_points(n, d, rng):
    """Points on ``n . X = d`` in front of the RGB camera (about 10 of them)."""
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = n * d
    uv = rng.uniform(-0.4, 0.4, (10, 2)) * d
    return c + uv[:, :1] * a + uv[:, 1:] * b


normals = st.tuples(st.floats(-0.4, 0.4), st.floats(-0.4, 0.4)).map(
    lambda v: np.array([v[0], v[1], 1.0]) / np.linalg.norm([v[0], v[1], 1.0]))


@given(rigs(), st.floats(0.5, 200.0), normals, st.integers(0, 2**16))
def test_plane_homography_maps_rgb_to_thermal_projections(rig, d, n, seed):
    # H(n, d) = K_t (R + t n^T / d) K_rgb^-1 takes the RGB projection of any point of the plane to its thermal
    # projection (pinhole, by hand). Catches: ``+ t n^T`` -> ``-``, ``/ d`` -> ``* d``, ``outer(n, t)`` (transposed),
    # K_rgb not inverted, the default normal not (0, 0, 1), and the plane at infinity for a finite distance.
    K_r, K_t, R, t = rig
    X = _plane_points(n, d, np.random.default_rng(seed))
    H = homography_from_extrinsics(K_r, K_t, R, t, d, normal=n)
    np.testing.assert_allclose(_apply(H, _project(K_r, X)), _project(K_t, X @ R.T + t), rtol=0, atol=1e-6)
    assert H[2, 2] == 1.0
    # the default normal is the optical axis: the fronto-parallel plane z = d
    Xf = _plane_points(np.array([0, 0, 1.0]), d, np.random.default_rng(seed))
    Hf = homography_from_extrinsics(K_r, K_t, R, t, d)
    np.testing.assert_allclose(_apply(Hf, _project(K_r, Xf)), _project(K_t, Xf @ R.T + t), rtol=0, atol=1e-6)
    # (n, d) and (-n, -d) are the same plane
    np.testing.assert_allclose(homography_from_extrinsics(K_r, K_t, R, t, -d, normal=-n), H, rtol=1e-9, atol=1e-9)


@given(rigs(), st.floats(0.5, 200.0), normals)
def test_plane_homography_inverse_is_the_reverse_rig(rig, d, n):
    # The thermal -> RGB homography of the same plane, built from the reverse rig (R^T, -R^T t) and the plane in
    # the thermal frame (n_t = R n, d_t = d + n_t . t), is the inverse of H(n, d). Catches a sign error in the
    # t n^T term that the forward projection check happens to average out, and a non-normalised H.
    K_r, K_t, R, t = rig
    H = homography_from_extrinsics(K_r, K_t, R, t, d, normal=n)
    n_t = R @ n
    H_back = homography_from_extrinsics(K_t, K_r, R.T, -R.T @ t, d + n_t @ t, normal=n_t)
    P = H_back @ H
    np.testing.assert_allclose(P / P[2, 2], np.eye(3), rtol=0, atol=1e-8)


@given(rigs(), st.floats(0.5, 200.0), st.floats(0.5, 200.0))
def test_plane_homography_composition_in_inverse_distance(rig, d1, d2):
    # Before its normalisation H(d) = K_t R K_rgb^-1 + K_t t e3^T K_rgb^-1 / d is affine in 1 / d, and d = inf is
    # the infinity homography K_t R K_rgb^-1: so H(d1) - H(inf) and H(d2) - H(inf), scaled back by their own
    # normalisation, differ by the factor d1 / d2. Catches ``/ d`` -> ``* d``, inf (or None) not giving the plane at
    # infinity, and a normalisation by something other than H[2, 2].
    K_r, K_t, R, t = rig
    A = K_t @ R @ np.linalg.inv(K_r)
    B = K_t @ np.outer(t, [0, 0, 1.0]) @ np.linalg.inv(K_r)

    def unnormalised(d):
        H = homography_from_extrinsics(K_r, K_t, R, t, d)
        return H * (A[2, 2] + (B[2, 2] / d if math.isfinite(d) else 0.0))

    np.testing.assert_allclose(unnormalised(math.inf), A, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(homography_from_extrinsics(K_r, K_t, R, t, None), A / A[2, 2], rtol=1e-12)
    tol = 1e-6 * np.abs(B).max() + 1e-12 * np.abs(A).max()  # B = 0 for a zero baseline
    np.testing.assert_allclose((unnormalised(d1) - A) * d1, B, rtol=1e-6, atol=tol)
    np.testing.assert_allclose((unnormalised(d1) - A) * d1, (unnormalised(d2) - A) * d2, rtol=1e-6, atol=tol)


def _cameras(K_r, K_t, model_t="pinhole-radtan", d_t=None):
    rgb = CameraModel((2400, 1800), K_r, np.zeros(5))
    th = CameraModel((640, 512), K_t, np.zeros(4 if model_t == "fisheye" else 5) if d_t is None else d_t,
                     model=model_t)
    return rgb, th


@given(rigs(), st.floats(1.0, 100.0), st.one_of(st.none(), st.floats(0.5, 100.0)))
def test_homography_for_distance(rig, d, default_d):
    # homography_for(d) is the plane at d from the extrinsics, homography_for() the file's stored default (or
    # the extrinsics' infinity homography with use_default=False); without extrinsics another distance raises.
    # Catches: ``distance_m is None`` -> ``is not None``, ``and use_default`` -> ``or``, the stored H returned for
    # every distance.
    K_r, K_t, R, t = rig
    rgb, th = _cameras(K_r, K_t)
    H_def = homography_from_extrinsics(K_r, K_t, R, t, default_d)
    cal = RigCalibration(rgb, th, Extrinsics(R, t), Homography(H_def, default_d))
    X = _plane_points(np.array([0, 0, 1.0]), d, np.random.default_rng(0))
    np.testing.assert_allclose(_apply(cal.homography_for(d), _project(K_r, X)), _project(K_t, X @ R.T + t),
                               atol=1e-6)
    np.testing.assert_allclose(cal.homography_for(), H_def, rtol=1e-12)
    np.testing.assert_allclose(cal.homography_for(use_default=False),
                               homography_from_extrinsics(K_r, K_t, R, t, None), rtol=1e-12)
    only_h = RigCalibration(rgb, th, None, Homography(H_def, default_d))
    np.testing.assert_allclose(only_h.homography_for(default_d), H_def, rtol=1e-12)
    try:
        only_h.homography_for(d + 1000.0)
        raise AssertionError("a homography for another distance was built without extrinsics")
    except Exception as e:  # noqa: BLE001 - CalibrationError expected
        assert type(e).__name__ == "CalibrationError"


jsonish = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), finite,
                                 st.text(max_size=8)),
                       lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c,
                                                                                     max_size=4)), max_leaves=12)


@st.composite
def calibrations(draw):
    K_r, K_t, R, t = draw(rigs())
    model_t = draw(st.sampled_from(["pinhole-radtan", "pinhole-rational", "fisheye"]))
    n = {"pinhole-radtan": 5, "pinhole-rational": 8, "fisheye": 4}[model_t]
    d_t = np.array([draw(st.floats(-0.3, 0.3)) for _ in range(n)])
    rgb, th = _cameras(K_r, K_t, model_t, d_t)
    th.rms_px = draw(st.one_of(st.none(), st.floats(0, 5)))
    has_ext = draw(st.booleans())
    dist = draw(st.one_of(st.none(), st.floats(0.5, 100)))
    hom = Homography(homography_from_extrinsics(K_r, K_t, R, t, dist), dist, extra={"note": draw(st.text(max_size=5))})
    paper = Homography(homography_from_extrinsics(K_r, K_t, R, t, None)) if draw(st.booleans()) else None
    errors = {"homography": {"rms_px": draw(finite), "dx": draw(st.lists(finite, max_size=5)),
                             "pair_index": draw(st.lists(st.integers(0, 9), max_size=5))},
              "other": draw(jsonish)}
    return RigCalibration(rgb, th, Extrinsics(R, t, extra={"method": "joint"}) if has_ext else None,
                          hom if has_ext is False or draw(st.booleans()) else None, paper, errors=errors,
                          board=draw(st.one_of(st.none(), st.just({"rows": 5, "cols": 7, "tag_size_m": 0.088}))),
                          versions={"rgbt": "0.1.0"}, inputs_hash=draw(st.one_of(st.none(), st.text(max_size=8))),
                          extra={"inputs": draw(jsonish)})


def _same(a: RigCalibration, b: RigCalibration, errors: bool = True) -> None:
    da, db = a.to_dict(), b.to_dict()
    if not errors:
        da.pop("errors"), db.pop("errors")
    assert json.dumps(da, sort_keys=True) == json.dumps(db, sort_keys=True)
    np.testing.assert_array_equal(a.thermal.K, b.thermal.K)  # floats survive JSON bit for bit
    np.testing.assert_array_equal(a.thermal.dist_coeffs, b.thermal.dist_coeffs)
    assert a.thermal.model == b.thermal.model and a.thermal.image_size == b.thermal.image_size
    assert (a.extrinsics is None) == (b.extrinsics is None) and (a.homography is None) == (b.homography is None)
    if a.extrinsics is not None:
        np.testing.assert_array_equal(a.extrinsics.R, b.extrinsics.R)
        np.testing.assert_array_equal(a.extrinsics.t_m, b.extrinsics.t_m)
    if a.homography is not None:
        np.testing.assert_array_equal(a.homography.H, b.homography.H)
        assert a.homography.distance_m == b.homography.distance_m
    assert a.geometry_hash() == b.geometry_hash()


@settings(max_examples=15)  # file writes (fsync'd): 15 examples
@given(calibrations())
def test_calibration_file_round_trip(cal):
    # save_calibration -> load_calibration gives the same calibration (every number bit for bit, extra keys
    # and errors kept, the same geometry hash); save_calibration_split -> the compact file has no per-point
    # lists, and with_full_errors brings them back from the sidecar. Catches: a key dropped or renamed by
    # to_dict/from_dict, distance_m None read as a number, extra keys lost, the sidecar's hash check inverted.
    with tempfile.TemporaryDirectory() as tmp:
        p = save_calibration(cal, Path(tmp) / "calibration.json")
        back = load_calibration(p)
        _same(cal, back)
        assert back.errors == json.loads(json.dumps(cal.errors)) and back.extra == json.loads(json.dumps(cal.extra))
        assert back.source == str(p) and back.board == cal.board
        q, side = save_calibration_split(cal, Path(tmp) / "split.json", evidence={"pairs": {"a": {"rgb": "x"}}})
        assert side == sidecar_path(q) == Path(tmp) / "split.errors.json"
        small = load_calibration(q)
        assert "dx" not in small.errors["homography"] and "pair_index" not in small.errors["homography"]
        assert small.errors["details"] == "split.errors.json"
        _same(cal, small, errors=False)
        full = with_full_errors(q)
        assert full.errors == back.errors
        assert full.extra["evidence"] == {"pairs": {"a": {"rgb": "x"}}}
        # a sidecar of another calibration (different geometry) is not used
        other = json.loads(Path(q).read_text())
        other["thermal"]["camera_matrix"][0][0] *= 1.01
        Path(q).write_text(json.dumps(other))
        assert load_sidecar(q) is None
