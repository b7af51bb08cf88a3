"""Optional dependencies through one door: a missing package names the extra that installs it."""

from __future__ import annotations

import importlib
from types import ModuleType

from rgbt.errors import MissingDependencyError, PlotDependencyError

__all__ = ["EXTRAS", "optional_import"]

# importable module -> (pip package, rgbt extra)
EXTRAS: dict[str, tuple[str, str]] = {
    "pupil_apriltags": ("pupil-apriltags", "apriltags"),
    "matplotlib": ("matplotlib", "plots"),
    "webdataset": ("webdataset", "webdataset"),
    "ray": ("ray[data]", "ray"),
    "fsspec": ("fsspec", "fsspec"),
}


def optional_import(module: str, purpose: str, *, hint: str = "") -> ModuleType:
    """Import an optional dependency or raise ``MissingDependencyError`` naming the extra to install.

    Args:
        module: the module to import, e.g. ``"matplotlib.figure"``; its top-level package must be in ``EXTRAS``.
        purpose: what needs it, in words ("the calibration report draws its plots").
        hint: an alternative that needs no install, appended to the message (", or use backend='opencv'").
    """
    top = module.split(".")[0]
    package, extra = EXTRAS[top]
    try:
        return importlib.import_module(module)
    except ImportError as e:
        cls = PlotDependencyError if top == "matplotlib" else MissingDependencyError
        raise cls(f"{purpose} with {package}, which is not installed; install it with: "
                  f"pip install 'rgbt[{extra}]' (or pip install {package}){hint}") from e
