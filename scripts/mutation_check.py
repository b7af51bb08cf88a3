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
_DET = "tests/test_mutation_detect.py::test_"  # detection refinement: each module its own subset, in kill order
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
    "rgbt/detect/refine.py": [_DET + t for t in (
        "refine_corners_edges_and_template_against_truth", "subpix_is_opencv_with_a_window_of_04_cell",
        "subpix_window_is_clipped_to_2_15", "subpix_refines_corners_on_the_border_and_skips_quads_outside",
        "refine_corners_none_empty_and_unknown", "refine_corners_subpix", "refine_corners_bright_tags",
        "refine_corners_small_blurred_tags", "refine_corners_degenerate_quads_among_good_ones",
        "subpix_stops_after_50_iterations", "refine_corners_flat_patch_is_left_unrefined_by_the_edges",
        "refine_corners_second_edge_pass_only_for_tags_that_moved", "refine_corners_auto_threshold_in_blur_sigmas",
        "refine_corners_auto_blur_floor", "refine_corners_blur_guess_is_clipped",
        "refine_corners_tag_too_large_for_the_template", "refine_corners_quiet_zone_between_tags",
        "refine_corners_single_tag_without_spacing")],
    "rgbt/detect/edges.py": [_DET + t for t in (
        "refine_edges_direct", "refine_corners_edges_and_template_against_truth", "edge_profiles_layout",
        "edges_and_template_do_not_depend_on_the_intensity_scale", "black_depth_by_hand", "side_samples_by_hand",
        "fit_lines_against_polyfit", "fit_lines_needs_three_points_and_a_spread", "accuracy_table[edges]",
        "blur_from_variance_undoes_the_truncation", "blur_from_variance_floor",
        "intersect_sides_by_hand", "refine_edges_in_groups", "refine_edges_mirrored_tags",
        "edges_reject_outlier_profiles", "refine_corners_bright_tags", "refine_corners_small_blurred_tags",
        "refine_corners_flat_patch_is_left_unrefined_by_the_edges", "refine_corners_auto_blur_floor",
        "refine_corners_tag_too_large_for_the_template", "refine_corners_quiet_zone_between_tags",
        "refine_corners_single_tag_without_spacing")],
    "rgbt/detect/template.py": [_DET + t for t in (
        "refine_template_iterations", "template_acceptance_rules", "template_jacobian_against_finite_differences",
        "project_against_opencv_and_finite_differences", "tag_model_grid_and_blur",
        "tag_model_keeps_grids_within_02_percent",
        "tag_model_sample_bilinear_and_derivatives", "template_windows_by_hand", "template_batches_by_hand",
        "refine_template_empty_unfitted_and_blur_guess", "refine_template_in_batches",
        "refine_template_follows_lens_distortion", "refine_corners_edges_and_template_against_truth",
        "accuracy_table[template]",
        "edges_and_template_do_not_depend_on_the_intensity_scale", "refine_corners_bright_tags",
        "refine_corners_small_blurred_tags", "refine_corners_quiet_zone_between_tags",
        "refine_corners_single_tag_without_spacing", "refine_edges_mirrored_tags",
        "refine_corners_blur_guess_is_clipped", "refine_corners_tag_too_large_for_the_template",
        "refine_corners_degenerate_quads_among_good_ones")],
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
_DR = "rgbt/detect/refine.py::"
_ZZ = ("cornerSubPix's zeroZone: OpenCV builds the dead zone only when both components are >= 0 "
       "(cornersubpix.cpp: `if (zeroZone.width >= 0 && zeroZone.height >= 0 && ...)`), so any pair with a negative "
       "component is 'no dead zone', like (-1, -1); checked on 20 random patches too")
_ROLL = ("np.roll by +1 instead of -1 pairs each corner with the other neighbour: the same four sides, so the "
         "shortest side (and the window / cell size) is the same")
_SIGN = ("the edge sign scales every profile derivative by 2 (exact in floating point); the edge fit uses it only "
         "in ratios (centroid, variance, 0.3 x median) and sign tests, so every result is bit-identical")
