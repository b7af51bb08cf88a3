"""Mutation check of rgbt's numeric core: plant small bugs one at a time and see whether the tests notice.

Not part of the test suite (it is slow: one pytest run per mutant). A small AST mutator of its own, not
mutmut: mutmut 3 copies the whole tree and runs the full suite to map tests, far too slow on 2 shared cores.
Here every top-level function and method of a module is mutated one site at a time; the mutant is
compiled on its own and swapped into the *live* function object (``func.__code__``) in a forked child of a
process that has already imported rgbt, torch, kornia and cv2, so every caller (``from x import f``
included) runs the mutant and a mutant costs only its tests, not the imports. Each mutant runs the module's
fast targeted test subset (``MODULE_TESTS``) with ``-x`` and a timeout.

Operators: ``+`` <-> ``-``, ``*`` <-> ``/``, ``//`` -> ``/``, ``**`` -> ``*``, ``&`` <-> ``|``, augmented
assignments likewise; comparison flips (``<`` <-> ``<=``, ``>`` <-> ``>=``, ``==`` <-> ``!=``, ``is`` <->
``is not``, ``in`` <-> ``not in``); numeric constants (0 -> 1, 1 -> 0 and 2, other ints +1, floats x2,
0.0 -> 1.0, 0.5 -> -0.5); ``True`` <-> ``False``; a dropped unary minus or ``not``; ``and`` <-> ``or``;
``return x`` -> ``return None``. Not mutated: module-level statements, docstrings, strings, subscript
indices, ``raise`` statements (messages), and functions in ``SKIP_FUNCTIONS``; a module in ``MODULE_FUNCTIONS``
has only the functions named there mutated (its table row is starred, its json records them).

Usage::

    python scripts/mutation_check.py --list                     # modules, their tests, mutant counts
    python scripts/mutation_check.py rgbt/pixels.py --budget 600 [--survivors] [--json out.json]
    python scripts/mutation_check.py --all --budget 900         # every module in MODULE_TESTS

Table columns: mutants (generated; with a budget, those not reached count as ``not run``), killed (a test
failed or errored), survived (every test passed), timeout (ran over ``--timeout``; counted as killed),
equivalent (survivors listed in ``EQUIVALENT`` with the reason they cannot be told apart), killed % =
(killed + timeout + equivalent) / mutants run. Exit code 0 (also when mutants survive: this is a report).
"""

from __future__ import annotations

import argparse
import ast
import copy
import importlib
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

# module -> the fast tests that exercise it (pytest node ids relative to the repository root)
MODULE_TESTS: dict[str, list[str]] = {
    "rgbt/pixels.py": ["tests/test_mutation_pixels.py", "tests/test_properties_pixels.py"],
    "rgbt/rig/paper.py": ["tests/test_mutation_paper.py", "tests/test_rig_paper.py"],
    "rgbt/export/plan.py": ["tests/test_mutation_export.py", "tests/test_export_plan.py"],
    "rgbt/export/writer.py": ["tests/test_mutation_export.py"],
    "rgbt/export/shard.py": ["tests/test_mutation_export.py"],
    "rgbt/rig/extrinsics.py": ["tests/test_mutation_extrinsics.py",
                               "tests/test_rig_extrinsics.py::test_extrinsics_rejects_outlier_pairs"],
    # the export's resume: the folder's bookkeeping (whole module) and the two preparations that use it
    "rgbt/export/folder.py": ["tests/test_mutation_export_resume.py"],
    "rgbt/export/run.py": ["tests/test_mutation_export_resume.py"],
    "rgbt/export/remote.py": ["tests/test_mutation_export_resume.py"],
    "rgbt/calibration.py": ["tests/test_properties_calibration.py", "tests/test_calibration.py"],
    "rgbt/board/symmetry.py": ["tests/test_properties_board.py", "tests/test_board_symmetry.py"],
    "rgbt/board/layout.py": ["tests/test_properties_board.py", "tests/test_board_layout.py"],
    # the warp
    "rgbt/warp.py": ["tests/test_mutation_warp.py"],
    # the intrinsics solver
    "rgbt/intrinsics/fit.py": ["tests/test_mutation_intrinsics.py"],
    # detection refinement
    "rgbt/detect/refine.py": ["tests/test_detect_refine.py"],
    "rgbt/detect/edges.py": ["tests/test_detect_refine.py"],
    "rgbt/detect/template.py": ["tests/test_detect_refine.py"],
}

# modules checked only in some functions (module -> qualnames; the table and the json say so): the rest of
# such a module is not numeric core (run.py and remote.py: the export's driver, only its resume preparation is)
MODULE_FUNCTIONS: dict[str, set[str]] = {
    "rgbt/export/run.py": {"_prepare_folder"},
    "rgbt/export/remote.py": {"_finished_in", "_prepare_store"},
}

# functions not mutated (module -> qualnames): error-message builders and the like
SKIP_FUNCTIONS: dict[str, set[str]] = {
    "rgbt/pixels.py": {"per_item"},  # argument plumbing of the warp's batch API, not pixel geometry
    "rgbt/intrinsics/fit.py": {"_cv_message", "_view_named_in"},
}

# survivors that no test can kill: the mutant computes the same thing (key: ``Mutant.key``)
_NEG = "numpy's reshape takes any negative size as 'unknown' (reshape(-2, 2) == reshape(-1, 2))"
_UNIT = ("keys are matched on positions rounded to a fraction of the pitch; any fraction well below 1/2 and well "
         "above float rounding gives the same lookup")
_STRICT = "zip(..., strict=True) over two sequences that always have the same length"
# not strictly equivalent but unreachable: the fallback for a degenerate H~ (H~[2, 2] within 1e-12 of 0) never runs,
# since per-pair centring maps each pair's centroid to the other's, so H~[2, 2] is about 1
_H22 = "unreachable: the degenerate-H~ fallback (H~[2, 2] ~ 0) cannot occur after per-pair centring"
_GRID = "the search grid's resolution (20001 vs 20002 samples) moves the limit by < 1e-4 of the radius"
_ATAN = "atan(r_top) < pi / 2 for every finite radius, so the pi / 2 bound never applies"
_EDGE = ("the inside test's bounds already carry a 1e-6 px tolerance: only a point exactly on it (to the last bit) "
         "tells >= from >")
_RANGE = ("moves a bound of the search for s but keeps the first exact s inside it (the loop ascends and returns "
          "the first match: test_integer_reduction_is_the_first_exact_factor checks it exhaustively on small sizes)")
