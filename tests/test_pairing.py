"""File pairing (``rgbt.pairing``): by stem, camera words, DJI naming in one or two folders, CSV manifests."""

from __future__ import annotations

import pytest

from rgbt.pairing import PairingError, pair_images


def _touch(folder, *names):
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")
    return folder


def test_pair_by_stem_lists_unpaired(tmp_path):
    rgb = _touch(tmp_path / "rgb", "a.jpg", "b.JPG", "c.jpg", "notes.txt")
    th = _touch(tmp_path / "th", "a.png", "b.png", "d.png")
    res = pair_images(rgb, th)
    assert [(p.name, p.rgb.name, p.thermal.name) for p in res.pairs] == [("a", "a.jpg", "a.png"),
                                                                         ("b", "b.JPG", "b.png")]
    assert [p.name for p in res.unpaired_rgb] == ["c.jpg"]
    assert [p.name for p in res.unpaired_thermal] == ["d.png"]
    text = res.describe_unpaired()
    assert "c.jpg" in text and "d.png" in text and "no thermal image" in text
    assert res.method == "stem"


def test_pair_ignores_camera_words(tmp_path):
    rgb = _touch(tmp_path / "rgb", "0001_rgb.jpg", "0002_visible.jpg")
    th = _touch(tmp_path / "th", "0001_ir.png", "0002_thermal.tiff")
    res = pair_images(rgb, th)
    assert [p.name for p in res.pairs] == ["0001_rgb", "0002_visible"]
    assert not res.unpaired


def test_pair_dji_one_folder(tmp_path):
    d = _touch(tmp_path / "dji", "DJI_20240101120000_0001_T.JPG", "DJI_20240101120000_0001_W.JPG",
               "DJI_20240101120000_0001_Z.JPG", "DJI_20240101120005_0002_T.JPG", "DJI_20240101120005_0002_V.JPG",
               "DJI_20240101120009_0003_W.JPG", "random.jpg")
    res = pair_images(d)
    assert res.method == "dji"
    assert [(p.name, p.rgb.name[-5:], p.thermal.name[-5:]) for p in res.pairs] == [
        ("DJI_20240101120000_0001", "W.JPG", "T.JPG"), ("DJI_20240101120005_0002", "V.JPG", "T.JPG")]
    un = {p.name: res.notes[p] for p in res.unpaired_rgb}
    assert "another camera (_Z)" in un["DJI_20240101120000_0001_Z.JPG"]
    assert "no thermal" in un["DJI_20240101120009_0003_W.JPG"]
    assert [p.name for p in res.unknown] == ["random.jpg"]
    # Prefer zoom when asked.
    res_z = pair_images(d, rgb_suffixes=("Z", "W"))
    assert res_z.pairs[0].rgb.name.endswith("_Z.JPG")


def test_pair_dji_two_folders(tmp_path):
    rgb = _touch(tmp_path / "rgb", "DJI_20240101120000_0001_W.JPG", "DJI_20240101120000_0002_T.JPG")
    th = _touch(tmp_path / "th", "DJI_20240101120000_0001_T.JPG")
    res = pair_images(rgb, th)
    assert len(res.pairs) == 1
    assert "thermal image by its DJI name" in res.notes[res.unpaired_rgb[0]]


def test_pair_manifest(tmp_path):
    rgb = _touch(tmp_path / "rgb", "x1.jpg", "x2.jpg", "extra.jpg")
    th = _touch(tmp_path / "th", "y1.png", "y2.png")
    m = tmp_path / "pairs.csv"
    m.write_text("# comment\nthermal,rgb,name\ny1.png,x1.jpg,first\n\ny2.png,x2.jpg,\n")
    res = pair_images(rgb, th, manifest=m)
    assert res.method == "manifest"
    assert [(p.name, p.rgb.name, p.thermal.name) for p in res.pairs] == [("first", "x1.jpg", "y1.png"),
                                                                         ("x2", "x2.jpg", "y2.png")]
    assert [p.name for p in res.unpaired_rgb] == ["extra.jpg"]
    assert "not in the manifest" in res.notes[res.unpaired_rgb[0]]
    # No header, absolute paths, and the errors name the manifest line.
    m2 = tmp_path / "abs.csv"
    m2.write_text(f"{rgb / 'x1.jpg'},{th / 'y1.png'}\n{rgb / 'x2.jpg'},{th / 'missing.png'}\n")
    with pytest.raises(PairingError, match=r"abs\.csv:2: thermal image .*missing\.png"):
        pair_images(None, None, manifest=m2)
    m3 = tmp_path / "dup.csv"
    m3.write_text("x1.jpg,y1.png\nx1.jpg,y2.png\n")
    with pytest.raises(PairingError, match=r"dup\.csv:2: .*x1\.jpg is already paired on line 1"):
        pair_images(rgb, th, manifest=m3)


def test_pair_missing_folder(tmp_path):
    with pytest.raises(PairingError, match="nowhere: no such folder"):
        pair_images(tmp_path / "nowhere", tmp_path)
