"""Thermal inputs: 8/16-bit grey, float, DJI and FLIR radiometric JPEGs, false-colour palettes.

Every fixture is built here (tiny fake R-JPEGs with APP3 / FLIR APP1 segments, palette images made
from a known scalar field); nothing depends on the real photographs.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from rgbt.io import (
    PALETTES,
    ImageReadError,
    infer_palette,
    palette_lut,
    palette_to_scalar,
    read_image,
    read_radiometric_jpeg,
    read_thermal,
)


# ----------------------------------------------------------------------------------------- helpers
def _field(h: int = 96, w: int = 128) -> np.ndarray:
    """A smooth scalar field in [0, 1] with a gradient, a hot blob and a cold blob."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = 0.5 * x / (w - 1) + 0.2 * y / (h - 1)
    f += 0.35 * np.exp(-((x - 0.7 * w) ** 2 + (y - 0.4 * h) ** 2) / (2 * (0.12 * w) ** 2))
    f -= 0.15 * np.exp(-((x - 0.25 * w) ** 2 + (y - 0.7 * h) ** 2) / (2 * (0.1 * w) ** 2))
    return (f - f.min()) / (f.max() - f.min())


def _apply(lut: np.ndarray, f: np.ndarray) -> np.ndarray:
    idx = np.clip(np.round(f * (len(lut) - 1)), 0, len(lut) - 1).astype(int)
    return np.clip(np.round(lut[idx]), 0, 255).astype(np.uint8)


def _jpeg(rgb: np.ndarray, quality: int = 92) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def _with_segments(jpeg: bytes, marker: int, payloads: list[bytes]) -> bytes:
    """Insert marker segments right after SOI (as cameras write their metadata)."""
    segs = b"".join(b"\xff" + bytes([marker]) + struct.pack(">H", len(p) + 2) + p for p in payloads)
    return jpeg[:2] + segs + jpeg[2:]


def _rank_corr(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a.ravel())).astype(float)
    rb = np.argsort(np.argsort(b.ravel())).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def _fake_dji(tmp_path, raw: np.ndarray, chunk: int = 4000) -> tuple:
    h, w = raw.shape
    vis = _apply(PALETTES["iron"], (raw - raw.min()) / np.ptp(raw))
    payload = raw.astype("<u2").tobytes()
    parts = [payload[i : i + chunk] for i in range(0, len(payload), chunk)]
    p = tmp_path / "DJI_0001_T.JPG"
    p.write_bytes(_with_segments(_jpeg(vis), 0xE3, parts))
    return p, vis


# ------------------------------------------------------------------------------------- read_image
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


# ------------------------------------------------------------------------------------ grey inputs
@pytest.mark.parametrize("suffix", [".pgm", ".png", ".tif"])
def test_16bit_grey_is_raw_counts(tmp_path, suffix):
    raw = (15000 + 3000 * _field(40, 50)).astype(np.uint16)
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
    temp = (20 + 15 * _field(30, 40)).astype(np.float32)
    cv2.imwrite(str(tmp_path / "c.tif"), temp)
    arr, info = read_thermal(tmp_path / "c.tif", "raw")
    assert arr.dtype == np.float32 and np.allclose(arr, temp)
    assert info["units"] == "float values"
    g8 = (255 * _field(30, 40)).astype(np.uint8)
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


# ------------------------------------------------------------------------------------ DJI R-JPEG
def test_dji_rjpeg_raw_from_app3_segments(tmp_path):
    rng = np.random.default_rng(0)
    raw = (17000 + 1000 * _field(48, 64) + rng.integers(0, 5, (48, 64))).astype(np.uint16)
    p, vis = _fake_dji(tmp_path, raw)
    arr, info = read_thermal(p)  # auto: the raw counts win over the palette picture
    assert arr.dtype == np.uint16 and arr.shape == (48, 64) and np.array_equal(arr, raw)
    assert info["source"] == "dji_rjpeg" and info["segments"] == 2 and info["visible_size"] == [64, 48]
    assert info["units"] == "raw counts" and info["value_range"] == [int(raw.min()), int(raw.max())]
    assert np.array_equal(read_thermal(p, "raw")[0], raw)
    got = read_radiometric_jpeg(p)
    assert got is not None and np.array_equal(got[0], raw)
    # the visible picture is still there, and its palette scalar follows the raw counts
    grey, ginfo = read_thermal(p, "grey")
    assert grey.dtype == np.uint8 and ginfo["source"] == "luminance"
    pal, pinfo = read_thermal(p, "palette")
    assert pinfo["source"] == "palette" and _rank_corr(pal, raw) > 0.98
    # the image decoders ignore the APP3 segments
    assert read_image(p).shape == (48, 64, 3)


def test_dji_app3_of_unknown_size_is_named(tmp_path):
    jpeg = _with_segments(_jpeg(np.zeros((48, 64, 3), np.uint8)), 0xE3, [b"\x01\x02" * 1001])
    p = tmp_path / "odd.jpg"
    p.write_bytes(jpeg)
    with pytest.raises(ImageReadError, match="odd.jpg.*APP3"):
        read_thermal(p)


def test_plain_jpeg_has_no_raw(tmp_path):
    p = tmp_path / "plain.jpg"
    p.write_bytes(_jpeg(_apply(PALETTES["iron"], _field(48, 64))))
    assert read_radiometric_jpeg(p) is None
    with pytest.raises(ImageReadError, match="no raw counts"):
        read_thermal(p, "raw")