_BAR = "whether a finished progress bar stays on the terminal (leave=): display only"
EQUIVALENT: dict[str, str] = {
    "rgbt/rig/paper.py::hartley_normalization::p = np.asarray(points, dtype=np.float64).reshape(-1, 2)::54::1 -> 2":
        _NEG,
    "rgbt/rig/paper.py::_apply::q = np.asarray(p, dtype=np.float64).reshape(-1, 2) @ M[:, :2].T + M[:, 2]::49::1 -> 2":
        _NEG,
    "rgbt/rig/paper.py::homography_paper::nz = (S_r != 0) & (S_t != 0)::13::& -> |":
        "S_r and S_t are both diag(s, s, 1) with s > 0: the same entries are non-zero, so & and | agree",
    "rgbt/rig/paper.py::homography_paper::H_t = H_t / H_t[2, 2] if abs(H_t[2, 2]) > 1e-12 else H_t / "
    "np.linalg.norm(H_t)::29::> -> >= (#0)": _H22,
    "rgbt/rig/paper.py::homography_paper::H_t = H_t / H_t[2, 2] if abs(H_t[2, 2]) > 1e-12 else H_t / "
    "np.linalg.norm(H_t)::57::/ -> *": _H22,
    "rgbt/rig/paper.py::homography_paper::H_t = H_t / H_t[2, 2] if abs(H_t[2, 2]) > 1e-12 else H_t / "
    "np.linalg.norm(H_t)::46::1e-12 -> 2e-12": _H22,
    "rgbt/rig/paper.py::homography_paper::for T_r, S_r, T_t, S_t in zip(Ts_r, Ss_r, Ts_t, Ss_t, strict=True):::65::"
    "True -> False": _STRICT,
    "rgbt/pixels.py::input_scale::if abs(sx / sy - 1.0) > 0.01:::7::> -> >= (#0)":
        "an aspect ratio off by exactly 1 % (to the last bit) is the only input that tells > from >=",
    "rgbt/pixels.py::radial_limit::k = np.zeros(8)::17::8 -> 9": "a ninth coefficient, always 0, is never read",
    "rgbt/pixels.py::radial_limit::r = np.linspace(0.0, r_top, 20001)::32::20001 -> 20002": _GRID,
    "rgbt/pixels.py::radial_limit::theta = np.linspace(0.0, min(math.atan(r_top), math.pi / 2 - 1e-9), 20001)::76::"
    "20001 -> 20002": _GRID,
    "rgbt/pixels.py::radial_limit::g = r * num / np.where(den > 0, den, np.nan)::27::> -> >= (#0)":
        "a denominator of exactly 0 at a sample is refused by the ~(den > 0) test on the next line anyway",
    "rgbt/pixels.py::radial_limit::theta = np.linspace(0.0, min(math.atan(r_top), math.pi / 2 - 1e-9), 20001)::55::"
    "- -> +": _ATAN,
    "rgbt/pixels.py::radial_limit::theta = np.linspace(0.0, min(math.atan(r_top), math.pi / 2 - 1e-9), 20001)::55::"
    "/ -> *": _ATAN,
    "rgbt/pixels.py::radial_limit::theta = np.linspace(0.0, min(math.atan(r_top), math.pi / 2 - 1e-9), 20001)::69::"
    "1e-09 -> 2e-09": _ATAN,
    "rgbt/pixels.py::radial_limit::bad = np.nonzero(np.diff(g) <= 0)[0]::25::<= -> < (#0)":
        "two bit-identical neighbouring samples of theta_d (a flat step) never occur before the turning point",
    "rgbt/pixels.py::grid_from_map::& (uv_in[..., 1] >= -eps) & (uv_in[..., 1] <= h - 1 + eps))::43::<= -> < (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map::& (uv_in[..., 1] >= -eps) & (uv_in[..., 1] <= h - 1 + eps))::17::>= -> > (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map::inside = ((uv_in[..., 0] >= -eps) & (uv_in[..., 0] <= w - 1 + eps)::"
    "15::>= -> > (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map::inside = ((uv_in[..., 0] >= -eps) & (uv_in[..., 0] <= w - 1 + eps)::"
    "41::<= -> < (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map_fast::inside = (gu >= -lu) & (gu <= hu) & (gv >= -lv) & (gv <= hv)::"
    "55::<= -> < (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map_fast::inside = (gu >= -lu) & (gu <= hu) & (gv >= -lv) & (gv <= hv)::"
    "41::>= -> > (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map_fast::inside = (gu >= -lu) & (gu <= hu) & (gv >= -lv) & (gv <= hv)::"
    "14::>= -> > (#0)":
        _EDGE,
    "rgbt/pixels.py::grid_from_map_fast::inside = (gu >= -lu) & (gu <= hu) & (gv >= -lv) & (gv <= hv)::"
    "28::<= -> < (#0)":
        _EDGE,
    "rgbt/pixels.py::_integer_reduction::for s in range(max(1, W // (w + 1)), W // max(w - 1, 1) + 2):::"
    "62::2 -> 3": _RANGE,
    "rgbt/pixels.py::_integer_reduction::for s in range(max(1, W // (w + 1)), W // max(w - 1, 1) + 2):::"
    "36::1 -> 2": _RANGE,
    "rgbt/pixels.py::_integer_reduction::for s in range(max(1, W // (w + 1)), W // max(w - 1, 1) + 2):::"
    "57::1 -> 2": _RANGE,
    "rgbt/pixels.py::_integer_reduction::for s in range(max(1, W // (w + 1)), W // max(w - 1, 1) + 2):::"
    "54::1 -> 2": _RANGE,
    "rgbt/rig/extrinsics.py::_candidates::for m in tqdm(todo, desc=\"rig pose\", unit=\"solver\", "
    "disable=not progress, "
    "leave=False):::84::False -> True": _BAR,
    "rgbt/rig/extrinsics.py::solve_extrinsics::for p in tqdm(pairs, desc=\"board poses\", unit=\"pair\", "
    "disable=not progress, "
    "leave=False):::86::False -> True": _BAR,
    "rgbt/export/writer.py::_atomic_write::atomic_write_bytes(path, data, fsync=True, tmp=_tmp_name(path))::41::"
    "True -> False": "fsync only matters when the machine loses power before the data reach the disk",
    "rgbt/export/writer.py::_ShardWriter.__init__::self.tmp.unlink(missing_ok=True)::39::True -> False":
        "the temporary file was created by open() just before, so it is there to unlink",
    "rgbt/export/writer.py::_locked::if fcntl is not None:::15::is not -> is (#0)":
        "closing the file (end of the with block) releases the flock anyway",
    "rgbt/export/plan.py::_plan_of::\"total_shards\": max(1, math.ceil(n / samples_per_shard)) if n else 0,::28::"
    "1 -> 0": "only reached with n >= 1 inputs, where ceil(n / samples_per_shard) >= 1 already",
    "rgbt/board/symmetry.py::symmetry_perms::unit = max(board.square_size_m, board.spacing_m) * 1e-3 or 1e-6::11::"
    "or -> and": _UNIT + " (1e-6 m)",
    "rgbt/board/symmetry.py::symmetry_perms::unit = max(board.square_size_m, board.spacing_m) * 1e-3 or 1e-6::63::"
    "1e-06 -> 2e-06": "the fallback for a zero pitch, which a validated board never has",
    "rgbt/board/symmetry.py::symmetry_perms::unit = max(board.square_size_m, board.spacing_m) * 1e-3 or 1e-6::55::"
    "0.001 -> 0.002": _UNIT,
    "rgbt/board/symmetry.py::symmetry_perms::for k, p in zip(keys, t, strict=True):::40::True -> False": _STRICT,
    "rgbt/board/symmetry.py::symmetry_perms::lookup = {tuple(np.round((p - c) / unit).astype(np.int64)): int(k) "
    "for p, k in zip(xy, keys, strict=True)}::104::True -> False": _STRICT,
}

