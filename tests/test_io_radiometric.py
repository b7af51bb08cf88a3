"""Radiometric JPEGs: DJI (APP3) and FLIR (APP1 FFF) raw counts from tiny fake R-JPEGs built here."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
from helpers import apply_palette, jpeg_bytes, rank_corr, thermal_field

from rgbt.io import ImageReadError, read_image, read_thermal
from rgbt.io.palettes import PALETTES
from rgbt.io.radiometric import read_radiometric_jpeg


def _with_segments(jpeg: bytes, marker: int, payloads: list[bytes]) -> bytes:
    """Insert marker segments right after SOI (as cameras write their metadata)."""
    segs = b"".join(b"\xff" + bytes([marker]) + struct.pack(">H", len(p) + 2) + p for p in payloads)
    return jpeg[:2] + segs + jpeg[2:]


def _fake_dji(tmp_path, raw: np.ndarray, chunk: int = 4000) -> tuple:
    h, w = raw.shape
    vis = apply_palette(PALETTES["iron"], (raw - raw.min()) / np.ptp(raw))
    payload = raw.astype("<u2").tobytes()
    parts = [payload[i : i + chunk] for i in range(0, len(payload), chunk)]
    p = tmp_path / "DJI_0001_T.JPG"
    p.write_bytes(_with_segments(jpeg_bytes(vis), 0xE3, parts))
    return p, vis


def test_dji_rjpeg_raw_from_app3_segments(tmp_path):
    rng = np.random.default_rng(0)
    raw = (17000 + 1000 * thermal_field(48, 64) + rng.integers(0, 5, (48, 64))).astype(np.uint16)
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
    assert pinfo["source"] == "palette" and rank_corr(pal, raw) > 0.98
    # the image decoders ignore the APP3 segments
    assert read_image(p).shape == (48, 64, 3)


def test_dji_app3_of_unknown_size_is_named(tmp_path):
    jpeg = _with_segments(jpeg_bytes(np.zeros((48, 64, 3), np.uint8)), 0xE3, [b"\x01\x02" * 1001])
    p = tmp_path / "odd.jpg"
    p.write_bytes(jpeg)
    with pytest.raises(ImageReadError, match="odd.jpg.*APP3"):
        read_thermal(p)


def test_plain_jpeg_has_no_raw(tmp_path):
    p = tmp_path / "plain.jpg"
    p.write_bytes(jpeg_bytes(apply_palette(PALETTES["iron"], thermal_field(48, 64))))
    assert read_radiometric_jpeg(p) is None
    with pytest.raises(ImageReadError, match="no raw counts"):
        read_thermal(p, "raw")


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
    vis = apply_palette(PALETTES["rainbow"], (raw - raw.min()) / np.ptp(raw))
    p = tmp_path / f"flir_{int(as_png)}.jpg"
    p.write_bytes(_with_segments(jpeg_bytes(cv2.resize(vis, (4 * raw.shape[1], 4 * raw.shape[0]))), 0xE1, payloads))
    return p


@pytest.mark.parametrize("as_png", [True, False])
def test_flir_rjpeg_raw(tmp_path, as_png):
    raw = (7000 + 4000 * thermal_field(30, 40)).astype(np.uint16)
    arr, info = read_thermal(_fake_flir(tmp_path, raw, as_png))
    assert np.array_equal(arr, raw) and info["source"] == "flir_rjpeg"
    assert info["raw_format"] == ("png" if as_png else "raw") and info["visible_size"] == [160, 120]
