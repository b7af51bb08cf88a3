"""rgbt: calibrate an RGB + thermal camera rig from AprilTag boards and serve registered RGBT tensors.

Public names are imported lazily so ``import rgbt`` stays fast and optional parts stay optional.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "RgbtError": "errors",
    "DatasetError": "errors",
    "DetectionError": "errors",
    "MissingDependencyError": "errors",
    "RigError": "errors",
    "CalibrationQualityError": "errors",
    "check_calibration_quality": "intrinsics",
    "Verdict": "intrinsics",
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
    "read_thermal": "io",
    "read_radiometric_jpeg": "io",
    "palette_to_scalar": "io",
    "Detections": "detect",
    "detect_file": "detect",
    "detect_files": "detect",
    "preprocess_thermal": "detect",
    "normalize_to_uint8": "detect",
    "refine_corners": "detect",
    "detect_pattern": "detect",
    "pattern_symmetries": "board",
    "pair_images": "pairing",
    "PairingResult": "pairing",
    "ImagePair": "pairing",
    "PairingError": "pairing",
    "PairPoints": "rig",
    "pair_points": "rig",
    "homography_paper": "rig",
    "solve_extrinsics": "rig",
    "calibrate_rig": "rig",
    "registration_errors": "rig",
    "write_report": "report",
    "PrepOptions": "pipeline",
    "PrepResult": "pipeline",
    "prepare_calibration": "pipeline",
    "calibrate_camera": "intrinsics",
    "CameraCalibrationResult": "intrinsics",
    "IntrinsicsError": "intrinsics",
    "TooFewViewsError": "intrinsics",
    "load_camera": "intrinsics",
    "save_camera": "intrinsics",
    "RGBTWarp": "warp",
    "Plane": "planes",
    "registration_score": "score",
    "read_drone_metadata": "io",
    "DroneMetadata": "io",
    "read_depth": "io",
    "RGBTDataset": "dataset",
    "RGBTPair": "dataset",
    "RGBTAugment": "transforms",
    "Normalize": "transforms",
    "ChannelStats": "transforms",
    "compute_channel_stats": "transforms",
    "default_train_transforms": "transforms",
    "default_eval_transforms": "transforms",
    "export_dataset": "export",
    "read_export_manifest": "export",
    "verify_export": "export",
    "ExportError": "export",
    "iter_shards": "export",
    "load_shard": "export",
    "decode_sample": "export",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'rgbt' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rgbt.{mod}"), name)


def __dir__() -> list[str]:
    return sorted(__all__)
