"""``rgbt export``'s options through the command line, each by an effect on the shards (issue 13).

The session's small export flight (``data``: 3 pairs, thermal 160x128, masks) and nothing rendered here.
"""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import torch
from helpers import shard_shas

from rgbt.cli import main
from rgbt.export import iter_shards, read_manifest


def _export(data, out, *extra, kind="clean", calibration=None):
    return main(["export", "--rgb", str(data / kind / "rgb"), "--thermal", str(data / kind / "thermal"),
                 "--calibration", str(calibration or data / "calibration.json"), "--out", str(out), "--quiet",
                 *map(str, extra)])


def test_export_num_shards_and_shard_index_split_the_work(data, tmp_path):
    """--num-shards 2 --shard-index k: job k writes the shards j with j % 2 == k; together they are the export
    one job writes, byte for byte."""
    out, single = tmp_path / "jobs", tmp_path / "single"
    assert _export(data, out, "--samples-per-shard", "1", "--num-shards", "2", "--shard-index", "0") == 0
    assert sorted(shard_shas(out)) == ["shard-000000.tar", "shard-000002.tar"]
    m = read_manifest(out)
    assert not m["complete"] and m["total_shards"] == 3 and m["num_samples"] == 2
    assert _export(data, out, "--samples-per-shard", "1", "--num-shards", "2", "--shard-index", "1") == 0
    m = read_manifest(out)
    assert m["complete"] and m["num_samples"] == 3 and [s["samples"] for s in m["shards"]] == [1, 1, 1]
    assert _export(data, single, "--samples-per-shard", "1") == 0
    assert shard_shas(out) == shard_shas(single)


def test_export_workers_give_the_same_shards(data, tmp_path):
    """--workers 2 (spawned DataLoader workers reading the samples) writes the bytes --workers 1 writes."""
    one, two = tmp_path / "one", tmp_path / "two"
    assert _export(data, one, "--samples-per-shard", "1", "--workers", "1") == 0
    assert _export(data, two, "--samples-per-shard", "1", "--workers", "2") == 0
    shas = shard_shas(two)
    assert len(shas) == 3 and shas == shard_shas(one)


def test_export_thermal_range_and_image_dtype(data, tmp_path):
    """--thermal-range LO HI: thermal (v - LO) / (HI - LO); --image-dtype float16 (old name of --dtype): stored
    as float16 npy members."""
    plain, ranged, half = tmp_path / "plain", tmp_path / "ranged", tmp_path / "half"
    assert _export(data, plain, "--dtype", "float32") == 0
    assert _export(data, ranged, "--dtype", "float32", "--thermal-range", "0", "510") == 0
    a = [s["image"][3] for s in iter_shards(plain)]
    b = [s["image"][3] for s in iter_shards(ranged)]
    assert len(a) == len(b) == 3
    for x, y in zip(a, b, strict=True):
        assert float(x.max()) > 0.5  # a real thermal signal, scaled to [0, 1] by the source's 8 bits
        torch.testing.assert_close(y, x * (255 / 510), rtol=0, atol=1e-6)
    assert read_manifest(ranged)["settings"]["thermal_range"] == [0.0, 510.0]
    assert _export(data, half, "--image-dtype", "float16") == 0
    assert read_manifest(half)["encoding"]["dtype"] == "float16"
    raw = next(iter_shards(half, decode=False))
    assert np.load(io.BytesIO(raw["thermal.npy"])).dtype == np.float16
    assert np.load(io.BytesIO(raw["rgb.npy"])).dtype == np.float16
    c = [s["image"][3] for s in iter_shards(half)]
    torch.testing.assert_close(c[0], a[0], rtol=0, atol=1e-3)  # float16 steps near 1: 2**-11


def _shifted_calibration(data, tmp_path):
    """The export calibration with its homography moved 100 thermal px to the right: the RGB image covers only
    part of the thermal frame, so some pixels are not valid."""
    cal = json.loads((data / "calibration.json").read_text())
    cal["homography"]["H"] = (np.array([[1, 0, 100], [0, 1, 0], [0, 0, 1]]) @ np.array(cal["homography"]["H"])).tolist()
    cal.pop("extrinsics")  # one homography only: the one moved
    path = tmp_path / "shifted.json"
    path.write_text(json.dumps(cal))
    return path


