"""The ``rgbt`` command. Each subcommand lives in ``rgbt/commands/<name>.py`` with a ``register(sub)``."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from rgbt import __version__
from rgbt import commands as _commands
from rgbt.errors import RgbtError, UserError

__all__ = ["UserError", "build_parser", "command_names", "main"]


def command_names() -> list[str]:
    """Every subcommand's name (``rgbt/commands/<name>.py`` registers ``<name>`` with ``_`` as ``-``), sorted."""
    return sorted(m.name.replace("_", "-") for m in pkgutil.iter_modules(_commands.__path__)
                  if not m.name.startswith("_"))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``rgbt`` parser with every subcommand of ``rgbt.commands`` registered (``only``: just that one)."""
    parser = argparse.ArgumentParser(
        prog="rgbt",
        description="Calibrate an RGB + thermal camera rig from AprilTag boards and serve registered RGBT tensors.",
    )
    parser.add_argument("--version", action="version", version=f"rgbt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in command_names():
        if only is None or name == only:
            importlib.import_module(f"rgbt.commands.{name.replace('-', '_')}").register(sub)
    return parser


def _numpy_without_huge_pages() -> None:
    """Before numpy is first imported (the ``rgbt`` command; not when numpy is already loaded): numpy's transparent
    huge pages off, unless ``NUMPY_MADVISE_HUGEPAGE`` is set already. numpy asks for them (madvise) for every array
    of 4 MB or more; where the kernel zeroes and first compacts memory for each 2 MB page as it is touched (virtual
    machines in particular) that is most of a render's time: the full ``rgbt demo`` took 132.5 s (76 s of it system
    time) with them and 74.0 s without on the 2-core development VM, with the same results. Set
    ``NUMPY_MADVISE_HUGEPAGE=1`` to keep them."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


def main(argv: list[str] | None = None) -> int:
    """Run the ``rgbt`` command; returns the exit code (2 for a named rgbt error, printed as one line)."""
    _numpy_without_huge_pages()
    argv = sys.argv[1:] if argv is None else list(argv)
    # Only the named command's module is imported (``rgbt calibrate`` does not load torch for ``rgbt export``);
    # ``rgbt --help``, no command or an unknown one get the whole parser (its list and its error message).
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(first if first in command_names() else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except RgbtError as e:
        # Our own errors (BoardError, CalibrationError, ImageReadError, ...) name the file and the problem in
        # their message: one line. Anything else is a bug and keeps its traceback.
        print(f"rgbt {args.command}: error: {e}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
