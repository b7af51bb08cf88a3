"""Reading an export back: plain tarfile, webdataset, ``iter_shards``; float16 images.

Format 2 (this work): the members are ``rgb.npy`` + ``thermal.npy`` (were ``image.pth``); the exact-equality
read-back runs on a ``dtype="float32"`` export, the lossless one, as it ran on v1's float32 default.
"""

from __future__ import annotations

import io
import json
import tarfile

import numpy as np
import pytest
import torch
from helpers import export_source

from rgbt.export import (
    ExportError,
    decode_sample,
    export_dataset,
    iter_shards,
    read_export_manifest,
    read_manifest,
    shard_paths,
)


def test_read_back_with_tarfile_webdataset_and_iter_shards(data, tmp_path):
    ds = export_source(data, masks_dir=data / "clean/masks")
    res = export_dataset(ds, tmp_path / "out", samples_per_shard=2, dtype="float32", progress=False)
    assert res.exit_code == 0 and res.samples_written == 3 and res.shards_written == ["shard-000000.tar",
                                                                                      "shard-000001.tar"]
    ref = [ds[i] for i in range(3)]
    # plain tarfile: member names KEY.ext with the documented extensions
    with tarfile.open(tmp_path / "out/shard-000000.tar") as tar:
        names = tar.getnames()
        key = names[0].split(".")[0]
        assert {n.split(".", 1)[1] for n in names if n.startswith(key + ".")} == {"rgb.npy", "thermal.npy",
                                                                                  "valid.png", "mask.png", "json"}
        rgb = np.load(io.BytesIO(tar.extractfile(f"{key}.rgb.npy").read()), allow_pickle=False)
        thermal = np.load(io.BytesIO(tar.extractfile(f"{key}.thermal.npy").read()), allow_pickle=False)
        image = torch.from_numpy(np.concatenate([rgb, thermal[None]]))
        meta = json.load(tar.extractfile(f"{key}.json"))
    assert torch.equal(image, ref[0]["image"]) and meta["rgb_path"] == ref[0]["meta"]["rgb_path"]
    # our reader
    back = list(iter_shards(tmp_path / "out"))
    assert [b["__key__"] for b in back] == [s["key"] for s in read_manifest(tmp_path / "out")["samples"]]
    for b, r in zip(back, ref, strict=True):
        assert torch.equal(b["image"], r["image"]) and torch.equal(b["valid"], r["valid"])
        assert b["mask"].dtype == torch.int64 and torch.equal(b["mask"], r["mask"])
        assert b["meta"]["calibration_hash"] == r["meta"]["calibration_hash"]
    assert 255 in back[0]["mask"].unique().tolist() or bool(back[0]["valid"].all())
    # webdataset: raw samples through decode_sample, and its own decoders
    import webdataset as wds

    urls = [str(p) for p in shard_paths(tmp_path / "out")]
    got = list(wds.WebDataset(urls, shardshuffle=False).map(decode_sample))
    assert len(got) == 3
    for g, r in zip(got, ref, strict=True):
        assert torch.equal(g["image"], r["image"]) and torch.equal(g["mask"], r["mask"])
    auto = next(iter(wds.WebDataset(urls, shardshuffle=False).decode()))
    auto_image = torch.from_numpy(np.concatenate([auto["rgb.npy"], auto["thermal.npy"][None]]))
    assert torch.equal(auto_image, ref[0]["image"]) and auto["json"]["index"] == 0
    assert torch.equal(decode_sample(auto)["valid"], ref[0]["valid"])


def test_float16_images(data, tmp_path):
    ds = export_source(data)
    export_dataset(ds, tmp_path / "out", image_dtype="float16", progress=False)
    back = next(iter_shards(tmp_path / "out"))
    assert back["image"].dtype == torch.float32 and back["meta"]["image_dtype"] == "float16"
    assert torch.allclose(back["image"], ds[0]["image"], atol=1e-3)



def test_export_manifest_errors_name_the_file(data, tmp_path):
    assert read_manifest is read_export_manifest  # the old name stays
    with pytest.raises(ExportError, match="nothing.*cannot read export manifest"):
        read_export_manifest(tmp_path / "nothing")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ExportError, match="broken.json: not valid JSON"):
        read_export_manifest(tmp_path / "broken.json")
    (tmp_path / "other.json").write_text('{"schema": "rgbt.calibration/1"}')
    with pytest.raises(ExportError, match="other.json: not an rgbt export manifest"):
        read_export_manifest(tmp_path / "other.json")
