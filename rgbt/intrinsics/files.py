"""One-camera JSON files: the calibration schema's camera part, as ``rgbt calibrate-camera`` writes it."""

from __future__ import annotations

import json
from pathlib import Path

from rgbt.calibration import CalibrationError, CameraModel
from rgbt.utils import atomic_write_text, read_json_file

__all__ = ["load_camera", "save_camera"]


def save_camera(model: CameraModel, path: str | Path) -> Path:
    """Write one camera (``CameraModel.to_dict()``, the calibration schema's camera part) as JSON, atomically."""
    return atomic_write_text(path, json.dumps(model.to_dict(), indent=2) + "\n")


def load_camera(path: str | Path, camera: str | None = None) -> CameraModel:
    """Read a one-camera JSON file (as written by ``save_camera`` / ``rgbt calibrate-camera``).

    A full calibration file (with ``rgb`` and ``thermal``) also works when ``camera`` names which one.

    Raises:
        CalibrationError: naming the file, for a missing/unreadable file, bad JSON or bad content.
    """
    p = Path(path)
    d = read_json_file(p, "camera", error=CalibrationError)
    if isinstance(d, dict) and "camera_matrix" not in d and ("rgb" in d or "thermal" in d):
        if camera is None:
            raise CalibrationError(f"{p}: a rig calibration file holds several cameras; say which "
                                   "(camera='rgb' or 'thermal')")
        if camera not in d:
            raise CalibrationError(f"{p}: no {camera!r} camera in this file")
        d = d[camera]
    try:
        return CameraModel.from_dict(d, name=str(p))
    except CalibrationError:
        raise
    except (TypeError, ValueError, KeyError) as e:  # pragma: no cover - from_dict wraps these
        raise CalibrationError(f"{p}: {e}") from None
