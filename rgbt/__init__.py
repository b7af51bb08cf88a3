"""rgbt: calibrate an RGB + thermal camera rig from AprilTag boards and serve registered RGBT tensors.

Public names are imported lazily so ``import rgbt`` stays fast and optional parts stay optional.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "Board": "board",
    "BoardError": "board",
    "load_board": "board",
    "CalibrationError": "calibration",
    "CameraModel": "calibration",
    "Extrinsics": "calibration",
    "Homography": "calibration",
    "RigCalibration": "calibration",
    "load_calibration": "calibration",
    "save_calibration": "calibration",
    "homography_from_extrinsics": "calibration",
    "ImageReadError": "io",
    "read_image": "io",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'rgbt' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rgbt.{mod}"), name)


def __dir__() -> list[str]:
    return sorted(__all__)
