"""Every option of every ``rgbt`` command is exercised through the command line by a named test (issue 13).

``OPTIONS`` maps each (command, option string) of the parsers ``rgbt.cli.build_parser`` builds to the test that
runs the command with it (``rgbt.cli.main([...])`` or a subprocess) and asserts an effect; ``COMMANDS`` maps
each command to one test that runs it. The audit fails when a parser has an option (or a command) the tables
lack, when a table names an option that no longer exists, when the named function is not in that file
(found by AST, so a renamed or deleted test is caught), or when its source does not contain the option string
(the command's name for ``COMMANDS``). A new option therefore needs a test before the suite passes again.

A named function is a ``test_*`` function of a ``tests/test_*.py`` file, or a helper/fixture of
``tests/helpers.py`` / ``tests/conftest.py`` that a session fixture runs through the command line (e.g.
``calibrate_flight_argv``: every ``flight_a``/``flight_b`` test calibrates with it).
"""

from __future__ import annotations

import argparse
import ast
import functools
from pathlib import Path

from rgbt.cli import build_parser

TESTS = Path(__file__).resolve().parent

CALIBRATE = "tests/test_cli_calibrate_options.py::"
EXPORT = "tests/test_cli_export_options.py::"
OTHERS = "tests/test_cli_command_options.py::"
# calibrate with given cameras and a skipped image
HOSTILE = "tests/test_hostile_commands.py::test_calibrate_skips_an_unreadable_image_writes_and_exits_3"

COMMANDS = {
    "board": "tests/test_commands_board.py::test_board_command_writes_true_scale_svg_and_png",
    "calibrate": HOSTILE,
    "calibrate-camera": "tests/test_commands_calibrate_camera.py::test_cli_calibrates_a_folder_and_skips_a_bad_image",
    "demo": OTHERS + "test_demo_seed_distance_and_no_training_scenes",
    "detect": "tests/test_commands_detect.py::test_cli_text_json_and_exit_codes",
    "export": "tests/test_export_command.py::test_cli_skips_bad_inputs_names_them_and_exits_3",
    "inspect": "tests/test_commands_inspect.py::test_a_pair_with_metadata_in_the_thermal_file_only_and_a_calibration",
    "preview": "tests/test_preview.py::test_preview_command",
    "report": "tests/test_report.py::test_report_cli",
    "verify": "tests/test_export_verify.py::test_manifest_records_each_shards_real_size_and_sha256",
}

