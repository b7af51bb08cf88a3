"""rgbt.utils: listing image files, atomic writes, JSON reads, uint8 stretch, bilinear sampling, optional imports."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import rgbt.utils.files as files_mod
from rgbt.errors import CalibrationError, DatasetError, MissingDependencyError, PairingError, PlotDependencyError
from rgbt.utils import (
    IMAGE_SUFFIXES,
    atomic_write_bytes,
    atomic_write_text,
    bilinear,
    fsync_dir,
    jsonable,
    list_images,
    optional_import,
    read_json_file,
    to_gray,
    to_uint8,
)


# ------------------------------------------------------------------------------------------------ list_images
def test_list_images_one_rule(tmp_path):
    for name in ("a.png", "B.JPG", "c.Tiff", "d.webp", ".hidden.png", "._a.jpg", "notes.txt", "e.png.bak"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "folder.png").mkdir()  # a folder with an image ending is not an image
    got = [p.name for p in list_images(tmp_path)]
    assert got == ["B.JPG", "a.png", "c.Tiff", "d.webp"]  # sorted, suffix case ignored, dotfiles skipped
    assert [p.name for p in list_images(tmp_path, (".png",))] == ["a.png"]
    assert all(s == s.lower() and s.startswith(".") for s in IMAGE_SUFFIXES)


def test_list_images_of_a_missing_folder(tmp_path):
    assert list_images(tmp_path / "nope") == []
    with pytest.raises(PairingError, match="nope: no such folder"):
        list_images(tmp_path / "nope", missing=lambda p: PairingError(f"{p}: no such folder"))
    (tmp_path / "file.png").write_bytes(b"x")
    assert list_images(tmp_path / "file.png") == []  # a file is not a folder


# ------------------------------------------------------------------------------------------------ atomic writes
@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_atomic_write_keeps_umask_permissions(tmp_path, mask):
    old = os.umask(mask)
    try:
        p = atomic_write_bytes(tmp_path / "sub" / "a.bin", b"abc")
        q = atomic_write_text(tmp_path / "b.txt", "héllo\n")
    finally:
        os.umask(old)
    assert p == tmp_path / "sub" / "a.bin" and p.read_bytes() == b"abc"  # the folder is created
    assert q.read_text() == "héllo\n"
    for f in (p, q):
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0600


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    p = tmp_path / "c.json"
    p.write_text("old")

    def boom(*a, **k):
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(files_mod.os, "fsync", boom)  # fails after the temporary file was written
        with pytest.raises(OSError, match="disk full"):
            atomic_write_bytes(p, b"new", fsync=True)
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == ["c.json"]
    with monkeypatch.context() as m:
        m.setattr(files_mod.os, "replace", boom)
        with pytest.raises(OSError, match="disk full"):
            atomic_write_bytes(p, b"new", tmp=tmp_path / ".c.json.tmp")
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == ["c.json"]
    atomic_write_bytes(p, b"new", tmp=tmp_path / ".c.json.tmp")
    assert p.read_bytes() == b"new" and [q.name for q in tmp_path.iterdir()] == ["c.json"]
    fsync_dir(tmp_path / "no-such-folder")  # a no-op, no error


# ------------------------------------------------------------------------------------------------ JSON
def test_read_json_file_names_the_file(tmp_path):
    with pytest.raises(CalibrationError, match=r"none\.json: cannot read calibration file"):
        read_json_file(tmp_path / "none.json", "calibration")
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(CalibrationError, match=r"x\.json: not valid JSON"):
        read_json_file(p, "calibration")
    with pytest.raises(DatasetError, match=r"x\.json: not valid JSON"):
        read_json_file(p, "manifest", error=DatasetError)
    p.write_text('{"a": [1, 2.5, null]}')
    assert read_json_file(p, "calibration") == {"a": [1, 2.5, None]}


def test_jsonable():
    x = {1: np.arange(3), "f": np.float32(1.5), "inf": float("inf"), "p": Path("/a/b"), "t": (1, None)}
    assert jsonable(x) == {"1": [0, 1, 2], "f": 1.5, "inf": None, "p": "/a/b", "t": [1, None]}


# ------------------------------------------------------------------------------------------------ arrays
def test_to_uint8_stretch():
    ramp = np.arange(101, dtype=np.float64).reshape(1, -1)
    out = to_uint8(ramp, 0, 100)
    assert out.dtype == np.uint8 and out[0, 0] == 0 and out[0, -1] == 255
    assert np.all(np.diff(out[0].astype(int)) >= 0)
    assert out[0, 20] == 51  # 20 * 2.55 = 51.0, rounded
    np.testing.assert_array_equal(to_uint8(ramp, 0, 100, invert=True), 255 - out)
    # percentiles clip, NaN goes to the low end, a flat image is all 0 (255 inverted)
    img = np.linspace(0, 1, 1000, dtype=np.float32).reshape(20, 50)
    img[0, 0] = np.nan
    out = to_uint8(img, 10, 90)
    assert out[0, 0] == 0 and out[-1, -1] == 255 and (out == 0).sum() >= 100
    assert not to_uint8(np.full((4, 4), 7.0)).any() and (to_uint8(np.full((4, 4), 7.0), invert=True) == 255).all()
    # a mask restricts the percentiles; colour images are stretched value by value
    spiky = np.zeros((10, 10))
    spiky[:5] = np.linspace(0, 1, 50).reshape(5, 10)
    spiky[5:] = 1000.0
    mask = np.zeros((10, 10), bool)
    mask[:5] = True
    out = to_uint8(spiky, 0, 100, mask=mask)
    assert out[4, 9] == 255 and out[0, 0] == 0 and (out[5:] == 255).all()
    rgb = np.dstack([ramp, ramp, ramp])
    assert to_uint8(rgb, 0, 100).shape == (1, 101, 3)


def test_to_gray():
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[..., 1] = 200
    np.testing.assert_array_equal(to_gray(rgb), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    g = np.ones((2, 3), np.uint16)
    assert to_gray(g) is g
    with pytest.raises(ValueError, match="shape"):
        to_gray(np.zeros((2, 3, 2)))


def test_bilinear_matches_cv2_remap_on_a_smooth_image():
    h, w = 60, 80
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = (np.sin(xx / 7.0) + np.cos(yy / 5.0) + 0.01 * xx).astype(np.float32)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, w - 1, (50, 40))
    y = rng.uniform(0, h - 1, (50, 40))
    got = bilinear(img, x, y)
    ref = cv2.remap(img, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR)
    assert got.shape == x.shape and got.dtype == np.float64
    assert np.abs(got - ref).max() < 1e-2
    # pixel centres give the pixels exactly, positions outside are clamped to the border
    np.testing.assert_array_equal(bilinear(img, xx[:-1, :-1], yy[:-1, :-1]), img[:-1, :-1].astype(np.float64))
    assert bilinear(img, np.array([-5.0]), np.array([-3.0]))[0] == img[0, 0]
    assert bilinear(np.arange(4, dtype=np.uint8).reshape(2, 2), np.array([0.5]), np.array([0.5]))[0] == 1.5


# ------------------------------------------------------------------------------------------------ optional imports
def test_optional_import_names_the_extra(monkeypatch):
    assert optional_import("matplotlib.figure", "plots").Figure is not None
    monkeypatch.setitem(sys.modules, "webdataset", None)
    with pytest.raises(MissingDependencyError) as e:
        optional_import("webdataset", "streaming shards", hint=", or read them with tarfile")
    msg = str(e.value)
    assert "streaming shards with webdataset" in msg and "pip install 'rgbt[webdataset]'" in msg
    assert msg.endswith(", or read them with tarfile") and not isinstance(e.value, PlotDependencyError)
    assert isinstance(e.value, ImportError)
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(PlotDependencyError, match=r"pip install 'rgbt\[plots\]' \(or pip install matplotlib\)"):
        optional_import("matplotlib.figure", "the calibration report draws its plots")