# --- equivalent survivors: rgbt/rig/extrinsics.py, pixels.py, paper.py, export ---
# checked with a script that swaps each mutant in and compares solve_extrinsics' R, t with the unmutated ones on 5
# rigs (3 radtan seeds, two fisheye, a rational thermal lens) x 3 methods (stereo, joint, auto)
_CRIT = ("OpenCV's stopping rule: stereoCalibrate stops on its own convergence test well before 200 iterations and "
         "below the 1e-12 step; R, t are bit-identical with 201 / 2e-12 on the 5 checked rigs x 3 methods")
_FD = ("the finite-difference step only steers the Levenberg-Marquardt path, not the minimum (that is set by the "
       "residuals): a step up to 2x larger, or 1e-7 / max(1, |x|) (board translations are 1-3 m), moves R by "
       "<= 1.4e-10 and t by <= 4e-10 m on the 5 checked rigs x 3 methods (tests resolve 1e-5 m)")
_FD_RIG = ("the rig's rotation vector (< 1 rad) and baseline (< 1 m) make max(1, |x|) = 1, so 1e-7 * 1 and 1e-7 / 1 "
           "are the same step (bit-identical R, t on the 5 checked rigs)")
_NONEMPTY = ("unreachable: the re-selected set always holds every inlier at or below the inliers' median (at least "
             "one pair, and both of two since e <= 3 x their mean), so new.sum() is 0 never and 1 only with a single "
             "pair, where new equals inl and the loop has stopped on the first test already")
_EXT = "rgbt/rig/extrinsics.py::"
EQUIVALENT.update({
    _EXT + "_stereo_calibrate::crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)::61::200 -> "
    "201": _CRIT,
    _EXT + "_stereo_calibrate::crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)::66::1e-12 "
    "-> 2e-12": _CRIT,
    _EXT + "_stereo_calibrate::obj = [X.reshape(1, -1, 3).astype(np.float64) for X, _, _ in parts]::33::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::p1 = [a.reshape(1, -1, 2).astype(np.float64) for _, a, _ in parts]::32::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::p2 = [b.reshape(1, -1, 2).astype(np.float64) for _, _, b in parts]::32::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::obj = [X.reshape(-1, 1, 3).astype(np.float64) for X, _, _ in views]::30::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::p1 = [a.reshape(-1, 1, 2).astype(np.float64) for _, a, _ in views]::29::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::p2 = [b.reshape(-1, 1, 2).astype(np.float64) for _, _, b in views]::29::1 -> 2": _NEG,
    _EXT + "_stereo_calibrate::flags = cv2.CALIB_FIX_INTRINSIC if n <= 5 else cv2.CALIB_FIX_INTRINSIC | "
    "cv2.CALIB_RATIONAL_MODEL::47::<= -> < (#0)":
        "5 radtan coefficients read as the rational model with k4 = k5 = k6 = 0 are the same lens (the "
        "divisor is exactly 1): R, t bit-identical on the 3 radtan rigs",
    _EXT + "_stereo_calibrate::flags = cv2.CALIB_FIX_INTRINSIC if n <= 5 else cv2.CALIB_FIX_INTRINSIC | "
    "cv2.CALIB_RATIONAL_MODEL::52::5 -> 6":
        "unreachable: n is 5, 8, 12 or 14 (CameraModel pads 4 coefficients to 5 or 8; OpenCV refuses to "
        "project with 6 or 7, so no pair pose exists for such a camera)",
    _EXT + "_joint_refine::for k in range(6):::23::6 -> 7":
        "a 7th rig column perturbs pair 0's first pose parameter: its rows are overwritten by the per-pair "
        "loop with the same step, every other pair's residuals are bit-identical, so their difference is the "
        "0 already there",
    _EXT + "_joint_refine::h = 1e-7 * max(1.0, abs(x[k]))::16::* -> /": _FD_RIG,
    _EXT + "_joint_refine::h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))::16::* -> /": _FD,
    _EXT + "_joint_refine::h = 1e-7 * max(1.0, abs(x[k]))::16::1e-07 -> 2e-07": _FD,
    _EXT + "_joint_refine::h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))::16::1e-07 -> 2e-07": _FD,
    _EXT + "_joint_refine::h = 1e-7 * max(1.0, abs(x[k]))::27::1.0 -> 2.0": _FD,
    _EXT + "_joint_refine::h = 1e-7 * np.maximum(1.0, np.abs(x[cols]))::34::1.0 -> 2.0": _FD,
    _EXT + "_robust_rig_pose::if np.array_equal(new, inl) or new.sum() < 1:::39::< -> <= (#0)": _NONEMPTY,
    _EXT + "_robust_rig_pose::if np.array_equal(new, inl) or new.sum() < 1:::51::1 -> 0": _NONEMPTY,
    _EXT + "_robust_rig_pose::if np.array_equal(new, inl) or new.sum() < 1:::51::1 -> 2": _NONEMPTY,
    _EXT + "_robust_rig_pose::R, t, info = _joint_refine([pp for pp, k in zip(poses, inl, strict=True) if k], "
    "rgb, thermal, R, t)::75::True -> False": _STRICT,
    _EXT + "_candidates::np.random.default_rng(0).permutation(len(used)), min(4, len(used) // 2))::64::// -> /":
        "np.array_split truncates a float count of sections, and int(n / 2) == n // 2",
    _EXT + "solve_extrinsics::used = [pp for pp, k in zip(poses, inl, strict=True) if k]::51::True -> False": _STRICT,
    _EXT + "solve_extrinsics::rejected={pp.name: float(ei) for pp, ei, k in zip(poses, e, inl, strict=True) if "
    "not k},::80::True -> False": _STRICT,
    "rgbt/rig/paper.py::homography_paper::_, sv, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])::"
    "47::< -> <= (#0)": "unreachable: A has two rows per point, so never 9 rows for its 9 columns (the square case)",
    "rgbt/pixels.py::radial_limit::bad = np.nonzero(~(np.diff(g) > 0) | ~(den[1:] > 0))[0]::23::> -> >= (#0)":
        "only a flat step (two bit-identical neighbouring samples of g) tells them apart, and it can only sit at the "
        "turning point, where the next step falls anyway: the limit moves by one sample (1/20000 of the radius)",
    "rgbt/pixels.py::radial_limit::bad = np.nonzero(~(np.diff(g) > 0) | ~(den[1:] > 0))[0]::43::> -> >= (#0)":
        "a denominator exactly 0 at a sample makes g there NaN (np.where above), so the step into it, ~(NaN > 0), is "
        "flagged at the same index by the first test",
})