OPTIONS = {
    ("rgbt", "--version"): OTHERS + "test_version",
    ("calibrate", "--verbose"): "tests/test_cmd_calibrate.py::test_per_view_tables_only_with_verbose",
    ("calibrate-camera", "--verbose"): "tests/test_commands_calibrate_camera.py::"
                                       "test_cli_calibrates_a_folder_and_skips_a_bad_image",
    ("export", "--geometry"): "tests/test_export_geometry.py::scored",
    ("export", "--min-score"): "tests/test_export_geometry.py::scored",
    ("export", "--score"): "tests/test_export_geometry.py::test_depth_dir_in_export",
    ("export", "--depth-dir"): "tests/test_export_geometry.py::test_depth_dir_in_export",
    ("export", "--depth-scale"): "tests/test_export_geometry.py::test_depth_scale_in_export_changes_the_geometry",
    # board
    ("board", "--board"): COMMANDS["board"],
    ("board", "--out"): COMMANDS["board"],
    ("board", "--dpi"): COMMANDS["board"],
    # calibrate
    ("calibrate", "--board"): "tests/test_cmd_calibrate.py::test_calibrate_bad_inputs",
    ("calibrate", "--rgb"): "tests/test_cmd_calibrate.py::test_calibrate_bad_inputs",
    ("calibrate", "--thermal"): "tests/test_cmd_calibrate.py::test_calibrate_bad_inputs",
    ("calibrate", "--out"): "tests/test_cmd_calibrate.py::test_calibrate_bad_inputs",
    ("calibrate", "--manifest"): CALIBRATE + "test_calibrate_manifest_and_outlier_px",
    ("calibrate", "--report"): CALIBRATE + "test_calibrate_lens_models_solver_centres_and_report",
    ("calibrate", "--model-rgb"): CALIBRATE + "test_calibrate_lens_models_solver_centres_and_report",
    ("calibrate", "--model-thermal"): CALIBRATE + "test_calibrate_lens_models_solver_centres_and_report",
    ("calibrate", "--rgb-camera"): HOSTILE,
    ("calibrate", "--thermal-camera"): HOSTILE,
    ("calibrate", "--distance-m"): CALIBRATE + "test_calibrate_check_scenes_and_strict",
    ("calibrate", "--extrinsics"): CALIBRATE + "test_calibrate_lens_models_solver_centres_and_report",
    ("calibrate", "--outlier-px"): CALIBRATE + "test_calibrate_manifest_and_outlier_px",
    ("calibrate", "--no-centres"): CALIBRATE + "test_calibrate_lens_models_solver_centres_and_report",
    ("calibrate", "--holdout"): CALIBRATE + "test_calibrate_seed_and_holdout_decide_the_held_out_pairs",
    ("calibrate", "--seed"): CALIBRATE + "test_calibrate_seed_and_holdout_decide_the_held_out_pairs",
    ("calibrate", "--check-rgb"): CALIBRATE + "test_calibrate_check_scenes_and_strict",
    ("calibrate", "--check-thermal"): CALIBRATE + "test_calibrate_check_scenes_and_strict",
    ("calibrate", "--check-board"): CALIBRATE + "test_calibrate_check_scenes_and_strict",
    ("calibrate", "--sweep"): CALIBRATE + "test_calibrate_sweep",
    ("calibrate", "--backend"): CALIBRATE + "test_calibrate_backend_pupil_without_the_package",
    ("calibrate", "--strict"): CALIBRATE + "test_calibrate_check_scenes_and_strict",
    ("calibrate", "--force"): CALIBRATE + "test_calibrate_manifest_and_outlier_px",
    ("calibrate", "--no-progress"): HOSTILE,
    # calibrate-camera
    ("calibrate-camera", "--board"): COMMANDS["calibrate-camera"],
    ("calibrate-camera", "--images"): COMMANDS["calibrate-camera"],
    ("calibrate-camera", "--out"): COMMANDS["calibrate-camera"],
    ("calibrate-camera", "--camera"): COMMANDS["calibrate-camera"],
    ("calibrate-camera", "--no-progress"): COMMANDS["calibrate-camera"],
    ("calibrate-camera", "--model"): OTHERS + "test_calibrate_camera_model_min_views_and_centres",
    ("calibrate-camera", "--min-views"): OTHERS + "test_calibrate_camera_model_min_views_and_centres",
    ("calibrate-camera", "--include-centres"): OTHERS + "test_calibrate_camera_model_min_views_and_centres",
    ("calibrate-camera", "--force"):
        "tests/test_cmd_calibrate_refusal.py::test_wrong_board_file_is_refused_and_nothing_is_written",
    # demo (the README's variant in tests/test_readme.py runs it in a subprocess too)
    **{("demo", o): COMMANDS["demo"] for o in ("--out", "--views", "--facades", "--scenes", "--seed", "--rgb-size",
                                               "--distance-m", "--no-progress")},
    # detect
    ("detect", "--board"): COMMANDS["detect"],
    ("detect", "--json"): COMMANDS["detect"],
    ("detect", "--no-progress"): COMMANDS["detect"],
    ("detect", "--camera"): OTHERS + "test_detect_camera_and_debug_dir",
    ("detect", "--debug-dir"): OTHERS + "test_detect_camera_and_debug_dir",
    ("detect", "--refine"): OTHERS + "test_detect_refine",
    ("detect", "--backend"): "tests/test_detect_backends.py::test_missing_pupil_apriltags_is_a_clear_error",
    # export
    ("export", "--rgb"): COMMANDS["export"],
    ("export", "--thermal"): COMMANDS["export"],
    ("export", "--calibration"): COMMANDS["export"],
    ("export", "--distance-m"): COMMANDS["export"],
    ("export", "--out"): COMMANDS["export"],
    ("export", "--samples-per-shard"): COMMANDS["export"],
    ("export", "--quiet"): COMMANDS["export"],
    ("export", "--manifest"): "tests/test_export_command.py::test_manifest_csv_with_missing_twin",
    ("export", "--dtype"): EXPORT + "test_export_thermal_range_and_image_dtype",
    ("export", "--image-dtype"): EXPORT + "test_export_thermal_range_and_image_dtype",
    ("export", "--thermal-range"): EXPORT + "test_export_thermal_range_and_image_dtype",
    ("export", "--masks"): EXPORT + "test_export_masks_and_ignore_index",
    ("export", "--ignore-index"): EXPORT + "test_export_masks_and_ignore_index",
    ("export", "--mask-frame"): EXPORT + "test_export_mask_frame",
    ("export", "--num-shards"): EXPORT + "test_export_num_shards_and_shard_index_split_the_work",
    ("export", "--shard-index"): EXPORT + "test_export_num_shards_and_shard_index_split_the_work",
    ("export", "--workers"): EXPORT + "test_export_workers_give_the_same_shards",
    ("export", "--format"): "tests/test_export_layouts.py::test_cli_format_cmx_and_a_folder_in_the_way",
    ("export", "--split"): EXPORT + "test_export_split_and_seed_of_a_folder_layout",
    ("export", "--seed"): EXPORT + "test_export_split_and_seed_of_a_folder_layout",
    ("export", "--engine"): "tests/test_export_ray_cluster.py::test_cli_export_on_the_cluster_matches_the_local_engine",
    ("export", "--ray-address"):
        "tests/test_export_ray_cluster.py::test_cli_export_on_the_cluster_matches_the_local_engine",
    ("export", "--resume"): "tests/test_export_resume.py::test_existing_export_is_kept_unless_asked",
    ("export", "--overwrite"): "tests/test_export_resume.py::test_existing_export_is_kept_unless_asked",
    # inspect
    ("inspect", "--pair"): COMMANDS["inspect"],
    ("inspect", "--json"): OTHERS + "test_inspect_json_of_a_calibration",
    # preview
    **{("preview", o): COMMANDS["preview"] for o in ("--rgb", "--thermal", "--masks", "--calibration", "--distance-m",
                                                     "--index", "--out")},
    ("preview", "--manifest"): OTHERS + "test_preview_manifest_classes_and_mask_frame",
    ("preview", "--classes"): OTHERS + "test_preview_manifest_classes_and_mask_frame",
    ("preview", "--mask-frame"): OTHERS + "test_preview_manifest_classes_and_mask_frame",
    # report
    ("report", "--out"): COMMANDS["report"],
    ("report", "--rgb-image"): OTHERS + "test_report_overlay_of_given_images",
    ("report", "--thermal-image"): OTHERS + "test_report_overlay_of_given_images",
    ("report", "--html"): "tests/test_report_html.py::report",  # the module fixture every page test reads
}


