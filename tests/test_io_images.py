"""read_image: bit depth kept, RGB channel order, missing and corrupt files named."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rgbt.io import ImageReadError, read_image


def test_read_image_keeps_depth_and_names_missing_file(tmp_path):
    g16 = (np.arange(12 * 10, dtype=np.uint16).reshape(10, 12) * 500).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "a.png"), g16)
    out = read_image(tmp_path / "a.png")
    assert out.dtype == np.uint16 and np.array_equal(out, g16)
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "c.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert read_image(tmp_path / "c.png")[0, 0].tolist() == [200, 0, 0]
    with pytest.raises(ImageReadError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(ImageReadError, match="cannot decode"):
        read_image(tmp_path / "bad.png")
