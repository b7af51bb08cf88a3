"""``rgbt.cli.main`` imports only the named command's module: the same parser for that command, a fast start."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from rgbt.cli import build_parser, command_names, main

# one command line per command (its required options; nothing runs: only parsed)
ARGV = {
    "board": ["board", "--board", "b.yaml", "--out", "stem"],
    "calibrate": ["calibrate", "--board", "b.yaml", "--rgb", "r", "--thermal", "t", "--out", "c.json"],
    "calibrate-camera": ["calibrate-camera", "--board", "b.yaml", "--images", "i", "--out", "c.json"],
    "demo": ["demo", "--out", "d"],
    "detect": ["detect", "--board", "b.yaml", "x.png"],
    "export": ["export", "--rgb", "r", "--thermal", "t", "--calibration", "c.json", "--out", "o"],
    "inspect": ["inspect", "c.json"],
    "preview": ["preview", "--rgb", "r", "--thermal", "t", "--calibration", "c.json", "--out", "o", "--index", "0"],
    "report": ["report", "c.json", "--out", "o"],
    "verify": ["verify", "o"],
}


def _parsed(parser: argparse.ArgumentParser, argv: list[str]) -> dict:
    return {k: v for k, v in vars(parser.parse_args(argv)).items() if k != "func"}


def test_every_command_has_a_command_line_here():
    assert sorted(ARGV) == command_names()


@pytest.mark.parametrize("name", sorted(ARGV))
def test_the_one_command_parser_parses_as_the_whole_parser(name):
    one, whole = build_parser(only=name), build_parser()
    assert _parsed(one, ARGV[name]) == _parsed(whole, ARGV[name])
    assert one.parse_args(ARGV[name]).func.__module__ == whole.parse_args(ARGV[name]).func.__module__
    assert list(one._subparsers._group_actions[0].choices) == [name]  # noqa: SLF001 - argparse keeps them there


def test_help_and_unknown_commands_get_the_whole_parser(capsys):
    assert main([]) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in command_names())
    with pytest.raises(SystemExit) as e:
        main(["calibrat"])
    assert e.value.code == 2 and "invalid choice: 'calibrat'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["calibrate", "--help"], ["report", "--help"], ["verify", "--help"], ["--help"]])
def test_light_commands_do_not_import_torch(argv):
    """In a fresh interpreter: ``rgbt calibrate``, ``report`` and ``verify`` load neither torch nor kornia (the
    export package imports its torch-using modules on first use); ``rgbt --help`` loads every command, some of
    which need torch."""
    code = ("import sys\nfrom rgbt.cli import main\ntry:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules, 'kornia' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code.format(argv=argv)], capture_output=True, text=True,
                         check=True).stdout.split()[-2:]
    assert out == (["True", "True"] if argv == ["--help"] else ["False", "False"]), (argv, out)
