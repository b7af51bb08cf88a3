"""rgbt.io.depth: depth images as float32 metres (RealSense / ZED conventions)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from rgbt.depth import depth_tensor
from rgbt.errors import ImageReadError
from rgbt.io.depth import depth_to_metres, read_depth


def test_conventions_millimetres_metres_and_no_depth():
    mm = np.array([[0, 1000], [2500, 65535]], np.uint16)
    assert np.allclose(depth_to_metres(mm), [[0, 1.0], [2.5, 65.535]])
    assert np.allclose(depth_to_metres(mm, depth_scale=0.0001), [[0, 0.1], [0.25, 6.5535]])
    f = np.array([[np.nan, np.inf], [-np.inf, 3.25]], np.float32)  # ZED's occluded / too far / too close
    assert np.array_equal(depth_to_metres(f), np.array([[0, 0], [0, 3.25]], np.float32))
    assert np.array_equal(depth_to_metres(np.array([[-1.0, 2.0]])), np.array([[0, 2.0]], np.float32))
    t = depth_tensor(torch.tensor([[0, 1500]], dtype=torch.int32))
    assert t.dtype == torch.float64 and torch.allclose(t, torch.tensor([[0.0, 1.5]], dtype=torch.float64))


def test_read_depth_files(tmp_path):
    mm = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 500)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    assert np.allclose(read_depth(tmp_path / "d.png"), mm / 1000.0)
    np.save(tmp_path / "d.npy", (mm / 1000.0).astype(np.float32))
    assert np.allclose(read_depth(tmp_path / "d.npy"), mm / 1000.0)
    assert np.allclose(depth_tensor(tmp_path / "d.png").numpy(), mm / 1000.0)
    cv2.imwrite(str(tmp_path / "grey.png"), np.zeros((3, 4), np.uint8))
    with pytest.raises(ImageReadError, match="8-bit"):
        read_depth(tmp_path / "grey.png")
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((3, 4, 3), np.uint16))
    with pytest.raises(ImageReadError, match="one channel"):
        read_depth(tmp_path / "rgb.png")
    with pytest.raises(ImageReadError, match="no such"):
        read_depth(tmp_path / "missing.npy")
