"""read_thermal on grey inputs (8/16-bit, PGM maxval, float TIFF, grey saved as RGB), modes, fallbacks.

Every fixture is built here; nothing depends on the real photographs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import thermal_field

from rgbt.errors import PaletteError
from rgbt.io import ImageReadError
from rgbt.io.thermal import read_thermal


@pytest.mark.parametrize("suffix", [".pgm", ".png", ".tif"])
def test_16bit_grey_is_raw_counts(tmp_path, suffix):
    raw = (15000 + 3000 * thermal_field(40, 50)).astype(np.uint16)
    p = tmp_path / f"t{suffix}"
    cv2.imwrite(str(p), raw)
    for mode in ("auto", "raw", "grey"):
        arr, info = read_thermal(p, mode)
        assert arr.dtype == np.uint16 and np.array_equal(arr, raw)
        assert info["units"] == "raw counts" and info["shape"] == [40, 50]
        assert (info["min"], info["max"]) == (int(raw.min()), int(raw.max()))
    pal, info = read_thermal(p, "palette")
    assert pal.dtype == np.float32 and info["palette"] == "white_hot"


def test_pgm_maxval_gives_the_value_range(tmp_path):
    raw = (np.arange(20 * 30).reshape(20, 30) % 16384).astype(">u2")
    p = tmp_path / "t14.pgm"
    p.write_bytes(b"P5\n# 14-bit camera\n30 20\n16383\n" + raw.tobytes())
    arr, info = read_thermal(p)
    assert arr.dtype == np.uint16 and np.array_equal(arr, raw.astype(np.uint16))
    assert info["maxval"] == 16383 and info["value_range"] == [0, 16383]


def test_float_tiff_and_8bit_grey(tmp_path):
    temp = (20 + 15 * thermal_field(30, 40)).astype(np.float32)
    cv2.imwrite(str(tmp_path / "c.tif"), temp)
    arr, info = read_thermal(tmp_path / "c.tif", "raw")
    assert arr.dtype == np.float32 and np.allclose(arr, temp)
    assert info["units"] == "float values"
    g8 = (255 * thermal_field(30, 40)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), g8)
    arr, info = read_thermal(tmp_path / "g.png")
    assert arr.dtype == np.uint8 and np.array_equal(arr, g8) and info["value_range"] == [0, 255]
    with pytest.raises(ImageReadError, match="no raw counts"):
        read_thermal(tmp_path / "g.png", "raw")
    # grey saved as RGB (common for exported thermal frames) reads as grey
    cv2.imwrite(str(tmp_path / "g3.png"), np.repeat(g8[..., None], 3, axis=2))
    arr, info = read_thermal(tmp_path / "g3.png")
    assert arr.ndim == 2 and np.array_equal(arr, g8) and info["stored_as"] == "rgb"


def test_bad_mode_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        read_thermal(tmp_path / "x.png", "kelvin")
    with pytest.raises(ImageReadError, match="x.png"):
        read_thermal(tmp_path / "x.png")


def test_natural_colour_image_falls_back_to_luminance(tmp_path):
    rng = np.random.default_rng(1)
    rgb = cv2.resize(rng.integers(0, 256, (12, 16, 3)).astype(np.uint8), (128, 96), interpolation=cv2.INTER_NEAREST)
    p = tmp_path / "photo.png"
    cv2.imwrite(str(p), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    arr, info = read_thermal(p)
    assert info["source"] == "luminance" and "palette" in info["warning"] and arr.dtype == np.uint8


def test_colour_image_without_a_palette_is_named(tmp_path):
    p = tmp_path / "flat.png"
    cv2.imwrite(str(p), np.full((20, 30, 3), (40, 90, 200), np.uint8))
    with pytest.raises(PaletteError, match="flat.png: the image has fewer than two distinct colours"):
        read_thermal(p, "palette", palette="inferred")
