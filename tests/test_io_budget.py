"""The pixel budget of rgbt.io: decompression bombs refused from their headers (naming the file, the size and
the limit) with bounded memory, the limit's settings, real files of every format untouched."""

from __future__ import annotations

import io
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import flat_png, jpeg_bytes, jpeg_with_size, png_bomb
from PIL import Image

import rgbt.io.images as images_mod
from rgbt.errors import ImageBudgetError, ImageReadError, UserError
from rgbt.io import (
    DEFAULT_MAX_PIXELS,
    MAX_PIXELS_ENV,
    check_pixel_budget,
    decode_image,
    image_size,
    max_image_pixels,
    open_pillow,
    read_image,
    read_thermal,
    set_max_image_pixels,
)
from rgbt.io.headers import read_header

REPO = Path(__file__).resolve().parents[1]
LIMIT = str(DEFAULT_MAX_PIXELS)  # 250000000, as the messages print it


@pytest.fixture(autouse=True)
def _no_limit_settings(monkeypatch):
    monkeypatch.delenv(MAX_PIXELS_ENV, raising=False)
    previous = set_max_image_pixels(None)
    yield
    set_max_image_pixels(previous)


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> dict[str, tuple[Path, tuple[int, int]]]:
    """The issue's bombs: name -> (file, claimed (w, h))."""
    d = tmp_path_factory.mktemp("bombs")
    rng = np.random.default_rng(0)
    small_jpeg = jpeg_bytes(rng.integers(0, 255, (16, 24, 3), np.uint8), 90)
    files = {
        "png_60000x60000.png": (png_bomb(60000, 60000), (60000, 60000)),
        "jpeg_30000x22500.jpg": (jpeg_with_size(small_jpeg, 30000, 22500), (30000, 22500)),
        "flat_30000x30000.png": (flat_png(30000, 30000), (30000, 30000)),
        "flat_30000x24000.png": (flat_png(30000, 24000), (30000, 24000)),
    }
    out = {}
    for name, (data, size) in files.items():
        (d / name).write_bytes(data)
        out[name] = (d / name, size)
    return out


BOMBS = ["png_60000x60000.png", "jpeg_30000x22500.jpg", "flat_30000x30000.png", "flat_30000x24000.png"]
READERS = {
    "read_image": lambda p: read_image(p),
    "read_image_rgb": lambda p: read_image(p, color=True),
    "read_thermal": lambda p: read_thermal(p),
    "read_thermal_palette": lambda p: read_thermal(p, "palette"),
    "decode_image": lambda p: decode_image(p.read_bytes(), p),
    "check_pixel_budget": lambda p: check_pixel_budget(p),
}


# ---------------------------------------------------------------------------------------------- the bombs
def test_bomb_sizes_of_the_issue(bombs):
    assert (bombs["png_60000x60000.png"][0].stat().st_size == 312
            and bombs["jpeg_30000x22500.jpg"][0].stat().st_size < 1200)
    assert 0.85e6 < bombs["flat_30000x30000.png"][0].stat().st_size < 0.9e6
    for path, size in bombs.values():
        assert image_size(path) == size  # header only: nothing decoded, no budget applied


@pytest.mark.parametrize("reader", sorted(READERS))
@pytest.mark.parametrize("bomb", BOMBS)
def test_bombs_are_refused_naming_file_size_and_limit(bombs, bomb, reader):
    path, (w, h) = bombs[bomb]
    with pytest.raises(ImageBudgetError) as e:
        READERS[reader](path)
    msg = str(e.value)
    assert isinstance(e.value, ImageReadError) and bomb in msg
    assert f"{w}x{h}" in msg and LIMIT in msg and "refused before decoding" in msg


