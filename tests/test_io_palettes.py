"""False-colour palettes: known palettes recovered, unknown ones inferred, black-hot, overlays off palette.

Palette images are made here from a known scalar field."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import apply_palette, jpeg_bytes, rank_corr, thermal_field

from rgbt.errors import PaletteError
from rgbt.io import read_thermal
from rgbt.io.palettes import PALETTES, infer_palette, palette_lut, palette_to_scalar


@pytest.mark.parametrize("name", ["iron", "rainbow", "jet", "inferno"])
def test_known_palette_recovers_the_scalar(tmp_path, name):
    f = thermal_field()
    p = tmp_path / f"{name}.jpg"
    p.write_bytes(jpeg_bytes(apply_palette(PALETTES[name], f), quality=95))
    s, info = read_thermal(p)
    assert info["source"] == "palette" and info["palette"] == name
    assert s.dtype == np.float32 and s.shape == f.shape and info["value_range"] == [0.0, 1.0]
    assert np.corrcoef(s.ravel(), f.ravel())[0, 1] > 0.99
    assert np.median(np.abs(s - f)) < 0.02
    # luminance would not do: iron / rainbow are not monotonic in brightness
    lum = cv2.cvtColor(apply_palette(PALETTES[name], f), cv2.COLOR_RGB2GRAY)
    assert rank_corr(s, f) > rank_corr(lum, f) or name == "inferno"


def test_unknown_palette_is_inferred_from_the_image():
    # a palette no table knows: dark teal -> violet -> orange -> pale yellow
    t = np.linspace(0, 1, 256)[:, None]
    ctrl = np.array([[10, 60, 70], [120, 40, 160], [240, 130, 40], [250, 245, 170]], float)
    seg = np.minimum((t[:, 0] * 3).astype(int), 2)
    u = t[:, 0] * 3 - seg
    lut = ctrl[seg] * (1 - u[:, None]) + ctrl[seg + 1] * u[:, None]
    f = thermal_field()
    img = cv2.imdecode(np.frombuffer(jpeg_bytes(apply_palette(lut, f), 95), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    s, info = palette_to_scalar(np.ascontiguousarray(img), "auto")
    assert info["palette"] == "inferred" and info["residual_median"] < 5
    assert rank_corr(s, f) > 0.98
    curve = infer_palette(np.ascontiguousarray(img))
    assert curve.shape == (256, 3) and np.linalg.norm(curve[0] - ctrl[0]) < 40


def test_black_hot_needs_naming_and_custom_curves_work():
    f = thermal_field(40, 60)
    rgb = apply_palette(PALETTES["black_hot"], f)
    s, info = palette_to_scalar(rgb, "black-hot")
    assert info["palette"] == "black_hot" and np.abs(s - f).max() < 0.01
    s2, info2 = palette_to_scalar(rgb, PALETTES["black_hot"])
    assert info2["palette"] == "custom" and np.allclose(s, s2)
    assert palette_lut("ironbow") is PALETTES["iron"]
    with pytest.raises(ValueError, match="unknown palette"):
        palette_lut("sepia")


def test_overlay_pixels_are_counted_off_palette():
    f = thermal_field()
    rgb = apply_palette(PALETTES["iron"], f)
    rgb[5:15, 5:60] = (0, 255, 0)  # a green text box, far from the iron curve
    s, info = palette_to_scalar(rgb, "iron")
    assert info["off_palette_fraction"] == pytest.approx(10 * 55 / f.size, rel=0.05)
    keep = np.ones(f.shape, bool)
    keep[5:15, 5:60] = False
    assert np.abs(s - f)[keep].max() < 0.01


def test_too_few_colours_is_a_named_error():
    with pytest.raises(PaletteError, match="fewer than two distinct colours"):
        infer_palette(np.full((8, 8, 3), 100, np.uint8))
