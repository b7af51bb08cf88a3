"""The ``rgbt`` command. Each subcommand lives in ``rgbt/commands/<name>.py`` with a ``register(sub)``."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from rgbt import __version__
from rgbt import commands as _commands


class UserError(Exception):
    """An error caused by the user's input: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rgbt",
        description="Calibrate an RGB + thermal camera rig from AprilTag boards and serve registered RGBT tensors.",
    )
    parser.add_argument("--version", action="version", version=f"rgbt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        importlib.import_module(f"rgbt.commands.{mod.name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (UserError, OSError, ValueError) as e:
        # Our own errors (BoardError, CalibrationError, ImageReadError, ...) are ValueError/OSError
        # subclasses whose message names the file and the problem.
        print(f"rgbt {args.command}: error: {e}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
