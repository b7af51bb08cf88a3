"""Shard format 2: compact .npy arrays read back against RGBTDataset, deterministic bytes, v1 shards still read."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import export_source, make_tar, shard_shas

from rgbt.dataset import RGBTDataset
from rgbt.export import FORMAT_VERSION, decode_sample, export_dataset, iter_shards, load_shard, read_export_manifest
from rgbt.export.writer import _MTIME

RGB_TOL = 0.5 / 255 + 1e-6


@pytest.fixture(scope="module")
def thermal_kinds(data, tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """The clean pairs with their thermal frames as 8-bit (as rendered), 16-bit and float32 (degrees) files."""
    root = tmp_path_factory.mktemp("thermal_kinds")
    rng = np.random.default_rng(0)
    kinds = {"8bit": (data / "clean/thermal", {}), "16bit": (root / "t16", {}), "float": (root / "tf", {})}
    (root / "t16").mkdir()
    (root / "tf").mkdir()
    for f in sorted((data / "clean/thermal").glob("*.png")):
        t8 = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.int64)
        t16 = np.clip(t8 * 257 + rng.integers(0, 257, t8.shape), 0, 65535).astype(np.uint16)  # all 16 bits used
        cv2.imwrite(str(root / "t16" / f.name), t16)
        cv2.imwrite(str(root / "tf" / f"{f.stem}.tiff"), (20.0 + t8 * 0.125).astype(np.float32))
    kinds["float"] = (root / "tf", {"thermal_range": (20.0, 52.0)})
    return kinds


def _dataset(data: Path, thermal: Path, **kw) -> RGBTDataset:
    return RGBTDataset.from_folders(data / "clean/rgb", thermal, calibration=data / "calibration.json",
                                    distance_m=30.0, masks_dir=data / "clean/masks", **kw)


@pytest.mark.parametrize("kind", ["8bit", "16bit", "float"])
def test_compact_shards_give_back_the_dataset_tensors(data, thermal_kinds, tmp_path, kind):
    folder, kw = thermal_kinds[kind]
    ds = _dataset(data, folder, **kw)
    res = export_dataset(ds, tmp_path / "out", samples_per_shard=2, progress=False)
    assert res.exit_code == 0 and res.samples_written == 3
    m = read_export_manifest(tmp_path / "out")
    want_th = {"8bit": "uint8", "16bit": "uint16", "float": "float32"}[kind]
    assert m["format_version"] == FORMAT_VERSION == 2 and m["settings"]["image_dtype"] == "compact"
    assert [e["thermal"]["dtype"] for e in m["encoding"]["used"]] == [want_th]
    assert m["encoding"]["used"][0]["rgb"] == {"dtype": "uint8", "offset": 0.0, "divisor": 255.0}
    assert set(m["files"]) == {"rgb.npy", "thermal.npy", "valid.png", "mask.png", "json"}
    for back, i in zip(iter_shards(tmp_path / "out"), range(3), strict=True):
        ref = ds[i]
        assert back["image"].dtype == torch.float32 and back["image"].shape == ref["image"].shape
        assert float((back["image"][:3] - ref["image"][:3]).abs().max()) <= RGB_TOL
        enc = back["meta"]["encoding"]["thermal"]
        t_ref = ref["image"][3]
        if kind == "float":  # float thermal stays float32: exact
            assert torch.equal(back["image"][3], t_ref)
        else:
            # exactly the dataset's value at the source's precision: counts round(t (hi - lo) + lo), decoded
            # with the dataset's own float32 operations (lo, hi = meta["thermal_range"])
            lo, hi = ref["meta"]["thermal_range"]
            assert (enc["offset"], enc["divisor"]) == (lo, hi - lo) and enc["dtype"] == want_th
            counts = np.rint(t_ref.numpy().astype(np.float64) * (hi - lo) + lo).astype(np.float32)
            assert torch.equal(back["image"][3], torch.from_numpy((counts - np.float32(lo)) / np.float32(hi - lo)))
            assert float((back["image"][3] - t_ref).abs().max()) <= 0.5 / (hi - lo) + 1e-7  # half a count
        assert torch.equal(back["valid"], ref["valid"]) and torch.equal(back["mask"], ref["mask"])
        assert back["meta"]["thermal_range"] == list(ref["meta"]["thermal_range"])


def test_member_dtypes_and_sizes(data, thermal_kinds, tmp_path):
    ds = _dataset(data, thermal_kinds["16bit"][0])
    sizes = {}
    for dtype in ("compact", "float16", "float32"):
        export_dataset(ds, tmp_path / dtype, dtype=dtype, progress=False)
        with tarfile.open(tmp_path / dtype / "shard-000000.tar") as tar:
            names = tar.getnames()
            rgb = np.load(io.BytesIO(tar.extractfile(names[0]).read()), allow_pickle=False)
            thermal = np.load(io.BytesIO(tar.extractfile(names[1]).read()), allow_pickle=False)
        assert names[0].endswith(".rgb.npy") and names[1].endswith(".thermal.npy")
        want = {"compact": ("uint8", "uint16"), "float16": ("float16", "float16"), "float32": ("float32", "float32")}
        assert (rgb.dtype.name, thermal.dtype.name) == want[dtype] and rgb.shape == (3, 128, 160)
        sizes[dtype] = (tmp_path / dtype / "shard-000000.tar").stat().st_size
        back = next(iter_shards(tmp_path / dtype))
        tol = {"compact": RGB_TOL, "float16": 1e-3, "float32": 0.0}[dtype]
        assert float((back["image"] - ds[0]["image"]).abs().max()) <= tol
    assert sizes["compact"] < 0.4 * sizes["float32"] and sizes["float16"] < 0.55 * sizes["float32"]


def test_same_inputs_give_byte_identical_shards_with_fixed_headers(data, tmp_path):
    ds = export_source(data, masks_dir=data / "clean/masks")
    for name in ("a", "b"):
        export_dataset(ds, tmp_path / name, samples_per_shard=2, progress=False)
    assert shard_shas(tmp_path / "a") == shard_shas(tmp_path / "b") and len(shard_shas(tmp_path / "a")) == 2
    with tarfile.open(tmp_path / "a/shard-000000.tar") as tar:
        members = tar.getmembers()
    assert {(m.mtime, m.uid, m.gid, m.uname, m.gname, m.mode) for m in members} == {(_MTIME, 0, 0, "", "", 0o644)}
    key = members[0].name.split(".")[0]
    assert [m.name for m in members[:5]] == [f"{key}.{e}" for e in ("rgb.npy", "thermal.npy", "valid.png",
                                                                     "mask.png", "json")]


def test_version_1_shards_are_still_read(data, tmp_path):
    """A v1 shard as the old writer made it (KEY.image.pth, torch.save of the float image): read weights-only."""
    ref = export_source(data)[0]
    buf = io.BytesIO()
    torch.save(ref["image"].clone(), buf)
    meta = {**ref["meta"], "key": "0000000_scene_000", "image_dtype": "float32"}
    valid = cv2.imencode(".png", ref["valid"][0].numpy().astype(np.uint8) * 255)[1].tobytes()
    tar = make_tar(tmp_path / "shard-000000.tar", {"0000000_scene_000.image.pth": buf.getvalue(),
                                                  "0000000_scene_000.valid.png": valid,
                                                  "0000000_scene_000.json": json.dumps(meta).encode()})
    (back,) = load_shard(tar)
    assert torch.equal(back["image"], ref["image"]) and torch.equal(back["valid"], ref["valid"])
    assert back["meta"]["rgb_path"] == ref["meta"]["rgb_path"]
    import webdataset as wds

    (raw,) = list(wds.WebDataset(str(tar), shardshuffle=False))
    assert torch.equal(decode_sample(raw)["image"], ref["image"])


def test_decode_sample_checks_the_encoding(data, tmp_path):
    export_dataset(export_source(data), tmp_path / "out", progress=False)
    raw = load_shard(tmp_path / "out/shard-000000.tar", decode=False)[0]
    meta = json.loads(raw["json"])
    assert meta["format_version"] == 2 and meta["encoding"]["rgb"]["dtype"] == "uint8"
    from rgbt.errors import ShardError

    for broken, problem in (({**meta, "encoding": {}}, "encoding the sample's json does not give"),
                            ({**meta, "encoding": {**meta["encoding"], "rgb": {"dtype": "uint8", "offset": 0,
                                                                                  "divisor": 0}}}, "divisor")):
        with pytest.raises(ShardError, match=problem):
            decode_sample({**raw, "json": json.dumps(broken).encode()})