_FLOATEQ = "a float threshold met exactly (to the last bit) is the only input that tells the two comparisons apart"
_SPX = "cornerSubPix(g, pts, (win, win), (-1, -1), crit)"
EQUIVALENT.update({
    _DR + "refine_subpix::win = int(np.clip(round(0.4 * bit[i]), 2, 15)) if np.isfinite(bit[i]) else 2::83::2 -> 3":
        "unreachable: a non-finite cell size needs a non-finite (or > 1e300) corner, and such a quad is skipped "
        "by the in-image test below before the window is used",
    _DR + "refine_subpix::cv2." + _SPX + "::46::drop unary -": _ZZ,
    _DR + "refine_subpix::cv2." + _SPX + "::50::drop unary -": _ZZ,
    _DR + "refine_subpix::cv2." + _SPX + "::47::1 -> 0": _ZZ,
    _DR + "refine_subpix::cv2." + _SPX + "::47::1 -> 2": _ZZ,
    _DR + "refine_subpix::cv2." + _SPX + "::51::1 -> 0": _ZZ,
    _DR + "refine_subpix::cv2." + _SPX + "::51::1 -> 2": _ZZ,
    _DR + "refine_subpix::pts = q.astype(np.float32).reshape(-1, 1, 2).copy()::44::1 -> 2":
        "reshape(-1, 2, 2) of 4 points is a 2x2 two-channel array: OpenCV reads the same 4 Point2f in the same "
        "order, and the result is reshaped to (4, 2) again",
    _DR + "refine_subpix::bit = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).min(axis=1) / n::42::"
    "drop unary -": _ROLL,
    _DR + "refine_corners::bit = np.linalg.norm(np.roll(cur, -1, axis=1) - cur, axis=2).min(axis=1) / n::38::"
    "drop unary -": _ROLL,
    _DR + "refine_corners::corners = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)::61::1 -> 2": _NEG,
    _DR + "refine_corners::ids = np.asarray(ids, dtype=np.int64).reshape(-1)::51::1 -> 2": _NEG,
    _DR + "refine_corners::sign = 1.0 if dark_tags else -1.0::15::1.0 -> 2.0": _SIGN,
    _DR + "refine_corners::sign = 1.0 if dark_tags else -1.0::38::1.0 -> 2.0": _SIGN,
    _DR + "refine_corners::again = ~ok_e | (np.linalg.norm(cur - corners, axis=2).max(axis=1) > 0.2)::25::> -> >= (#0)":
        _FLOATEQ,
    _DR + "refine_corners::use_t = (bit < template_below * max(sigma, 0.3)) | ~ok_e::17::< -> <= (#0)": _FLOATEQ,
})
_DE = "rgbt/detect/edges.py::"
_DO = "rgbt/detect/edges.py::_refine_edges_once::"
_FLOOR = ("a division guard np.maximum(x, 1e-9) binds only for a side or cell under 2e-9 px; refine_corners passes "
          "only sane quads (every side >= 2 px, rgbt.detect.geometry.sane_quads)")
_CONV = ("the centroid iteration converges anyway (checked, not proven): on 7 rendered scenes x 2 starts (tests/"
         "test_mutation_detect.py's tilt, inv, small, tiny, sharp, framed, distorted) the corners move by at most ")
_LINE = "ok = (n >= 3) & (np.abs(det) > 1e-9 * np.maximum(n * n, 1))"
_CELLS = "cells_at = [np.clip(np.floor(ui + d * lat[..., None]), 0, n - 1).astype(np.intp) for d in (-1, 0, 1)]"
_DONE = "done = it >= 4 and np.max(np.abs(c_new - c)) < 1e-3"
_HQ = "hq = np.maximum(h_fin, hq0 * (0.5 ** it))[:, None] if it < 4 else np.full((len(b), 1), h_fin)"
_HQ4 = ("at it = 4 both branches give h_fin: hq0 <= 2.5 sigma + 1.5, and (2.5 sigma + 1.5) / 16 <= max(1, 1.5 sigma) = "
        "h_fin for every sigma >= 0.07 (and sigma >= 0.2 here)")