# --- equivalent survivors: rgbt/warp.py ---
_W = "rgbt/warp.py::RGBTWarp."
_W_SIGN = ("copysign(1.0, z) and copysign(2.0, z) are +-1 and +-2 with the same sign, and z * s == z / s for "
           "s = +-1: only the sign of the product is compared with 0")
_W_TIE = ("a radius equal to the lens limit to the last bit: the limit is one of the search's 20001 samples (or inf, "
          "which no finite radius reaches; an infinite one is dropped by the isfinite tests)")
_W_NONE = ("the fallback radius when no radius is finite (or no pixel is ok): no comparison with the limit is true "
           "then (NaN/inf, or masked by ok), whatever the limit")
_W_DIM = "the tensor is 2-D (N, 2): dim=1 is dim=-1"
_W_BUCKET = ("the search reaches at most 2.25 instead of 2 times the needed radius (both past the 1.05 times it "
             "needs): the same first fold, found on a grid at most 2.25 times coarser, so the limit moves by "
             "< 1.2e-4 of the radius (the original's own step is 1.05e-4 of it)")
_W_FLOOR = ("the floor applies only to needed radii under 1e-3; both floors search past 1.05 times the needed radius, "
            "so they find the same fold below it, and any limit above it passes every radius compared with it (all "
            "<= the needed one)")
_W_INF = ("a thermal ray exactly perpendicular to the RGB axis (to the last bit): that direction is at infinity for "
          "the RGB camera, where H^-1's z (the same dot product) is 0 too: the pixel is not finite, a grid point not "
          "near the image (near_img), either way")
_W_DEPTH0 = ("a point whose RGB depth is exactly 0 (to the last bit) lies in the RGB camera's centre plane, which H^-1 "
             "sends to infinity (its z is proportional to that depth): not finite, or (a grid point) far outside the "
             "image, either way")
_W_EXTRA = ("a larger coarse grid: the extra rows/columns lie beyond the output, where no pixel has a weight "
            "(_upsample fills 8 pixels per cell from each grid point on); they enter only all_ok and rc.max, which "
            "decide whether the exact radial test runs (a no-op when it runs needlessly), and the coarse limit's "
            "search range (the same fold, within 1.2e-4 of the radius)")
_W_ALLOK = ("decides whether the exact radial test runs when every grid point is usable (all_ok; otherwise `or` "
            "short-circuits and it runs): then each pixel's cell has four corners in front of both cameras, where "
            "H^-1 is projective without a pole, so the cell maps to a convex quadrilateral and a pixel's radius (a "
            "convex function of it) is at most its corners', already under the limit: the exact test changes "
            "nothing (up to the fold search's 1e-4 resolution)")
_W_WEIGHT = ("bilinear weights are products of multiples of 1/8: a pixel's share of unusable grid points is 0 or at "
             "least 1/64, never exactly 1e-6 nor within (1e-6, 2e-6]")
_W_Z12 = ("a grid point within 2e-12 of H^-1's z = 0 lands >= 1e8 px away (xy is not also ~0 for a nonsingular "
          "H^-1): near_img marks it unusable whatever the threshold")
_W_CLAMP = ("only points within 2e-9 m of the RGB camera's centre plane: either clamp projects them >= 5e8 normalized "
            "radii off the image (outside it in every output; the depth lookup misses the depth image either way)")
_W_EDGE = "a grid point exactly on the margin's bound (to the last bit) is the only input that tells > from >="
EQUIVALENT.update({
    _W + "_base_maps::in_front = (z * math.copysign(1.0, z_centre)) > 0::24::* -> /": _W_SIGN,
    _W + "_base_maps::in_front = (z * math.copysign(1.0, z_centre)) > 0::42::1.0 -> 2.0": _W_SIGN,
    _W + "_base_maps::ok = r < _radial_limit(cam, r_needed)::21::< -> <= (#0)": _W_TIE,
    _W + "_base_maps::r_needed = float(r[torch.isfinite(r)].max()) if torch.isfinite(r).any() else 1.0::93::"
    "1.0 -> 2.0": _W_NONE,
    _W + "_radial_ok::return fin & (r < self._limit(float(r[fin].max()) if fin.any() else 1.0))::22::< -> <= (#0)":
        _W_TIE,
    _W + "_radial_ok::return fin & (r < self._limit(float(r[fin].max()) if fin.any() else 1.0))::76::1.0 -> 2.0":
        _W_NONE,
    _W + "_radial_ok::r = torch.linalg.norm((undist - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::89::"
    "drop unary -": _W_DIM,
    _W + "_limit::bucket = math.ceil(math.log2(max(r_needed, 1e-3) * 8))::59::8 -> 9": _W_BUCKET,
    _W + "_limit::bucket = math.ceil(math.log2(max(r_needed, 1e-3) * 8))::51::0.001 -> 0.002": _W_FLOOR,
    _W + "_finish_rgb::ok = ok & torch.isfinite(pts).all(dim=-1)::46::drop unary -": _W_DIM,
    _W + "_plane_map::front = ray_z > 0::24::> -> >= (#0)": _W_INF,
    _W + "_plane_map::front_c = ray_zc > 0::26::> -> >= (#0)": _W_INF,
    _W + "_plane_map::front = (den > 0) & (ray_z * d_t - den * t_z > 0)  # and the RGB depth lam ray_z - t_z > 0::37::"
    "> -> >= (#0)": _W_DEPTH0,
    _W + "_plane_map::front_c = (den_c > 0) & (ray_zc * d_t - den_c * t_z > 0)::41::> -> >= (#0)": _W_DEPTH0,
    _W + "_coarse_size::return math.ceil(h / _COARSE) + 1, math.ceil(w / _COARSE) + 1::40::1 -> 2": _W_EXTRA,
    _W + "_coarse_size::return math.ceil(h / _COARSE) + 1, math.ceil(w / _COARSE) + 1::68::1 -> 2": _W_EXTRA,
    _W + "_coarse_size::return math.ceil(h / _COARSE) + 1, math.ceil(w / _COARSE) + 1::25::/ -> *": _W_EXTRA,
    _W + "_coarse_size::return math.ceil(h / _COARSE) + 1, math.ceil(w / _COARSE) + 1::53::/ -> *": _W_EXTRA,
    _W + "_distort_coarse::rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::31::"
    "/ -> *": _W_ALLOK,
    _W + "_distort_coarse::rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::32::"
    "- -> +": _W_ALLOK,
    _W + "_distort_coarse::rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::86::"
    "drop unary -": _W_DIM,
    _W + "_distort_coarse::rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::87::"
    "1 -> 0": _W_ALLOK,
    _W + "_distort_coarse::rc = torch.linalg.norm((uc - K[:2, 2]) / torch.stack([K[0, 0], K[1, 1]]), dim=-1)::87::"
    "1 -> 2": _W_ALLOK,
    _W + "_distort_coarse::if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:::25::"
    "<= -> < (#0)": _W_ALLOK,
    _W + "_distort_coarse::if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:::37::"
    "* -> /": _W_ALLOK,
    _W + "_distort_coarse::if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:::64::"
    "* -> /": _W_ALLOK,
    _W + "_distort_coarse::if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:::55::"
    "1.25 -> 2.5": _W_ALLOK,
    _W + "_distort_coarse::if not all_ok or self._limit(float(rc.max()) * 1.25) <= float(rc.max()) * 1.25:::82::"
    "1.25 -> 2.5": _W_ALLOK,
    _W + "_distort_coarse::near_bad = self._upsample((~okc).to(undist.dtype).reshape(hc, wc, 1))[:, 0] > 1e-6::23::"
    "> -> >= (#0)": _W_WEIGHT,
    _W + "_distort_coarse::near_bad = self._upsample((~okc).to(undist.dtype).reshape(hc, wc, 1))[:, 0] > 1e-6::90::"
    "1e-06 -> 2e-06": _W_WEIGHT,
    _W + "_distort_coarse::okc = self._radial_ok(uc, (hom[:, 2].abs() > 1e-12) & front_c & near_img)::35::> -> >= (#0)":
        _W_Z12,
    _W + "_distort_coarse::okc = self._radial_ok(uc, (hom[:, 2].abs() > 1e-12) & front_c & near_img)::53::"
    "1e-12 -> 2e-12": _W_Z12,
    _W + "_distort_coarse::okc = okc & torch.isfinite(dc).all(dim=-1)::47::drop unary -": _W_DIM,
    _W + "_distort_coarse::ok = ok & torch.isfinite(pts).all(dim=-1)::54::drop unary -": _W_DIM,
    _W + "_distort_coarse::return pts.reshape(h, w, 2), (ok & torch.isfinite(pts).all(dim=-1)).reshape(h, w)::75::"
    "drop unary -": _W_DIM,
    _W + "_depth_map::undist = (X / X[:, 2:].clamp(min=1e-9)) @ K_rgb.T::41::1e-09 -> 2e-09": _W_CLAMP,
    _W + "_depth_map::uv = (X / X[:, 2:].clamp(min=1e-9)) @ K_rgb.T::45::1e-09 -> 2e-09": _W_CLAMP,
    _W + "forward::size = (x.shape[-1], x.shape[-2])::41::drop unary -":
        "forward checked x.ndim == 4 just before: x.shape[2] is x.shape[-2]",
})

