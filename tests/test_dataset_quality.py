"""RGBTDataset refuses a calibration marked failed (written with --force) unless told to accept it."""

from __future__ import annotations

import copy

import pytest

from rgbt.calibration import load_calibration, save_calibration
from rgbt.dataset import RGBTDataset
from rgbt.errors import CalibrationQualityError


def _marked(flight_truth, tmp_path, status: str):
    calib = copy.deepcopy(flight_truth["rig"])  # the session's truth stays unmarked
    calib.extra["quality"] = {"status": status, "reasons": ["the board file says 5x7 tags but the detections fit "
                                                          "a 6x8 grid"], "forced": status == "failed"}
    return save_calibration(calib, tmp_path / f"{status}.json")


def test_failed_calibration_is_refused_naming_file_and_cause(flight_dir, flight_truth, tmp_path):
    path = _marked(flight_truth, tmp_path, "failed")
    assert load_calibration(path).extra["quality"]["status"] == "failed"
    with pytest.raises(CalibrationQualityError, match=r"failed.json.*failed its quality check.*6x8 grid") as e:
        RGBTDataset.from_folders(flight_dir / "facade/rgb", flight_dir / "facade/thermal", calibration=path)
    assert "accept_failed_calibration=True" in str(e.value)
    ds = RGBTDataset.from_folders(flight_dir / "facade/rgb", flight_dir / "facade/thermal", calibration=path,
                                  accept_failed_calibration=True)
    assert ds.calibration_quality == "failed" and len(ds) == 4


@pytest.mark.parametrize(("status", "expected"), [("good", "good"), ("poor", "poor"), (None, "unknown")])
def test_other_verdicts_load(flight_dir, flight_truth, tmp_path, status, expected):
    path = _marked(flight_truth, tmp_path, status) if status else save_calibration(flight_truth["rig"],
                                                                                    tmp_path / "plain.json")
    ds = RGBTDataset.from_folders(flight_dir / "facade/rgb", flight_dir / "facade/thermal", calibration=path)
    assert ds.calibration_quality == expected