def test_export_masks_and_ignore_index(data, tmp_path):
    """--masks: the labels in the shards; --ignore-index 7: the label of every pixel outside the valid region
    (255 by default)."""
    cal = _shifted_calibration(data, tmp_path)
    seven, default = tmp_path / "seven", tmp_path / "default"
    assert _export(data, seven, "--masks", data / "clean/masks", "--ignore-index", "7", calibration=cal) == 0
    assert _export(data, default, "--masks", data / "clean/masks", calibration=cal) == 0
    for i, (s, d) in enumerate(zip(iter_shards(seven), iter_shards(default), strict=True)):
        valid, m = s["valid"][0], s["mask"]
        assert 0.4 < float(valid.float().mean()) < 0.7  # measured 0.556 of the pixels (100 of 160 columns moved)
        assert set(m[~valid].unique().tolist()) == {7}
        assert set(d["mask"][~valid].unique().tolist()) == {255}
        assert torch.equal(m[valid], d["mask"][valid])
        assert set(m[valid].unique().tolist()) <= {0, 1, 2, 3, 4}
        raw = cv2.imread(str(data / f"clean/masks/scene_{i:03d}.png"), cv2.IMREAD_UNCHANGED)
        assert len(set(m[valid].unique().tolist())) == len(np.unique(raw))
    assert read_manifest(seven)["settings"]["ignore_index"] == 7


def test_export_mask_frame(data, tmp_path, capsys):
    """--mask-frame rgb: masks drawn on the RGB images (800x600), warped into the thermal frame; with the default
    (thermal) an RGB-size mask is refused and the sample skipped (exit 3)."""
    masks = tmp_path / "rgb_masks"
    masks.mkdir()
    for i in range(3):
        m = np.full((600, 800), 3, np.uint8)
        m[:, 400:] = 4  # left half 3, right half 4, in RGB pixels
        cv2.imwrite(str(masks / f"scene_{i:03d}.png"), m)
    out = tmp_path / "rgb_frame"
    assert _export(data, out, "--masks", masks, "--mask-frame", "rgb") == 0
    cal = json.loads((data / "calibration.json").read_text())
    H = np.array(cal["homography"]["H"])  # undistorted RGB -> undistorted thermal, at the calibration's 30 m
    K = np.array(cal["rgb"]["camera_matrix"])
    # where the RGB column 400 (image centre row) lands in the thermal frame: the mask's 3|4 edge
    pt = cv2.undistortPoints(np.array([[[399.5, 299.5]]]), K, np.array(cal["rgb"]["dist_coeffs"]), P=K)
    u = (H @ np.array([*pt[0, 0], 1.0]))
    edge = u[0] / u[2]
    for s in iter_shards(out):
        m = s["mask"].numpy()
        assert set(np.unique(m)) == {3, 4}
        row = m[int(round(u[1] / u[2]))]
        first4 = int(np.argmax(row == 4))
        assert abs(first4 - (edge + 0.5)) <= 1.0, (first4, edge)
        assert (row[:first4] == 3).all() and (row[first4:] == 4).all()
    capsys.readouterr()
    assert _export(data, tmp_path / "thermal_frame", "--masks", masks) == 3
    assert "800x600 but the calibration is for 160x128" in capsys.readouterr().err


def test_export_split_and_seed_of_a_folder_layout(data, tmp_path):
    """--format cmx --split train=0.34,test=0.66 --seed S: 1 of the 3 samples in train.txt, 2 in test.txt, which
    one by the seed (the names shuffled by numpy's permutation of that seed)."""
    perm = {s: np.random.default_rng(s).permutation(3).tolist() for s in range(20)}
    a = 0
    b = next(s for s in perm if perm[s][0] != perm[a][0])
    lists = {}
    for seed in (a, b):
        out = tmp_path / f"cmx{seed}"
        assert _export(data, out, "--format", "cmx", "--split", "train=0.34,test=0.66", "--seed", seed) == 0
        lists[seed] = {k: (out / f"{k}.txt").read_text().split() for k in ("train", "test")}
        assert len(lists[seed]["train"]) == 1 and len(lists[seed]["test"]) == 2
        names = sorted(lists[seed]["train"] + lists[seed]["test"])
        assert len(set(names)) == 3 and lists[seed]["train"] == [names[perm[seed][0]]]
    assert lists[a]["train"] != lists[b]["train"]