_PROBE = r"""
import json, resource, sys
from pathlib import Path
def peak_mb():
    # VmHWM: this process image's peak RSS. ru_maxrss is not: Linux carries it over fork + exec, so a child
    # of a big pytest process starts at the parent's RSS.
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
from rgbt.io import ImageBudgetError, check_pixel_budget, decode_image, read_image, read_thermal
def vm_size():
    for line in open("/proc/self/status"):
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
limit = vm_size() + (2 << 30)  # 2 GB beyond what the loaded libraries hold: a regression dies here, not swapping
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
p = Path(sys.argv[1])
calls = [("read_image", lambda: read_image(p)), ("read_image_rgb", lambda: read_image(p, color=True)),
         ("read_thermal", lambda: read_thermal(p)), ("read_thermal_grey", lambda: read_thermal(p, "grey")),
         ("decode_image", lambda: decode_image(p.read_bytes(), p)),
         ("check_pixel_budget", lambda: check_pixel_budget(p))]
out = []
for name, call in calls:
    try:
        call()
        msg = None
    except ImageBudgetError as e:
        msg = str(e)
    out.append({"reader": name, "message": msg, "maxrss_mb": peak_mb()})
print(json.dumps(out))
"""


def probe_peak_rss(path: Path) -> list[dict]:
    """Read a file through every reader in a fresh Python (2 GB address-space limit); peak RSS after each."""
    env = {k: v for k, v in os.environ.items() if k != MAX_PIXELS_ENV}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", _PROBE, str(path)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("bomb", BOMBS)
def test_bomb_peak_memory_in_a_subprocess(bombs, bomb):
    path, (w, h) = bombs[bomb]
    for r in probe_peak_rss(path):
        assert r["message"] is not None and f"{w}x{h}" in r["message"], r
        assert r["maxrss_mb"] <= 500, r


_DETECT = r"""
import resource, sys
def peak_mb():
    # VmHWM: this process image's peak RSS. ru_maxrss is not: Linux carries it over fork + exec, so a child
    # of a big pytest process starts at the parent's RSS.
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
from rgbt.cli import build_parser, main
build_parser()  # every command's modules loaded before the limit
for line in open("/proc/self/status"):
    if line.startswith("VmSize:"):
        limit = int(line.split()[1]) * 1024 + (2 << 30)  # 2 GB beyond what the loaded libraries hold
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
rc = main(["detect", "--board", sys.argv[1], *sys.argv[2:], "--no-progress"])
print("maxrss_mb", peak_mb(), file=sys.stderr)
"""


def test_rgbt_detect_skips_every_bomb_with_bounded_memory(bombs, tmp_path):
    """The issue's case: bombs among good images through ``rgbt detect`` in a fresh process (2 GB limit)."""
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.full((512, 640), 128, np.uint8))
    env = {k: v for k, v in os.environ.items() if k != MAX_PIXELS_ENV}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", _DETECT, str(REPO / "configs/paper_metal_vinyl_board.yaml"),
                           *(str(bombs[b][0]) for b in BOMBS), str(good)],
                          capture_output=True, text=True, env=env, timeout=300)
    err = proc.stderr
    assert "Traceback" not in err and "good.png" in proc.stdout + err, err
    for b in BOMBS:
        w, h = bombs[b][1]
        assert f"{b}: image claims {w}x{h} pixels" in err, err
    assert float(err.rsplit("maxrss_mb", 1)[1]) <= 500


