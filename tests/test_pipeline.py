"""``rgbt.pipeline.prepare_calibration``: the one library entry point of the prep step gives what ``rgbt calibrate``
and ``scripts/prepare_calibration.py`` write, with the command's defaults and named errors."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import pytest
from helpers import calibrate_flight_argv, mini_flight

from rgbt.calibration import load_calibration
from rgbt.cli import build_parser, main
from rgbt.commands.calibrate import options_from_args
from rgbt.errors import PairingError
from rgbt.pipeline import PrepOptions, PrepResult, prepare_calibration
from rgbt.rig import format_summary
from rgbt.sidecar import prep_evidence, save_calibration_split

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, calibrated many ways

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "prepare_calibration.py"


def test_pipeline_gives_the_command_calibration(flight_a, tmp_path):
    """Same inputs and options as the ``rgbt calibrate`` run of the fixture: the same calibration file and sidecar
    (the command writes them with ``save_calibration_split`` and ``prep_evidence``)."""
    flight_dir, cmd, _ = flight_a
    lines: list[str] = []
    res = prepare_calibration(PrepOptions(
        board=flight_dir / "board.yaml", rgb=flight_dir / "board/rgb", thermal=flight_dir / "board/thermal",
        distance_m=30.0, check_rgb=flight_dir / "facade/rgb", check_thermal=flight_dir / "facade/thermal",
        check_board=flight_dir / "facade_board.yaml", progress=False), log=lines.append)
    assert isinstance(res, PrepResult) and not res.notices
    out, side = save_calibration_split(res.calibration, tmp_path / "calibration.json", evidence=prep_evidence(res))
    assert json.loads(out.read_text()) == json.loads((flight_dir / "calibration.json").read_text())
    assert json.loads(side.read_text()) == json.loads((flight_dir / "calibration.errors.json").read_text())
    assert res.summary == format_summary(cmd)
    assert lines[0] == "pairing (stem): 14 pairs" and lines[-1] == "14 of 14 pairs share tags between the cameras"
    assert res.sweep is None and res.sweep_table == ""
    assert len(res.points) == 14 and len(res.checks) == 3 and res.rgb_result is not None


def test_options_have_the_command_defaults():
    args = build_parser().parse_args(["calibrate", "--board", "b.yaml", "--out", "c.json"])
    assert options_from_args(args) == PrepOptions("b.yaml")
    args = build_parser().parse_args(["calibrate", "--board", "b.yaml", "--out", "c.json", "--rgb", "r",
                                      "--distance-m", "inf", "--no-centres", "--no-progress", "--holdout", "0"])
    assert options_from_args(args) == PrepOptions(Path("b.yaml"), rgb="r", distance_m=None, include_centres=False,
                                                  progress=False, holdout=0.0)


def test_pipeline_errors_are_named(flight_a, tmp_path):
    flight_dir, _, _ = flight_a
    board = flight_dir / "board.yaml"
    with pytest.raises(PairingError, match="give the images with --rgb"):
        prepare_calibration(board=board)
    (tmp_path / "rgb").mkdir()
    (tmp_path / "thermal").mkdir()
    with pytest.raises(PairingError, match="no RGB/thermal image pairs found"):
        prepare_calibration(board=board, rgb=tmp_path / "rgb", thermal=tmp_path / "thermal", progress=False)
    with pytest.raises(PairingError, match="nowhere: no such folder"):
        prepare_calibration(PrepOptions(board, rgb=tmp_path / "nowhere"), progress=False)


def test_script_writes_what_the_command_writes(flight_a, tmp_path, capsys):
    """scripts/prepare_calibration.py: the command's options and output, through the pipeline."""
    flight_dir, _, _ = flight_a
    rgb, th = mini_flight(flight_dir, tmp_path)
    argv = ["--board", str(flight_dir / "board.yaml"), "--rgb", str(rgb), "--thermal", str(th),
            "--rgb-camera", str(tmp_path / "rgb_cam.json"), "--thermal-camera", str(tmp_path / "thermal_cam.json"),
            "--distance-m", "30", "--no-progress"]
    assert main(["calibrate", *argv, "--out", str(tmp_path / "cmd/calibration.json")]) == 0
    cmd_out = capsys.readouterr().out
    script_main = runpy.run_path(str(SCRIPT))["main"]
    assert script_main([*argv, "--out", str(tmp_path / "script/calibration.json")]) == 0
    script_out = capsys.readouterr().out
    for name in ("calibration.json", "calibration.errors.json"):
        assert json.loads((tmp_path / "script" / name).read_text()) == json.loads((tmp_path / "cmd" / name).read_text())
    assert script_out.replace(str(tmp_path / "script"), str(tmp_path / "cmd")) == cmd_out
    assert load_calibration(tmp_path / "cmd/calibration.json").errors["evaluated_on"] == \
        "fitted pairs (no pairs held out)"
    # A bad input: one line, exit 2, as the command.
    assert script_main(["--board", str(flight_dir / "board.yaml"), "--out", str(tmp_path / "x.json")]) == 2
    assert "give the images with --rgb" in capsys.readouterr().err


def test_flight_argv_is_the_pipeline_options(flight_a):
    """The fixture's command line and the options of test_pipeline_gives_the_command_calibration agree."""
    flight_dir, _, _ = flight_a
    args = build_parser().parse_args(calibrate_flight_argv(flight_dir, flight_dir / "calibration.json"))
    assert options_from_args(args) == PrepOptions(
        board=flight_dir / "board.yaml", rgb=flight_dir / "board/rgb", thermal=flight_dir / "board/thermal",
        distance_m=30.0, check_rgb=flight_dir / "facade/rgb", check_thermal=flight_dir / "facade/thermal",
        check_board=flight_dir / "facade_board.yaml", progress=False)
