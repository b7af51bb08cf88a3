"""The MFNet / RTFNet and CMX / Sigma folder layouts, read back the way those repos' loaders read them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import export_source
from PIL import Image

from rgbt.cli import main
from rgbt.errors import ExportError
from rgbt.export import assign_splits, export_layout, parse_split

TOL = 0.5 / 255 + 1e-6


@pytest.fixture(scope="module")
def masked(data):
    return export_source(data, masks_dir=data / "clean/masks")


def _lists(out: Path, names: tuple[str, ...]) -> dict[str, list[str]]:
    return {n: (out / f"{n}.txt").read_text().split() for n in names}


def test_mfnet_layout_reads_back_as_mf_dataset_does(masked, tmp_path):
    out = tmp_path / "mf"
    res = export_layout(masked, out, format="mfnet", split=parse_split("train=0.6,val=0.2,test=0.2"), progress=False)
    lists = _lists(out, ("train", "val", "test"))
    assert res.exit_code == 0 and res.samples_written == 3 and lists == res.splits
    assert [len(v) for v in lists.values()] == [2, 1, 0]
    assert sorted(k for v in lists.values() for k in v) == [f"{i:07d}_scene_{i:03d}" for i in range(3)]
    for i in range(3):
        name = f"{i:07d}_scene_{i:03d}"
        ref = masked[i]
        image = np.asarray(Image.open(out / "images" / f"{name}.png"))  # MF_dataset: PIL, (h, w, 4), / 255
        assert image.shape == (128, 160, 4) and image.dtype == np.uint8
        back = torch.from_numpy(image.astype(np.float32).transpose(2, 0, 1) / 255)
        assert float((back - ref["image"].clamp(0, 1)).abs().max()) <= TOL
        label = torch.from_numpy(np.asarray(Image.open(out / "labels" / f"{name}.png")).astype(np.int64))
        valid = torch.from_numpy(np.asarray(Image.open(out / "valid" / f"{name}.png")) > 0)
        assert torch.equal(label, ref["mask"]) and torch.equal(valid, ref["valid"][0])
        assert bool((label[~valid] == 255).all())  # outside the valid region: the ignore index
    assert (out / "layout.json").exists()


def test_cmx_layout_reads_back_as_rgbx_dataset_does(masked, tmp_path):
    out = tmp_path / "cmx"
    res = export_layout(masked, out, format="cmx", seed=5, progress=False)
    lists = _lists(out, ("train", "test"))
    assert lists == res.splits and sum(map(len, lists.values())) == 3 and not (out / "val.txt").exists()
    for i in range(3):
        name = f"{i:07d}_scene_{i:03d}"
        ref = masked[i]
        rgb = cv2.cvtColor(cv2.imread(str(out / "RGB" / f"{name}.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        x = cv2.imread(str(out / "ModalX" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        gt = cv2.imread(str(out / "Label" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert x.shape == (128, 160) and gt.dtype == np.uint8
        assert float((torch.from_numpy(rgb.transpose(2, 0, 1) / 255.0).float() - ref["image"][:3]).abs().max()) <= TOL
        assert float((torch.from_numpy(x / 255.0).float() - ref["image"][3].clamp(0, 1)).abs().max()) <= TOL
        assert torch.equal(torch.from_numpy(gt.astype(np.int64)), ref["mask"])
        valid = cv2.imread(str(out / "Valid" / f"{name}.png"), cv2.IMREAD_UNCHANGED) > 0
        assert torch.equal(torch.from_numpy(valid), ref["valid"][0])


def test_splits_are_deterministic_and_cover_every_sample():
    names = [f"n{i:03d}" for i in range(50)]
    split = {"train": 0.8, "val": 0.1, "test": 0.1}
    a, b = assign_splits(names, split, seed=7), assign_splits(names, split, seed=7)
    assert a == b and [len(v) for v in a.values()] == [40, 5, 5]
    assert sorted(k for v in a.values() for k in v) == names and a != assign_splits(names, split, seed=8)
    for bad in ("train=0.8,val=0.1", "train", "train=x", "train=0.5,train=0.5"):
        with pytest.raises(ExportError, match="--split"):
            parse_split(bad)


def test_cli_format_cmx_and_a_folder_in_the_way(data, tmp_path, capsys):
    args = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--masks",
            str(data / "clean/masks"), "--calibration", str(data / "calibration.json"), "--distance-m", "30",
            "--out", str(tmp_path / "cmx"), "--format", "cmx", "--split", "train=0.5,test=0.5", "--seed", "1",
            "--quiet"]
    assert main(args) == 0
    assert "wrote 3 sample(s) as cmx" in capsys.readouterr().out
    assert main(args) == 2  # not empty: refused, one line
    assert "is not empty" in capsys.readouterr().err
    assert main([*args, "--overwrite"]) == 0
    assert main([*args[:-1], "--engine", "ray"]) == 2