def parser_options() -> dict[tuple[str, str], argparse.Action]:
    """(command, option string) -> action, for the root parser ("rgbt") and every subcommand; -h/--help aside."""
    root = build_parser()
    out = {("rgbt", s): a for a in root._actions for s in a.option_strings if s not in ("-h", "--help")}
    sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        out.update({(name, s): a for a in p._actions for s in a.option_strings if s not in ("-h", "--help")})
    return out


def commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


@functools.cache
def cli_test_functions() -> dict[str, str]:
    """"tests/FILE.py::name" -> source of every ``test_*`` function and fixture of the test files and every
    function of helpers.py and conftest.py (module level, by AST)."""
    out = {}
    for f in sorted(TESTS.glob("*.py")):
        if not (f.name.startswith("test_") or f.name in ("helpers.py", "conftest.py")):
            continue
        src = f.read_text()
        for node in ast.parse(src).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if f.name.startswith("test_") and not node.name.startswith("test_") and not _is_fixture(node):
                    continue
                out[f"tests/{f.name}::{node.name}"] = ast.get_source_segment(src, node)
    return out


def _is_fixture(node: ast.FunctionDef) -> bool:
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        if isinstance(target, ast.Attribute) and target.attr == "fixture":
            return True
    return False


def _quoted(text: str, source: str) -> bool:
    return f'"{text}"' in source or f"'{text}'" in source


def audit(options: dict, table: dict[tuple[str, str], str], funcs: dict[str, str]) -> list[str]:
    """The problems of an option table against the parsers' options and the tests' sources (empty: none)."""
    bad = [f"{cmd} {opt}: no entry in OPTIONS (write a CLI test that shows its effect)"
           for cmd, opt in sorted(set(options) - set(table))]
    bad += [f"{cmd} {opt}: in OPTIONS but no parser has it" for cmd, opt in sorted(set(table) - set(options))]
    for (cmd, opt), test in sorted(table.items()):
        if test not in funcs:
            bad.append(f"{cmd} {opt}: {test} does not exist")
        elif not _quoted(opt, funcs[test]):
            bad.append(f"{cmd} {opt}: {test} does not contain {opt!r}")
    return bad


def test_every_option_has_a_test_through_the_cli():
    bad = audit(parser_options(), OPTIONS, cli_test_functions())
    assert not bad, "\n".join(bad)


def test_every_command_has_a_test_through_the_cli():
    assert sorted(COMMANDS) == commands()
    funcs = cli_test_functions()
    for cmd, test in COMMANDS.items():
        assert test in funcs, f"{cmd}: {test} does not exist"
        assert _quoted(cmd, funcs[test]) and "main(" in funcs[test], f"{cmd}: {test} does not run it"


def test_the_audit_catches_a_new_option_a_renamed_test_and_a_test_without_the_option(monkeypatch):
    """The audit itself: an option added to a parser, an entry naming a missing test, a test lacking the option."""
    import rgbt.commands.board as board_cmd

    real = board_cmd.register

    def register(sub):
        real(sub)
        sub.choices["board"].add_argument("--brand-new", action="store_true")

    monkeypatch.setattr(board_cmd, "register", register)
    options = parser_options()
    monkeypatch.undo()
    funcs = cli_test_functions()
    assert audit(options, OPTIONS, funcs) == ["board --brand-new: no entry in OPTIONS (write a CLI test that shows "
                                              "its effect)"]
    table = {**OPTIONS, ("board", "--brand-new"): "tests/test_commands_board.py::test_renamed_away"}
    assert audit(options, table, funcs) == ["board --brand-new: tests/test_commands_board.py::test_renamed_away "
                                            "does not exist"]
    table[("board", "--brand-new")] = COMMANDS["board"]
    assert audit(options, table, funcs) == [f"board --brand-new: {COMMANDS['board']} does not contain '--brand-new'"]
    assert audit(parser_options(), table, funcs)[0] == "board --brand-new: in OPTIONS but no parser has it"