def test_data_that_cannot_fill_the_claimed_size_is_refused_under_the_limit(tmp_path, bombs):
    """Under the pixel limit, a file with less data than its format needs for its size is refused too."""
    png = tmp_path / "png_12000.png"
    png.write_bytes(png_bomb(12000, 12000))  # 144 MP, 300 bytes: deflate needs >= 144e6 / 1032 bytes
    rng = np.random.default_rng(1)
    jpg = tmp_path / "jpeg_12000x9000.jpg"
    jpg.write_bytes(jpeg_with_size(jpeg_bytes(rng.integers(0, 255, (16, 24, 3), np.uint8)), 12000, 9000))
    need = {png: 144_000_000 // 1032, jpg: 1500 * 1125 // 8}  # deflate 1032:1; >= 1 bit per 8x8 block
    for p, n in need.items():
        for reader in ("read_image", "read_thermal", "check_pixel_budget"):
            with pytest.raises(ImageBudgetError) as e:
                READERS[reader](p)
            msg = str(e.value)
            assert p.name in msg and f"needs at least {n} bytes" in msg and "12000x" in msg
    # with no pixel limit at all the byte bound still refuses the tiny bombs ...
    for name in ("png_60000x60000.png", "jpeg_30000x22500.jpg"):
        with pytest.raises(ImageBudgetError, match="needs at least"):
            check_pixel_budget(bombs[name][0], max_pixels=math.inf)
    # ... but not the genuine (flat, maximally compressed) 30000x30000 PNG: only the pixel limit refuses that
    assert check_pixel_budget(bombs["flat_30000x30000.png"][0], max_pixels=math.inf) == (30000, 30000)


def test_a_badly_truncated_jpeg_is_refused_by_the_byte_bound(tmp_path):
    """A photo cut after 3000 bytes cannot fill 1600x1200 (>= 3750 bytes of scan data): refused before the
    decoder sees it. A photo cut in half holds enough data to pass; the decoder decides about it as before."""
    rng = np.random.default_rng(6)
    data = jpeg_bytes(rng.integers(0, 255, (1200, 1600, 3), np.uint8), 80)
    (tmp_path / "cut.jpg").write_bytes(data[:3000])
    with pytest.raises(ImageBudgetError, match="cut.jpg: image claims 1600x1200 pixels but holds only .* 3750"):
        read_image(tmp_path / "cut.jpg")
    (tmp_path / "half.jpg").write_bytes(data[: len(data) // 2])
    assert check_pixel_budget(tmp_path / "half.jpg") == (1600, 1200)


def test_flat_png_helper_builds_genuine_pngs():
    for w, h, rows in ((300, 1000, 7), (301, 999, 256), (5, 3, 256)):
        img = cv2.imdecode(np.frombuffer(flat_png(w, h, rows), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (h, w) and img.dtype == np.uint8 and not img.any()


# ---------------------------------------------------------------------------------------------- settings
@pytest.fixture(scope="module")
def photo_12mp(tmp_path_factory) -> Path:
    """A 4000x3000 JPEG (12 MP)."""
    xx, yy = np.arange(4000, dtype=np.int32)[None, :], np.arange(3000, dtype=np.int32)[:, None]
    img = np.empty((3000, 4000, 3), np.uint8)  # channels filled one at a time (no 12 MP int64 temporaries)
    img[..., 0], img[..., 1], img[..., 2] = (xx // 16) % 256, (yy // 12) % 256, ((xx + yy) // 28) % 256
    p = tmp_path_factory.mktemp("photo") / "photo_4000x3000.jpg"
    p.write_bytes(jpeg_bytes(img, 85))
    return p


def test_max_pixels_argument(photo_12mp):
    assert read_image(photo_12mp).shape == (3000, 4000, 3)  # the default admits it
    for call in (lambda: read_image(photo_12mp, max_pixels=1e6), lambda: read_thermal(photo_12mp, max_pixels=1e6),
                 lambda: check_pixel_budget(photo_12mp, max_pixels=1_000_000),
                 lambda: decode_image(photo_12mp.read_bytes(), photo_12mp, max_pixels=1e6)):
        with pytest.raises(ImageBudgetError) as e:
            call()
        assert "photo_4000x3000.jpg" in str(e.value) and "4000x3000" in str(e.value) and "1000000" in str(e.value)
    assert read_image(photo_12mp, max_pixels=12e6).shape == (3000, 4000, 3)  # the limit itself is allowed
    for bad in (0, -5, float("nan"), True, "1e6"):
        with pytest.raises(ValueError, match="max_pixels"):
            read_image(photo_12mp, max_pixels=bad)


def test_environment_variable_and_setter(photo_12mp, monkeypatch):
    monkeypatch.setenv(MAX_PIXELS_ENV, "1e6")
    assert max_image_pixels() == 1e6
    with pytest.raises(ImageBudgetError, match="4000x3000.*1000000"):
        read_image(photo_12mp)
    assert read_image(photo_12mp, max_pixels=2e7).shape == (3000, 4000, 3)  # the argument wins
    set_max_image_pixels(20_000_000)  # the setter wins over the environment
    assert read_thermal(photo_12mp, "grey")[0].shape == (3000, 4000)
    assert set_max_image_pixels(None) == 20_000_000  # returns the previous setting
    with pytest.raises(ImageBudgetError):
        read_thermal(photo_12mp)
    monkeypatch.setenv(MAX_PIXELS_ENV, "lots")
    with pytest.raises(UserError, match=f"{MAX_PIXELS_ENV}='lots'"):
        read_image(photo_12mp)
    monkeypatch.setenv(MAX_PIXELS_ENV, "inf")
    assert max_image_pixels() == math.inf
    monkeypatch.delenv(MAX_PIXELS_ENV)
    assert max_image_pixels() == DEFAULT_MAX_PIXELS
    with pytest.raises(ValueError, match="max_pixels"):
        set_max_image_pixels(0.5)


# ---------------------------------------------------------------------------------------------- real files
def test_normal_files_read_bit_identically(tmp_path):
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 255, (48, 64, 3), np.uint8)
    g16 = rng.integers(0, 65535, (48, 64), np.uint16)
    data = jpeg_bytes(rgb)
    (tmp_path / "a.jpg").write_bytes(data)
    ref = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(read_image(tmp_path / "a.jpg"), ref)
    cv2.imwrite(str(tmp_path / "b.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert np.array_equal(read_image(tmp_path / "b.png"), rgb)
    cv2.imwrite(str(tmp_path / "c.png"), g16)
    assert np.array_equal(read_image(tmp_path / "c.png"), g16)
    (tmp_path / "d.pgm").write_bytes(b"P5\n# raw counts\n64 48\n65535\n" + g16.astype(">u2").tobytes())
    assert np.array_equal(read_image(tmp_path / "d.pgm"), g16)
    arr, info = read_thermal(tmp_path / "d.pgm")
    assert arr.dtype == np.uint16 and np.array_equal(arr, g16) and info["maxval"] == 65535
    cv2.imwrite(str(tmp_path / "e.tif"), g16)
    assert np.array_equal(read_image(tmp_path / "e.tif"), g16)


def _pil(a: np.ndarray, fmt: str, **kw) -> bytes:
    b = io.BytesIO()
    Image.fromarray(a).save(b, fmt, **kw)
    return b.getvalue()


def _cv(ext: str, a: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(ext, a, list(params))
    assert ok
    return buf.tobytes()


_RNG = np.random.default_rng(3)
_IMG = _RNG.integers(0, 255, (37, 53, 3), np.uint8)
_G16 = _RNG.integers(0, 65535, (37, 53), np.uint16)
_FLAT = np.zeros((1200, 1600), np.uint8)
_FLAT3 = np.zeros((1200, 1600, 3), np.uint8)
# kind -> (encoder, image): flat images compress best, so they come closest to each format's byte bound
REAL_FILES = {
    "png-rgb": (lambda a: _cv(".png", a), _IMG), "png-16bit": (lambda a: _cv(".png", a), _G16),
    "png-flat-level9": (lambda a: _cv(".png", a, cv2.IMWRITE_PNG_COMPRESSION, 9), _FLAT),
    "png-1bit-flat": (lambda a: _pil(a > 0, "PNG", optimize=True), _FLAT),
    "png-palette": (lambda a: _pil_convert(a, "P", "PNG"), _IMG),
    "jpeg": (lambda a: _cv(".jpg", a), _IMG), "jpeg-flat": (lambda a: _cv(".jpg", a), _FLAT),
    "jpeg-flat-optimized": (lambda a: _pil(a, "JPEG", optimize=True), _FLAT),
    "jpeg-flat-progressive": (lambda a: _pil(a, "JPEG", progressive=True, optimize=True), _FLAT),
    "jpeg-flat-colour-420": (lambda a: _pil(a, "JPEG", optimize=True, subsampling=2), _FLAT3),
    "tiff-lzw": (lambda a: _cv(".tif", a), _G16), "tiff-lzw-flat": (lambda a: _cv(".tif", a), _FLAT),
    "tiff-deflate-flat": (lambda a: _pil(a, "TIFF", compression="tiff_adobe_deflate"), _FLAT),
    "tiff-packbits-flat": (lambda a: _pil(a, "TIFF", compression="packbits"), _FLAT),
    "tiff-raw": (lambda a: _pil(a, "TIFF"), _G16), "bigtiff": (lambda a: _pil(a, "TIFF", big_tiff=True), _G16),
    "tiff-group4-flat": (lambda a: _pil(a > 0, "TIFF", compression="group4"), _FLAT),
    "pgm-16bit": (lambda a: _cv(".pgm", a), _G16), "ppm": (lambda a: _cv(".ppm", a), _IMG),
    "pgm-ascii-flat": (lambda a: _cv(".pgm", a, cv2.IMWRITE_PXM_BINARY, 0), _FLAT[:50]),
    "pbm-flat": (lambda a: _cv(".pbm", a), _FLAT[:50]), "pam": (lambda a: _cv(".pam", a), _IMG),
    "pfm": (lambda a: _cv(".pfm", a), (_G16 / 7.0).astype(np.float32)),
    "bmp": (lambda a: _cv(".bmp", a), _IMG), "bmp-8bit": (lambda a: _pil(a, "BMP"), _IMG[..., 0]),
    "webp-lossy": (lambda a: _cv(".webp", a), _IMG),
    "webp-lossless": (lambda a: _cv(".webp", a, cv2.IMWRITE_WEBP_QUALITY, 101), _IMG),
    "webp-extended": (lambda a: _pil(a, "WEBP", exif=b"Exif\x00\x00"), _IMG),
    "gif-through-pillow": (lambda a: _pil(a, "GIF"), _IMG[..., 0]),
}


def _pil_convert(a: np.ndarray, mode: str, fmt: str) -> bytes:
    b = io.BytesIO()
    Image.fromarray(a).convert(mode).save(b, fmt)
    return b.getvalue()


@pytest.mark.parametrize("kind", sorted(REAL_FILES))
def test_real_files_of_every_format_pass_the_budget(kind, tmp_path):
    encode, img = REAL_FILES[kind]
    data = encode(img)
    w, h = img.shape[1], img.shape[0]
    hdr = read_header(data)
    assert (hdr.width, hdr.height) == (w, h) and hdr.data_bytes >= hdr.min_bytes
    assert check_pixel_budget(data) == (w, h)  # a real file never falls below its format's byte bound
    p = tmp_path / f"x.{kind}"
    p.write_bytes(data)
    assert image_size(p) == (w, h) and check_pixel_budget(p) == (w, h)
    if kind != "gif-through-pillow":  # OpenCV may not read GIF
        assert read_image(p).shape[:2] == (h, w)


def test_jpeg_with_stray_bytes_between_segments_still_reads(tmp_path):
    """libjpeg skips stray bytes before a marker (with a warning); the header walk skips them too."""
    rng = np.random.default_rng(5)
    data = jpeg_bytes(rng.integers(0, 255, (48, 64, 3), np.uint8))
    end_app0 = 4 + struct.unpack(">H", data[4:6])[0]
    p = tmp_path / "stray.jpg"
    p.write_bytes(data[:end_app0] + b"\x00\x13\x37" + data[end_app0:])
    assert image_size(p) == (64, 48) and read_image(p).shape == (48, 64, 3)


# ---------------------------------------------------------------------------------------------- errors
def test_broken_headers_and_unknown_formats_are_named(tmp_path):
    cases = {
        "sig_only.png": b"\x89PNG\r\n\x1a\n",
        "no_sof.jpg": b"\xff\xd8\xff\xe0\x00\x04ab\xff\xd9",
        "bad_ifd.tif": b"II*\x00" + struct.pack("<I", 10_000),
        "text.png": b"not an image",
        "empty.png": b"",
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        for call in (read_image, image_size, check_pixel_budget, read_thermal):
            with pytest.raises(ImageReadError, match=f"{name}: cannot decode image"):
                call(tmp_path / name)
    with pytest.raises(ImageReadError, match="gone.png: no such image file"):
        image_size(tmp_path / "gone.png")


def test_opencv_errors_become_image_read_errors(tmp_path, monkeypatch):
    cv2.imwrite(str(tmp_path / "ok.png"), np.zeros((4, 4), np.uint8))

    def fail(*a, **k):
        raise cv2.error("OpenCV(5.0) imgcodecs: -215:Assertion failed (pixels <= CV_IO_MAX_IMAGE_PIXELS)")

    monkeypatch.setattr(images_mod.cv2, "imdecode", fail)
    with pytest.raises(ImageReadError, match="ok.png: cannot decode image .OpenCV: .*CV_IO_MAX_IMAGE_PIXELS"):
        read_image(tmp_path / "ok.png")
    with pytest.raises(ImageReadError, match="ok.png"):
        read_thermal(tmp_path / "ok.png")


def _gif_claiming(w: int, h: int) -> bytes:
    data = bytearray(_pil(np.zeros((8, 8), np.uint8), "GIF"))
    data[6:10] = struct.pack("<HH", w, h)  # the logical screen size Pillow reports
    return bytes(data)


def test_pillow_bomb_error_and_warning_become_image_read_errors(tmp_path):
    """Formats rgbt does not parse itself go through Pillow: its bomb error and warning are refusals."""
    for name, (w, h) in {"huge.gif": (60000, 60000), "big.gif": (10000, 10000)}.items():
        (tmp_path / name).write_bytes(_gif_claiming(w, h))
        for call in (read_image, check_pixel_budget, read_thermal):
            with pytest.raises(ImageBudgetError, match=f"{name}: refused before decoding.*{w * h} pixels.*limit"):
                call(tmp_path / name)


def test_flir_raw_png_inside_an_rjpeg_is_budgeted(tmp_path):
    """The PNG a FLIR R-JPEG embeds is checked like a file: a bomb there is refused, naming the R-JPEG."""
    body = png_bomb(60000, 60000)
    rec = struct.pack("<HHH", 2, 64, 48) + b"\x00" * 26 + body
    header = b"FFF\x00" + b"rgbt-test".ljust(16, b"\x00") + struct.pack(">III", 100, 64, 1) + b"\x00" * 32
    fff = header + struct.pack(">HHIIII", 1, 3, 100, 1, 96, len(rec)) + b"\x00" * 12 + rec
    seg = b"FLIR\x00\x01\x00\x00" + fff
    jpeg = jpeg_bytes(np.zeros((48, 64, 3), np.uint8))
    p = tmp_path / "flir_bomb.jpg"
    p.write_bytes(jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(seg) + 2) + seg + jpeg[2:])
    with pytest.raises(ImageBudgetError, match=r"flir_bomb.jpg \(FLIR raw thermal PNG\): image claims 60000x60000"):
        read_thermal(p)
    assert read_image(p).shape == (48, 64, 3)  # the visible picture itself is fine


# ---------------------------------------------------------------------------------------------- open_pillow
def test_open_pillow_checks_first_and_keeps_one_limit(tmp_path, bombs, photo_12mp):
    with pytest.raises(ImageBudgetError, match="jpeg_30000x22500.jpg: image claims 30000x22500"):
        open_pillow(bombs["jpeg_30000x22500.jpg"][0])
    with open_pillow(photo_12mp) as im:  # the dataset's reduced decode
        im.draft("RGB", (1000, 750))
        im.load()
        assert im.size == (1000, 750)
    with pytest.raises(ImageBudgetError):
        open_pillow(photo_12mp, max_pixels=1e6)
    # 192 MP: over Pillow's own bomb error (179 MP) but within rgbt's 250 MP: rgbt's limit is the one that holds
    big = tmp_path / "big_16000x12000.jpg"
    rng = np.random.default_rng(4)
    j = jpeg_with_size(jpeg_bytes(rng.integers(0, 255, (16, 24, 3), np.uint8)), 16000, 12000)
    big.write_bytes(j[:-2] + bytes(400_000) + j[-2:])  # enough scan bytes for the byte bound; never decoded here
    with pytest.raises(Image.DecompressionBombError):
        Image.open(big)
    with open_pillow(big) as im:
        assert im.size == (16000, 12000)
    with pytest.raises(ImageReadError, match="text.jpg: cannot decode image"):
        (tmp_path / "text.jpg").write_bytes(b"hello")
        open_pillow(tmp_path / "text.jpg")