# --- equivalent survivors: rgbt/intrinsics/fit.py ---
_FIT = "rgbt/intrinsics/fit.py::"
_SV2 = "the points are (M, 2): two singular values, so s[1] is s[-1]"
_PAD = ("D = start.D[:5] has at most 5 entries, and for exactly 5 the padding is np.zeros(0): padding or not gives "
        "the same D")
_GUESS = "flag 1 is cv2.CALIB_USE_INTRINSIC_GUESS, which _pinhole_calibrate ORs into every call anyway"
# checked on 924 single views (the 5 good ones, every one-repeated-point view, 30 random, 20 near-degenerate clusters,
# a line) under 4 start cameras: the same views refused, with the same message, for counts 0, 1, 2 and epsilon 0, 1
_POSE_ITER = ("the pose check holds every intrinsic fixed: OpenCV refuses a view in the pose initialisation, before "
              "the first iteration, and the iterations move only the poses (no CALIB_CHECK_COND): 0, 1 or 2 of them "
              "refuse the same views (checked on 924 views under 4 start cameras)")
EQUIVALENT.update({
    _FIT + "_obj_img::return ([v.obj.reshape(-1, 1, 3).astype(np.float64) for v in views],::28::1 -> 2": _NEG,
    _FIT + "_obj_img::[v.uv.reshape(-1, 1, 2).astype(np.float64) for v in views])::27::1 -> 2": _NEG,
    _FIT + "_pinhole_calibrate::std_i = std_i.reshape(-1)::31::1 -> 2": _NEG,
    _FIT + "_pinhole_calibrate"
    "::return _Fit(K, D.reshape(-1), [r.reshape(3) for r in rvecs], [t.reshape(3) for t in tvecs], float(rms), "
    "std_i)::30::1 -> 2": _NEG,
    _FIT + "_fit_pinhole::K, D = start.K.copy(), start.D.reshape(-1)[:5].copy()::44::1 -> 2": _NEG,
    _FIT + "_fit_pinhole"
    "::fit = _pinhole_calibrate(views, size, start.K.copy(), start.D.reshape(-1)[:n].copy(),::79::1 -> 2": _NEG,
    _FIT + "_fisheye_once::return _Fit(K1, D1.reshape(-1), [np.asarray(r).reshape(3) for r in rvecs],::32"
    "::1 -> 2": _NEG,
    _FIT + "_fisheye_calibrate::D0 = np.zeros(4) if D is None else D.reshape(-1)[:4].copy()::50::1 -> 2": _NEG,
    _FIT + "_pnp_rms"
    "::obj, uv = v.obj.reshape(-1, 1, 3).astype(np.float64), v.uv.reshape(-1, 1, 2).astype(np.float64)::33::"
    "1 -> 2": _NEG,
    _FIT + "_pnp_rms"
    "::obj, uv = v.obj.reshape(-1, 1, 3).astype(np.float64), v.uv.reshape(-1, 1, 2).astype(np.float64)::76::"
    "1 -> 2": _NEG,
    _FIT + "_find_refused_fisheye_view"
    "::F.calibrate([v.obj.reshape(-1, 1, 3)], [v.uv.reshape(-1, 1, 2)], size, K.copy(), D.copy(),::40::1 -> 2": _NEG,
    _FIT + "_find_refused_fisheye_view"
    "::F.calibrate([v.obj.reshape(-1, 1, 3)], [v.uv.reshape(-1, 1, 2)], size, K.copy(), D.copy(),::66::1 -> 2": _NEG,
    _FIT + "_project::return uv.reshape(-1, 2)::23::1 -> 2": _NEG,
    _FIT + "_project"
    "::uv, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec.reshape(3, 1), tvec.reshape(3, 1), K, D)::55::"
    "1 -> 2": _NEG,
    _FIT + "_project::uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, K, D)::47::1 -> 2": _NEG,
    _FIT + "_focal_from_homographies::a = float(A @ b / max(A @ A, 1e-300))::33::1e-300 -> 2e-300":
        ("the floor only guards A = 0 (every view fronto-parallel: then A @ b = 0 and a = 0 under either floor); a non-"
         "zero A @ A below 2e-300 needs every constraint row below 1.5e-150, while a non-zero row of products of "
         "pixel-scale homography entries (findHomography scales H[2, 2] to 1) is at least their rounding, ~1e-16 f^2"),
    _FIT + "_initial_guess::spread = [v for v in views if np.linalg.svd(v.uv - v.uv.mean(0),"
    " compute_uv=False)[-1] > 1.0]::87::drop unary -":
        _SV2,
    _FIT + "_find_refused_fisheye_view"
    "::spreads = np.array([np.linalg.svd(v.uv - v.uv.mean(0), compute_uv=False)[-1] for v in views])::77::drop unary -":
        _SV2,
    _FIT + "_fit_pinhole::D = np.concatenate([D, np.zeros(5 - len(D))]) if len(D) < 5 else D::53::< -> <= (#0)":
        _PAD,
    _FIT + "_fit_pinhole::D = np.concatenate([D, np.zeros(5 - len(D))]) if len(D) < 5 else D::62::5 -> 6":
        _PAD,
    _FIT + "_fit_pinhole::fit = _pinhole_calibrate(views, size, K, D, 0, _CRITERIA)::48::0 -> 1":
        _GUESS,
    _FIT + "_fit_pinhole::cv2.CALIB_RATIONAL_MODEL if rational else 0, _CRITERIA)::75::0 -> 1":
        _GUESS,
    _FIT + "_fisheye_calibrate::D0 = np.zeros(4) if D is None else D.reshape(-1)[:4].copy()::18::4 -> 5":
        "only D0[0] is read: the first stage starts from [D0[0], 0, 0, 0]",
    _FIT + "_prefit_view_rms::keep = [v for v, r in zip(views, r0, strict=True) if fin.size and r <= 5 *"
    " float(np.median(fin))]::48::True -> False":
        _STRICT + " (r0 = _pnp_rms(views, ...): one RMS per view)",
    _FIT + "_find_refused_fisheye_view::flags=fixed, criteria=(cv2.TERM_CRITERIA_COUNT, 1, 0))::72::1 -> 0":
        _POSE_ITER,
    _FIT + "_find_refused_fisheye_view::flags=fixed, criteria=(cv2.TERM_CRITERIA_COUNT, 1, 0))::72::1 -> 2":
        _POSE_ITER,
    _FIT + "_find_refused_fisheye_view::flags=fixed, criteria=(cv2.TERM_CRITERIA_COUNT, 1, 0))::75::0 -> 1":
        "a TERM_CRITERIA_COUNT criterion: OpenCV does not read its epsilon (same check as the counts: 0 and 1 agree)",
})