EQUIVALENT.update({
    _DE + "_side_samples::u = (np.arange(n)[:, None] + frac[None, :]).reshape(-1)::57::1 -> 2": _NEG,
    _DE + "refine_edges::if len(corners) <= step:::7::<= -> < (#0)":
        "with len(corners) == step the loop makes one group of all tags: one part concatenated, the median of one "
        "blur: the same arrays and value",
    _DO + "nrm[flip] *= -1  # outward::4::* -> /": "x / -1 == x * -1 exactly",
    _DO + 'flip = np.einsum("nsi,nsi->ns", nrm, 0.5 * (A + B) - corners.mean(axis=1)[:, None, :]) < 0::11::< -> <= '
    "(#0)": _FLOATEQ + " (a side whose line passes exactly through the centroid)",
    _DO + "usable = clean >= h_fin::13::>= -> > (#0)": _FLOATEQ,
    _DO + "usable &= h_fin <= reach::14::<= -> < (#0)": _FLOATEQ,
    _DO + "inside = np.abs(gm)[None, :] <= rq::13::<= -> < (#0)": _FLOATEQ,
    _DO + "good = sw > 0::11::> -> >= (#0)":
        "a profile with sw == 0 passes >= 0 but then fails sw > 0.3 * median(sw[good]) (a median of values >= 0), "
        "and if no sw is > 0 both versions end with no good profile",
    _DO + "good &= np.abs(c) < rq[:, 0] - 0.25::12::< -> <= (#0)": _FLOATEQ,
    _DO + "usable &= (ui > end[..., None]) & (ui < n - end[..., None])::15::> -> >= (#0)": _FLOATEQ,
    _DO + "usable &= (ui > end[..., None]) & (ui < n - end[..., None])::39::< -> <= (#0)": _FLOATEQ,
    _DO + "good &= sw > 0.3 * np.median(sw[good])::16::> -> >= (#0)": _FLOATEQ,
    _DO + _DONE + "::27::< -> <= (#0)": _FLOATEQ,
    _DO + "keep = good & (np.abs(res) <= thr[sid])::23::<= -> < (#0)": _FLOATEQ,
    _DO + _HQ + "::62::< -> <= (#0)": _HQ4,
    _DO + _HQ + "::67::4 -> 5": _HQ4,
    _DO + _CELLS + "::33::+ -> -": "d runs over (-1, 0, 1): ui - d * lat gives the same three cells",
    _DO + "coef, okfit = _fit_lines(sid, t, c, keep, 4 * N)::50::4 -> 5":
        "5 N rows instead of 4 N: the extra rows (no profiles, coefficients 0) are never indexed (sid < 4 N)",
    _DO + "n_keep = np.maximum(np.bincount(sid[keep], minlength=4 * N), 1)::69::1 -> 0":
        "a side keeps at least one profile once it has one (thr >= 3 x its RMS), so a count of 0 means no good "
        "profile on the side, and keep stays False there whatever thr is",
    _DO + "lat = (sigma + 0.25) / np.maximum(bit, 1e-9)  # (N, 4) cells::43::1e-09 -> 2e-09": _FLOOR,
    _DO + "end = (sigma + 0.5) / np.maximum(bit, 1e-9)  # near a corner the perpendicular side blurs in::42::"
    "1e-09 -> 2e-09": _FLOOR,
    _DO + 't = np.einsum("qi,qi->q", b - A[ni, si], e[ni, si]) / np.maximum(L[ni, si], 1e-9)::80::1e-09 -> 2e-09':
        _FLOOR,
    _DO + "e = (B - A) / np.maximum(L, 1e-9)[..., None]::32::1e-09 -> 2e-09": _FLOOR,
    _DE + "_intersect_sides::a_vec = nrm - (c1 / np.maximum(L, 1e-9))[..., None] * e  # (N, 4, 2)::38::1e-09 -> 2e-09":
        _FLOOR,
    _DE + "_blur_from_variance::sig_est = float(np.sqrt(max(v, 0.01)))::39::0.01 -> 0.02":
        "only the start of the fixed point for v < 0.02 px^2, where h / sigma >= 7 and the truncation factor is 1 "
        "to 1e-10: checked bit-identical for 200 variances in [0, 0.02) x h in (1, 1.5, 3, 10) (h_fin >= 1)",
    _DE + "_intersect_sides::move = np.linalg.norm(np.nan_to_num(out - corners, nan=1e9), axis=2).max(axis=1)::59::"
    "1000000000.0 -> 2000000000.0": "a NaN corner's move (1e9 or 2e9) is over the limit max(3, cell) either way "
                                   "(a cell is at most the image diagonal / n)",
    _DE + "_fit_lines::" + _LINE + "::21::> -> >= (#0)": _FLOATEQ,
    _DE + "_fit_lines::" + _LINE + "::60::1 -> 0": "ok needs n >= 3, where max(n * n, 0) == max(n * n, 1) == n * n",
    _DE + "_fit_lines::" + _LINE + "::60::1 -> 2": "ok needs n >= 3, where max(n * n, 2) == max(n * n, 1) == n * n",
    _DE + "_fit_lines::c0 = np.where(ok, (sd - c1 * st) / np.maximum(n, 1), 0.0)::57::1 -> 0":
        "the quotient is used only where ok, i.e. n >= 3 (max(n, 0) == max(n, 1) == n there)",
    _DE + "_fit_lines::c0 = np.where(ok, (sd - c1 * st) / np.maximum(n, 1), 0.0)::57::1 -> 2":
        "the quotient is used only where ok, i.e. n >= 3 (max(n, 2) == max(n, 1) == n there)",
    _DO + _DONE + "::15::>= -> > (#0)": _CONV + "2.3e-7 px (one more iteration before the stop test)",
    _DO + _DONE + "::21::4 -> 5": _CONV + "2.3e-7 px (the stop test one iteration later)",
    _DO + _DONE + "::55::0.001 -> 0.002": _CONV + "5.9e-5 px (a looser stop test)",
    _DO + _DONE + "::41::- -> +": _CONV + "1.9e-5 px (|c_new + c| < 1e-3 stops it only at c ~ 0, else it runs to 7)",
    _DO + "for _ in range(2):::19::2 -> 3": _CONV + "0 px (a third outlier round keeps the same profiles)",
})