# ------------------------------------------------------------------------------------ FLIR R-JPEG
def _fff(raw: np.ndarray, as_png: bool) -> bytes:
    h, w = raw.shape
    if as_png:
        ok, png = cv2.imencode(".png", raw.byteswap())  # FLIR stores little-endian words in the PNG
        assert ok
        body = png.tobytes()
    else:
        body = raw.astype("<u2").tobytes()
    rec = struct.pack("<HHH", 2, w, h) + b"\x00" * 26 + body  # RawData in little-endian byte order
    header = b"FFF\x00" + b"rgbt-test".ljust(16, b"\x00") + struct.pack(">III", 100, 64, 1) + b"\x00" * 32
    entry = struct.pack(">HHIIII", 1, 2 if not as_png else 3, 100, 1, 96, len(rec)) + b"\x00" * 12
    return header + entry + rec


def _fake_flir(tmp_path, raw: np.ndarray, as_png: bool, chunk: int = 3000):
    fff = _fff(raw, as_png)
    parts = [fff[i : i + chunk] for i in range(0, len(fff), chunk)]
    payloads = [b"FLIR\x00\x01" + bytes([k, len(parts) - 1]) + part for k, part in enumerate(parts)]
    vis = _apply(PALETTES["rainbow"], (raw - raw.min()) / np.ptp(raw))
    p = tmp_path / f"flir_{int(as_png)}.jpg"
    p.write_bytes(_with_segments(_jpeg(cv2.resize(vis, (4 * raw.shape[1], 4 * raw.shape[0]))), 0xE1, payloads))
    return p


@pytest.mark.parametrize("as_png", [True, False])
def test_flir_rjpeg_raw(tmp_path, as_png):
    raw = (7000 + 4000 * _field(30, 40)).astype(np.uint16)
    arr, info = read_thermal(_fake_flir(tmp_path, raw, as_png))
    assert np.array_equal(arr, raw) and info["source"] == "flir_rjpeg"
    assert info["raw_format"] == ("png" if as_png else "raw") and info["visible_size"] == [160, 120]


# ----------------------------------------------------------------------------------------- palettes
@pytest.mark.parametrize("name", ["iron", "rainbow", "jet", "inferno"])
def test_known_palette_recovers_the_scalar(tmp_path, name):
    f = _field()
    p = tmp_path / f"{name}.jpg"
    p.write_bytes(_jpeg(_apply(PALETTES[name], f), quality=95))
    s, info = read_thermal(p)
    assert info["source"] == "palette" and info["palette"] == name
    assert s.dtype == np.float32 and s.shape == f.shape and info["value_range"] == [0.0, 1.0]
    assert np.corrcoef(s.ravel(), f.ravel())[0, 1] > 0.99
    assert np.median(np.abs(s - f)) < 0.02
    # luminance would not do: iron / rainbow are not monotonic in brightness
    lum = cv2.cvtColor(_apply(PALETTES[name], f), cv2.COLOR_RGB2GRAY)
    assert _rank_corr(s, f) > _rank_corr(lum, f) or name == "inferno"


def test_unknown_palette_is_inferred_from_the_image():
    # a palette no table knows: dark teal -> violet -> orange -> pale yellow
    t = np.linspace(0, 1, 256)[:, None]
    ctrl = np.array([[10, 60, 70], [120, 40, 160], [240, 130, 40], [250, 245, 170]], float)
    seg = np.minimum((t[:, 0] * 3).astype(int), 2)
    u = t[:, 0] * 3 - seg
    lut = ctrl[seg] * (1 - u[:, None]) + ctrl[seg + 1] * u[:, None]
    f = _field()
    img = cv2.imdecode(np.frombuffer(_jpeg(_apply(lut, f), 95), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    s, info = palette_to_scalar(np.ascontiguousarray(img), "auto")
    assert info["palette"] == "inferred" and info["residual_median"] < 5
    assert _rank_corr(s, f) > 0.98
    curve = infer_palette(np.ascontiguousarray(img))
    assert curve.shape == (256, 3) and np.linalg.norm(curve[0] - ctrl[0]) < 40


def test_black_hot_needs_naming_and_custom_curves_work():
    f = _field(40, 60)
    rgb = _apply(PALETTES["black_hot"], f)
    s, info = palette_to_scalar(rgb, "black-hot")
    assert info["palette"] == "black_hot" and np.abs(s - f).max() < 0.01
    s2, info2 = palette_to_scalar(rgb, PALETTES["black_hot"])
    assert info2["palette"] == "custom" and np.allclose(s, s2)
    assert palette_lut("ironbow") is PALETTES["iron"]
    with pytest.raises(ValueError, match="unknown palette"):
        palette_lut("sepia")


def test_overlay_pixels_are_counted_off_palette():
    f = _field()
    rgb = _apply(PALETTES["iron"], f)
    rgb[5:15, 5:60] = (0, 255, 0)  # a green text box, far from the iron curve
    s, info = palette_to_scalar(rgb, "iron")
    assert info["off_palette_fraction"] == pytest.approx(10 * 55 / f.size, rel=0.05)
    keep = np.ones(f.shape, bool)
    keep[5:15, 5:60] = False
    assert np.abs(s - f)[keep].max() < 0.01


def test_natural_colour_image_falls_back_to_luminance(tmp_path):
    rng = np.random.default_rng(1)
    rgb = cv2.resize(rng.integers(0, 256, (12, 16, 3)).astype(np.uint8), (128, 96), interpolation=cv2.INTER_NEAREST)
    p = tmp_path / "photo.png"
    cv2.imwrite(str(p), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    arr, info = read_thermal(p)
    assert info["source"] == "luminance" and "palette" in info["warning"] and arr.dtype == np.uint8