# --- equivalent survivors: rgbt/detect/refine.py, edges.py, template.py ---
EQUIVALENT.update({
})

_CMP_FLIP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
             ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN_FLIP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
             ast.Pow: ast.Mult, ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd}
_SYM = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.FloorDiv: "//", ast.Pow: "**", ast.BitAnd: "&",
        ast.BitOr: "|", ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=",
        ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in", ast.And: "and", ast.Or: "or"}


@dataclass
class Mutant:
    module: str
    qualname: str
    node_index: int  # position of the mutated node in ast.walk(function)
    variant: int  # which of the node's mutations
    lineno: int
    col: int
    desc: str
    line_text: str
    status: str = "not run"
    seconds: float = 0.0

    @property
    def key(self) -> str:
        """Stable name (survives lines moving): module::qualname::source line::column::mutation."""
        return f"{self.module}::{self.qualname}::{self.line_text.strip()}::{self.col}::{self.desc}"


@dataclass
class Result:
    module: str
    mutants: list[Mutant] = field(default_factory=list)
    baseline_s: float = 0.0
    error: str = ""


# --- generating mutants -----------------------------------------------------------------------------------------
def _functions(tree: ast.Module) -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """(qualname, node) of every top-level function and method (nested classes included)."""
    out = []

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                decos = {ast.unparse(d) for d in node.decorator_list}
                if not any(d.endswith(".setter") or d.endswith(".deleter") for d in decos):
                    out.append((prefix + node.name, node))
            elif isinstance(node, ast.ClassDef):
                visit(node.body, prefix + node.name + ".")

    visit(tree.body, "")
    return out


def _skipped_nodes(fn: ast.AST) -> set[int]:
    """ids of nodes not to mutate: docstrings, raise statements, subscript indices, annotations, f-strings."""
    skip: set[int] = set()
    body = getattr(fn, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
        skip.update(id(n) for n in ast.walk(body[0]))
    for node in ast.walk(fn):
        if isinstance(node, (ast.Raise, ast.JoinedStr, ast.Assert)):
            skip.update(id(n) for n in ast.walk(node))
        elif isinstance(node, ast.Subscript):
            skip.update(id(n) for n in ast.walk(node.slice) if isinstance(n, ast.Constant))
        elif isinstance(node, (ast.arg, ast.AnnAssign)):
            ann = node.annotation
            if ann is not None:
                skip.update(id(n) for n in ast.walk(ann))
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            skip.update(id(n) for n in ast.walk(node.args))
            if getattr(node, "returns", None) is not None:
                skip.update(id(n) for n in ast.walk(node.returns))
            for d in getattr(node, "decorator_list", []):
                skip.update(id(n) for n in ast.walk(d))
    return skip


def _const_variants(v: Any) -> list[Any]:
    if isinstance(v, bool):
        return [not v]
    if isinstance(v, int):
        return [1] if v == 0 else [0, 2] if v == 1 else [v + 1]
    if isinstance(v, float):
        if v == 0.0:
            return [1.0]
        if v == 0.5:
            return [-0.5]
        return [v * 2]
    return []


def _variants(node: ast.AST, fn: ast.AST) -> list[str]:
    """Descriptions of the mutations of one node (empty: not a mutation site)."""
    if isinstance(node, (ast.BinOp, ast.AugAssign)) and type(node.op) in _BIN_FLIP:
        return [f"{_SYM[type(node.op)]} -> {_SYM[_BIN_FLIP[type(node.op)]]}"]
    if isinstance(node, ast.Compare):
        return [f"{_SYM[type(op)]} -> {_SYM[_CMP_FLIP[type(op)]]} (#{j})" for j, op in enumerate(node.ops)
                if type(op) in _CMP_FLIP]
    if isinstance(node, ast.Constant) and not isinstance(node.value, (str, bytes)) and node.value is not None \
            and node.value is not Ellipsis:
        return [f"{node.value!r} -> {w!r}" for w in _const_variants(node.value)]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.Not)):
        return ["drop unary -" if isinstance(node.op, ast.USub) else "drop not"]
    if isinstance(node, ast.BoolOp):
        return [f"{_SYM[type(node.op)]} -> {'or' if isinstance(node.op, ast.And) else 'and'}"]
    if isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None):
        if not any(isinstance(n, (ast.Yield, ast.YieldFrom)) for n in ast.walk(fn)):
            return ["return None"]
    return []


def _own_nodes(fn: ast.AST) -> list[ast.AST]:
    return list(ast.walk(fn))


def mutants_of(module: str) -> tuple[list[Mutant], ast.Module, list[str]]:
    src = (ROOT / module).read_text()
    tree = ast.parse(src)
    lines = src.splitlines()
    out = []
    skip_fns = SKIP_FUNCTIONS.get(module, set())
    only = MODULE_FUNCTIONS.get(module)
    for qual, fn in _functions(tree):
        if qual in skip_fns or (only is not None and qual not in only):
            continue
        skip = _skipped_nodes(fn)
        for i, node in enumerate(_own_nodes(fn)):
            if id(node) in skip or node is fn:
                continue
            for v, desc in enumerate(_variants(node, fn)):
                ln = getattr(node, "lineno", fn.lineno)
                out.append(Mutant(module, qual, i, v, ln, getattr(node, "col_offset", 0), desc, lines[ln - 1]))
    return out, tree, lines