_DT = "rgbt/detect/template.py::"
_SCALE = ("sc only scales the photometric tilt and curvature columns of J per tag; Levenberg-Marquardt with the "
          "diagonal scaling D = diag(JtJ) takes the same steps under column scaling (up to rounding and the 1e-12 "
          "on D), and sc changes only for a TL-BR diagonal under 2 px")
_SIGNQ = ("a / b and a * b have the same sign for b != 0; they differ only when a0 == d0 to the last bit (no contrast "
          "at the start)")
_CONVT = ("the fit converges anyway (checked, not proven): on 8 rendered scenes x 2 starts (tests/"
          "test_mutation_detect.py's tilt, inv, small, tiny, sharp, framed, distorted, ramp3) the template's corners "
          "move by at most ")
_WSUM = ("the summed model weights (1 - B) and B of a fitted tag (>= 30 pixels, on both sides of its black border) are "
         "far above 2e-9")
_UNREACH_T0 = ("unreachable: _select_pixels returns False only for a batch without tags, and template_batches never "
               "makes an empty batch")
_RGRID = ("the grid resolution R = clip(ceil(2.5 / sig_cells), 4, 20) is 20 for every sig_cells under 0.125, so floors "
          "of 0.05 or 0.1 (and a g_min of exactly 0, which gives 0.05 either way) give the same R")
_FEW = ("only a tag with fewer than 2 pixels gets another centre, and such a tag is 'few' (< 30 pixels): never "
        "stepped, never ok, and its pixels enter only its own cost")