def _replace(parent: ast.AST, old: ast.AST, new: ast.AST) -> None:
    for name, value in ast.iter_fields(parent):
        if value is old:
            setattr(parent, name, new)
            return
        if isinstance(value, list):
            for j, x in enumerate(value):
                if x is old:
                    value[j] = new
                    return
    raise RuntimeError("node not found in its parent")


def _apply(fn: ast.AST, m: Mutant) -> ast.AST:
    """A mutated copy of function node ``fn``."""
    fn = copy.deepcopy(fn)
    nodes = _own_nodes(fn)
    node = nodes[m.node_index]
    parents = {id(c): p for p in nodes for c in ast.iter_child_nodes(p)}
    if isinstance(node, (ast.BinOp, ast.AugAssign)):
        node.op = _BIN_FLIP[type(node.op)]()
    elif isinstance(node, ast.Compare):
        ops = [j for j, op in enumerate(node.ops) if type(op) in _CMP_FLIP]
        j = ops[m.variant]
        node.ops[j] = _CMP_FLIP[type(node.ops[j])]()
    elif isinstance(node, ast.Constant):
        node.value = _const_variants(node.value)[m.variant]
    elif isinstance(node, ast.UnaryOp):
        _replace(parents[id(node)], node, node.operand)
    elif isinstance(node, ast.BoolOp):
        node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
    elif isinstance(node, ast.Return):
        node.value = ast.Constant(None)
    return fn


def _compile_function(fn: ast.AST, freevars: tuple[str, ...], filename: str) -> Any:
    """The code object of function node ``fn`` (decorators dropped) with the closure variables ``freevars``."""
    fn = copy.deepcopy(fn)
    fn.decorator_list = []
    if freevars:
        assigns = [ast.Assign(targets=[ast.Name(v, ast.Store())], value=ast.Constant(None)) for v in freevars]
        outer = ast.FunctionDef(name="__mutation_outer__", args=ast.arguments([], [], None, [], [], None, []),
                                body=[*assigns, fn, ast.Return(ast.Name(fn.name, ast.Load()))], decorator_list=[],
                                returns=None, type_comment=None, lineno=fn.lineno, col_offset=0)
        body: list[ast.stmt] = [outer]
    else:
        body = [fn]
    mod = ast.fix_missing_locations(ast.Module(body=body, type_ignores=[]))
    code = compile(mod, filename, "exec")

    def find(c: Any) -> Any:
        for k in c.co_consts:
            if hasattr(k, "co_name"):
                if k.co_name == fn.name and (not freevars or k.co_freevars):
                    return k
                if k.co_name == "__mutation_outer__":
                    return find(k)
        return None

    return find(code)


def _target(mod: Any, qualname: str) -> Any:
    """The live function object behind ``qualname`` (properties, static/class methods and caches unwrapped)."""
    obj = mod
    for part in qualname.split("."):
        obj = obj.__dict__[part] if hasattr(obj, "__dict__") and part in obj.__dict__ else getattr(obj, part)
    if isinstance(obj, property):
        obj = obj.fget
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    while not hasattr(obj, "__code__") and hasattr(obj, "__wrapped__"):
        obj = obj.__wrapped__
    return obj


# --- running ---------------------------------------------------------------------------------------------------
def _preimport() -> None:
    # hypothesis too: pytest rewrites the asserts of every module of a plugin's distribution on import (10+ s
    # under load, every run); imported here once, it is not rewritten (its own asserts are not tests)
    for name in ("numpy", "torch", "kornia", "cv2", "pytest", "hypothesis", "hypothesis.strategies",
                 "hypothesis.extra.numpy", "rgbt", "rgbt.warp", "rgbt.synthetic", "rgbt.export", "rgbt.rig",
                 "rgbt.intrinsics", "rgbt.detect", "rgbt.sidecar"):
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - an optional package missing only costs import time later
            pass


def _module_name(module: str) -> str:
    return module[:-3].replace("/", ".")


def _run_child(module: str, tree: ast.Module | None, m: Mutant | None, tests: list[str], timeout: float,
               verbose: bool) -> tuple[str, float]:
    """Fork; the child swaps in the mutant and runs the tests. Returns (status, seconds)."""
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # child
        rc = 3
        try:
            os.setpgid(0, 0)
            if not verbose:
                fd = os.open(os.devnull, os.O_WRONLY)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
            if m is not None and tree is not None:
                mod = importlib.import_module(_module_name(module))
                fns = dict(_functions(tree))
                target = _target(mod, m.qualname)
                code = _compile_function(_apply(fns[m.qualname], m), target.__code__.co_freevars,
                                         str(ROOT / module))
                if code is None or code.co_freevars != target.__code__.co_freevars:
                    os._exit(97)
                target.__code__ = code
            import pytest

            # no plugin autoload (2 s a run), no assert rewriting (compiles every test module again), no
            # unraisable-exception plugin (a gc.collect of the whole torch heap, 4 s): ~0.5 s of overhead; the
            # project's addopts (xdist workers, coverage) off: their plugins are not loaded here
            os.environ["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"
            rc = int(pytest.main([*tests, "-x", "-q", "-o", "addopts=", "-p", "no:cacheprovider",
                                  "-p", "no:unraisableexception", "-p", "no:threadexception",
                                  "--assert=plain", "--no-header",
                                  "-W", "ignore::pytest.PytestAssertRewriteWarning"]))
        except BaseException:  # noqa: BLE001 - any crash of the child counts as a killed mutant
            rc = 98
        finally:
            sys.stdout.flush()
            os._exit(rc)
    deadline = t0 + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            with _suppress():
                os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "timeout", time.monotonic() - t0
        time.sleep(0.02)
    dt = time.monotonic() - t0
    if os.WIFSIGNALED(status):
        return "killed", dt
    rc = os.WEXITSTATUS(status)
    if rc == 0:
        return "survived", dt
    if rc == 97:
        return "skipped", dt
    if rc == 5:
        return "error", dt  # no tests collected
    return "killed", dt


class _suppress_import:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: Any) -> bool:
        return exc[0] is not None and issubclass(exc[0], ImportError)


class _suppress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: Any) -> bool:
        return exc[0] is not None and issubclass(exc[0], OSError)


def run_module(module: str, budget: float, timeout: float | None, max_mutants: int | None, verbose: bool,
               only: str | None, keys: set[str] | None = None) -> Result:
    res = Result(module)
    tests = [t for t in MODULE_TESTS[module]]
    missing = [t for t in tests if not (ROOT / t.split("::")[0]).exists()]
    if missing:
        res.error = f"missing test files {missing}"
        return res
    mutants, tree, _ = mutants_of(module)
    if only:
        mutants = [m for m in mutants if only in m.qualname]
    if keys is not None:
        mutants = [m for m in mutants if m.key in keys]
    res.mutants = mutants[:max_mutants] if max_mutants else mutants
    status, res.baseline_s = _run_child(module, None, None, tests, 1e9, verbose)
    if status != "survived":
        res.error = f"the unmutated tests do not pass ({status})"
        return res
    limit = timeout or max(10.0, 3.0 * res.baseline_s + 5.0)
    t_end = time.monotonic() + budget
    for n, m in enumerate(res.mutants):
        if time.monotonic() > t_end:
            break
        m.status, m.seconds = _run_child(module, tree, m, tests, limit, False)
        if m.status == "survived" and m.key in EQUIVALENT:
            m.status = "equivalent"
        if verbose or m.status == "survived":
            print(f"  [{n + 1}/{len(res.mutants)}] {m.status:9s} {m.seconds:5.1f}s {m.qualname} L{m.lineno}: "
                  f"{m.desc}   | {m.line_text.strip()[:90]}", flush=True)
    return res


def _counts(r: Result) -> dict[str, Any]:
    c = {s: sum(m.status == s for m in r.mutants) for s in ("killed", "survived", "timeout", "equivalent",
                                                           "skipped", "error", "not run")}
    run = len(r.mutants) - c["not run"] - c["skipped"]
    good = c["killed"] + c["timeout"] + c["equivalent"]
    c["mutants"] = len(r.mutants)
    c["pct"] = 100.0 * good / run if run else float("nan")
    return c


def print_table(results: list[Result]) -> None:
    head = f"{'module':28s} {'mutants':>7s} {'killed':>6s} {'survived':>8s} {'timeout':>7s} {'equiv':>5s} " \
           f"{'not run':>7s} {'killed %':>8s}"
    print(head)
    print("-" * len(head))
    for r in results:
        if r.error:
            print(f"{r.module:28s} ERROR: {r.error}")
            continue
        c = _counts(r)
        name = r.module + ("*" if r.module in MODULE_FUNCTIONS else "")
        print(f"{name:28s} {c['mutants']:7d} {c['killed']:6d} {c['survived']:8d} {c['timeout']:7d} "
              f"{c['equivalent']:5d} {c['not run'] + c['skipped']:7d} {c['pct']:7.1f}%")
    for r in results:
        if r.module in MODULE_FUNCTIONS:
            print(f"* {r.module}: only {', '.join(sorted(MODULE_FUNCTIONS[r.module]))} (MODULE_FUNCTIONS)")


def _load_result(d: dict[str, Any]) -> Result:
    r = Result(d["module"], baseline_s=d["baseline_s"], error=d["error"])
    for m in d["mutants"]:
        mu = Mutant(**{k: v for k, v in m.items() if k != "key"})
        if mu.status == "survived" and mu.key in EQUIVALENT:
            mu.status = "equivalent"
        r.mutants.append(mu)
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help="modules (paths as in MODULE_TESTS); default: --all")
    ap.add_argument("--all", action="store_true", help="every module in MODULE_TESTS")
    ap.add_argument("--list", action="store_true", help="print modules, their tests and mutant counts, and exit")
    ap.add_argument("--budget", type=float, default=600.0, help="seconds per module (default 600)")
    ap.add_argument("--timeout", type=float, default=None,
                    help="seconds per mutant (default 3x the unmutated run + 5 s, at least 10)")
    ap.add_argument("--max-mutants", type=int, default=None, help="only the first N mutants of each module")
    ap.add_argument("--function", default=None, help="only mutants in functions whose qualname contains this")
    ap.add_argument("--tests", nargs="+", default=None,
                    help="run these tests instead of the module's MODULE_TESTS entry (e.g. to measure a 'before')")
    ap.add_argument("--json", type=Path, default=None, help="write every mutant's result here")
    ap.add_argument("--rerun", type=Path, default=None,
                    help="only the mutants that survived in this earlier --json file (after adding tests)")
    ap.add_argument("--report", type=Path, nargs="+", default=None,
                    help="print the table of earlier --json files (EQUIVALENT applied again) and exit")
    ap.add_argument("-v", "--verbose", action="store_true", help="every mutant's result, and the baseline's output")
    a = ap.parse_args(argv)
    if a.report:  # a later file's results for the same mutants (a --rerun) replace the earlier ones
        merged: dict[str, Result] = {}
        for f in a.report:
            for d in json.loads(f.read_text()):
                r = _load_result(d)
                if r.module in merged and not r.error:
                    by_key = {m.key: m for m in r.mutants}
                    merged[r.module].mutants = [by_key.get(m.key, m) for m in merged[r.module].mutants]
                else:
                    merged[r.module] = r
        print_table(list(merged.values()))
        return 0
    modules = a.modules or (list(MODULE_TESTS) if a.all or a.list else [])
    unknown = [m for m in modules if m not in MODULE_TESTS and not (a.tests and (ROOT / m).is_file())]
    if unknown or not modules:
        ap.error(f"unknown modules {unknown}; known: {', '.join(MODULE_TESTS)}" if unknown else
                 "name modules or pass --all / --list")
    if a.list:
        for m in modules:
            only = f"functions: {','.join(sorted(MODULE_FUNCTIONS[m]))}  " if m in MODULE_FUNCTIONS else ""
            print(f"{m:28s} {len(mutants_of(m)[0]):4d} mutants  {only}tests: {' '.join(MODULE_TESTS[m])}")
        return 0
    sys.path.insert(0, str(ROOT))
    os.chdir(ROOT)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("RGBT_HYPOTHESIS_PROFILE", "mutation")  # tests/conftest.py: 12 examples per property
    _preimport()
    with _suppress_import():
        import torch

        torch.set_num_threads(1)
    if a.tests:
        for m in modules:
            MODULE_TESTS[m] = list(a.tests)
    results = []
    for m in modules:
        t0 = time.monotonic()
        print(f"== {m} (tests: {' '.join(MODULE_TESTS[m])})", flush=True)
        keys = None
        if a.rerun:
            keys = {mu["key"] for r0 in json.loads(a.rerun.read_text()) if r0["module"] == m
                    for mu in r0["mutants"] if mu["status"] == "survived"}
        r = run_module(m, a.budget, a.timeout, a.max_mutants, a.verbose, a.function, keys)
        print(f"   {time.monotonic() - t0:.0f} s (unmutated tests {r.baseline_s:.1f} s)", flush=True)
        results.append(r)
    print()
    print_table(results)
    if a.json:
        a.json.write_text(json.dumps([{"module": r.module, "error": r.error, "baseline_s": r.baseline_s,
                                       "functions": sorted(MODULE_FUNCTIONS.get(r.module, ())) or None,
                                       "counts": _counts(r) if not r.error else None,
                                       "mutants": [{**m.__dict__, "key": m.key} for m in r.mutants]}
                                      for r in results], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