EQUIVALENT.update({
    _DT + '_TagModel.__init__::self._su = self._sv = np.zeros(0)::39::0 -> 1':
        "never read: render compares with _su / _sv only once a grid exists, and the first render sets them",
    _DT + '_TagModel.render::redo = (np.abs(su / self._su[at] - 1) > 2e-3) | (np.abs(sv / self._sv[at] - 1) > 2e-3)::'
    '20::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TagModel.render::redo = (np.abs(su / self._su[at] - 1) > 2e-3) | (np.abs(sv / self._sv[at] - 1) > 2e-3)::'
    '61::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TagModel.sample::flat = grids.reshape(-1)::30::1 -> 2':
        _NEG,
    _DT + 'refine_template::for o, r in zip(out, res, strict=True):::41::True -> False':
        _STRICT,
    _DT + 'template_windows::ok = np.isfinite(r).all(axis=(1, 2)) & (np.abs(r) < 1e7).all(axis=(1, 2))::44::< -> <= ('
    '#0)':
        _FLOATEQ,
    _DT + 'template_windows::r = np.where(np.isfinite(r), r, 0.0)::36::0.0 -> 1.0':
        "non-finite ring points: ok is already False for that tag, whose lo / hi are never used",
    _DT + 'template_windows::hi = np.clip(np.ceil(r.max(axis=1)), -1, [w_img - 1, h_img - 1])::42::1 -> 2':
        "a hi below 0 fails hi >= lo (lo >= 0) whether it is clipped at -1 or -2",
    _DT + 'template_windows::area = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0) * np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)::'
    '47::0 -> 1':
        "a count clipped at 0 or 1 differs only where hi < lo, and such a window is refused by hi >= lo anyway",
    _DT + 'template_windows::area = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0) * np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)::'
    '88::0 -> 1':
        "a count clipped at 0 or 1 differs only where hi < lo, and such a window is refused by hi >= lo anyway",
    _DT + '_TemplateFit.__init__::self.bit = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2).min(axis='
    '1) / n::51::drop unary -':
        _ROLL,
    _DT + '_TemplateFit._select_pixels::return False::12::return None':
        _UNREACH_T0,
    _DT + '_TemplateFit._select_pixels::return False::19::False -> True':
        _UNREACH_T0,
    _DT + '_TemplateFit._select_pixels::out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)::24::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)::35::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)::45::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::out_u, out_v = (pu < 0) | (pu > n), (pv < 0) | (pv > n)::56::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~'
    '(out_u & out_v)::15::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~'
    '(out_u & out_v)::31::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~'
    '(out_u & out_v)::50::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::sel = (pu > -g_out) & (pu < n + g_out) & (pv > -g_out) & (pv < n + g_out) & ~'
    '(out_u & out_v)::66::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::cnt0 = np.maximum(np.bincount(tag_of, minlength=T), 1)::60::1 -> 0':
        "every tag of a batch has a window of at least one pixel, so its count is >= 1 = max(count, 0)",
    _DT + '_TemplateFit._select_pixels::sig_cells = max(0.05, sigma * g_min) if math.isfinite(g_min) and g_min > 0 el'
    'se 0.05::24::0.05 -> 0.1':
        _RGRID,
    _DT + '_TemplateFit._select_pixels::sig_cells = max(0.05, sigma * g_min) if math.isfinite(g_min) and g_min > 0 el'
    'se 0.05::73::> -> >= (#0)':
        _RGRID,
    _DT + '_TemplateFit._select_pixels::sig_cells = max(0.05, sigma * g_min) if math.isfinite(g_min) and g_min > 0 el'
    'se 0.05::88::0.05 -> 0.1':
        _RGRID,
    _DT + '_TemplateFit._select_pixels::sel &= (B_sel > 0.002) & (B_sel < 0.998)::16::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::sel &= (B_sel > 0.002) & (B_sel < 0.998)::34::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit._start::xc = np.bincount(tag_of, x, T) / np.maximum(counts, 1)::60::1 -> 0':
        _FEW,
    _DT + '_TemplateFit._start::xc = np.bincount(tag_of, x, T) / np.maximum(counts, 1)::60::1 -> 2':
        _FEW,
    _DT + '_TemplateFit._start::yc = np.bincount(tag_of, y, T) / np.maximum(counts, 1)::60::1 -> 0':
        _FEW,
    _DT + '_TemplateFit._start::yc = np.bincount(tag_of, y, T) / np.maximum(counts, 1)::60::1 -> 2':
        _FEW,
    _DT + '_TemplateFit._start::sc = np.maximum(np.linalg.norm(corners[:, 0] - corners[:, 2], axis=1), 1.0)::79::1.0 '
    '-> 2.0':
        _SCALE,
    _DT + '_TemplateFit._start::a0 = np.bincount(tag_of, (1 - B0) * obs, T) / np.maximum(wa, 1e-9)::69::1e-09 -> 2e-09':
        _WSUM,
    _DT + '_TemplateFit._start::d0 = np.bincount(tag_of, B0 * obs, T) / np.maximum(wb, 1e-9)::63::1e-09 -> 2e-09':
        _WSUM,
    _DT + '_TemplateFit.solve::ranges = list(zip(px.starts, px.ends, strict=True))::57::True -> False':
        _STRICT,
    _DT + '_TemplateFit.solve::I_new, _ = self.evaluate(Hn, bn, pn, False, px)::49::False -> True':
        "the same intensities; the Jacobian computed along is dropped",
    _DT + '_TemplateFit.solve::better = (cost_new < cost[a]) & (jump <= np.maximum(1.0, 0.4 * bit[a]))::22::< -> <= '
    '(#0)':
        _FLOATEQ,
    _DT + '_TemplateFit.solve::better = (cost_new < cost[a]) & (jump <= np.maximum(1.0, 0.4 * bit[a]))::45::<= -> < '
    '(#0)':
        _FLOATEQ,
    _DT + '_TemplateFit.solve::done[a] |= (better & (jump < 5e-3)) | (~better & (lam[a] > 1e6))::34::< -> <= (#0)':
        _FLOATEQ,
    _DT + '_TemplateFit.solve::done[a] |= (better & (jump < 5e-3)) | (~better & (lam[a] > 1e6))::62::> -> >= (#0)':
        _FLOATEQ,
    _DT + '_refine_template_batch::return corners.copy(), quad_centres(corners), np.zeros(T, bool), np.full(T, sigma)'
    '::8::return None':
        _UNREACH_T0,
    _DT + "_TemplateFit.result::& (phot[:, 3] * (self.a0 - self.d0) > 0) & ~self.few & (np.abs(bow).max(axis=1) < 0.1 "
    "* bit * n))::70::< -> <= (#0)": _FLOATEQ,
    _DT + "_TemplateFit.result::& (phot[:, 3] * (self.a0 - self.d0) > 0) & ~self.few & (np.abs(bow).max(axis=1) < 0.1 "
    "* bit * n))::17::* -> /": _SIGNQ,
    _DT + "_TemplateFit.result::ok = (np.isfinite(pts).all(axis=(1, 2)) & (move <= np.maximum(3.0, bit))::51::<= -> < "
    "(#0)": _FLOATEQ,
    _DT + '_TemplateFit._select_pixels::model = _TagModel(cells, R, margin=2)::43::2 -> 3':
        _CONVT + "2.9e-4 px (a wider white margin around the model grid)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::30::0 -> 1':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::33::0 -> 1':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::36::1 -> 2':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::49::0 -> 1':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::73::1 -> 2':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::78::0 -> 1':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit._start::self.csq = np.array([[0, 0, 1], [self.n, 0, 1], [self.n, self.n, 1], [0, self.n, 1]], '
    'np.float64)::89::1 -> 2':
        _CONVT + "2.5e-4 px (these corners only measure how far a step moves the tag: trust region and stop)",
    _DT + '_TemplateFit.evaluate::for _ in range(3):  # fixed point of H(p) = x - bow(p); the bow is a fraction of a p'
    'ixel::27::3 -> 4':
        _CONVT + "4.8e-5 px (the bow's fixed point has converged after 3 steps)",
    _DT + '_TemplateFit.solve::D = np.einsum("tii->ti", JtJ) + 1e-12::16::+ -> -':
        _CONVT + "1e-13 px (D is the diagonal of JtJ, many orders above 1e-12)",
    _DT + '_TemplateFit.solve::D = np.einsum("tii->ti", JtJ) + 1e-12::44::1e-12 -> 2e-12':
        _CONVT + "1e-13 px (D is the diagonal of JtJ, many orders above 1e-12)",
    _DT + '_TemplateFit.solve::done[a] |= (better & (jump < 5e-3)) | (~better & (lam[a] > 1e6))::41::0.005 -> 0.01':
        _CONVT + "4.6e-4 px (a looser stop test)",
    _DT + '_TemplateFit.solve::done[a] |= (better & (jump < 5e-3)) | (~better & (lam[a] > 1e6))::71::1000000.0 -> '
    '2000000.0':
        _CONVT + "0 px (no tag reaches the heavy-damping stop)",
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
