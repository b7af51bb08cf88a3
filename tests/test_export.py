"""Sharded export (rgbt.export, `rgbt export`, scripts/build_dataset.py) and reading it back."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from rgbt.cli import main
from rgbt.dataset import RGBTDataset
from rgbt.export import (
    ExportError,
    decode_sample,
    export_dataset,
    iter_shards,
    load_shard,
    read_manifest,
    shard_paths,
    shards_of_job,
)

REPO = Path(__file__).resolve().parents[1]
RIG = {"rgb_size": (800, 600), "thermal_size": (160, 128)}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """clean/ (3 pairs + masks), dirty/ (3 pairs, a truncated JPEG with its twin, an RGB without twin)."""
    from rgbt.calibration import save_calibration
    from rgbt.synthetic import generate_dataset, make_rig

    root = tmp_path_factory.mktemp("export")
    flight = generate_dataset(root / "flight", n_board=0, n_facade=3, seed=0, progress=False, **RIG)
    save_calibration(make_rig(seed=0, **RIG).calibration(distance_m=30.0), root / "calibration.json")
    for kind in ("clean", "dirty"):
        shutil.copytree(flight / "facade/rgb", root / kind / "rgb")
        shutil.copytree(flight / "facade/thermal", root / kind / "thermal")
    jpeg = (root / "dirty/rgb/scene_000.jpg").read_bytes()
    (root / "dirty/rgb/scene_003.jpg").write_bytes(jpeg[:3000])  # truncated mid-scan
    shutil.copy(root / "dirty/thermal/scene_000.png", root / "dirty/thermal/scene_003.png")
    shutil.copy(root / "dirty/rgb/scene_001.jpg", root / "dirty/rgb/scene_004.jpg")  # no thermal twin
    (root / "clean/masks").mkdir()
    yy, xx = np.mgrid[0:128, 0:160]
    for i in range(3):
        cv2.imwrite(str(root / f"clean/masks/scene_{i:03d}.png"), ((yy // 32 + xx // 40 + i) % 5).astype(np.uint8))
    return root


def _dataset(data: Path, kind: str = "clean", **kw) -> RGBTDataset:
    return RGBTDataset.from_folders(data / kind / "rgb", data / kind / "thermal", calibration=data / "calibration.json",
                                    distance_m=30.0, **kw)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _shas(out: Path) -> dict[str, str]:
    return {p.name: _sha(p) for p in sorted(out.glob("shard-*.tar"))}


def _hidden(out: Path) -> list[Path]:
    return [p for p in out.rglob(".*") if p.name != ".lock"]


class _Wrapped(torch.utils.data.Dataset):
    """The same dataset (same plan), but it raises at one index, or kills its own process there."""

    def __init__(self, ds, at: int, kill: bool = False):
        self._ds, self._at, self._kill = ds, at, kill

    def __getattr__(self, name):
        return getattr(self.__dict__["_ds"], name)

    def __len__(self):
        return len(self._ds)

    def __getitem__(self, i):
        if i == self._at:
            if self._kill:
                os.kill(os.getpid(), 9)
            raise RuntimeError(f"interrupted at sample {i}")
        return self._ds[i]


# ---------------------------------------------------------------------------------------------- writing
def test_cli_skips_bad_inputs_names_them_and_exits_3(data, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["export", "--rgb", str(data / "dirty/rgb"), "--thermal", str(data / "dirty/thermal"),
               "--calibration", str(data / "calibration.json"), "--distance-m", "30", "--out", str(out),
               "--samples-per-shard", "2", "--quiet"])
    assert rc == 3
    err = capsys.readouterr().err
    assert "scene_003.jpg" in err and "scene_004.jpg" in err
    m = read_manifest(out)
    assert m["complete"] and m["num_samples"] == 3 and m["num_inputs"] == 4 and m["total_shards"] == 2
    by_stage = {s["stage"]: s for s in m["skipped"]}
    assert Path(by_stage["read"]["rgb"]).name == "scene_003.jpg" and "scene_003.jpg" in by_stage["read"]["reason"]
    assert Path(by_stage["pairing"]["path"]).name == "scene_004.jpg" and "twin" in by_stage["pairing"]["reason"]
    assert [s["samples"] for s in m["shards"]] == [2, 1]  # the corrupt sample's place stays empty
    assert m["calibration"]["hash"] == _dataset(data).calibration_hash
    assert (out / m["calibration"]["file"]).exists()
    assert [Path(s["rgb"]).name for s in m["samples"]] == ["scene_000.jpg", "scene_001.jpg", "scene_002.jpg"]
    assert not _hidden(out)


def test_held_out_command_line(data, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO / "scripts/build_dataset.py"), "--rgb", str(data / "clean/rgb"),
           "--thermal", str(data / "clean/thermal"), "--calibration", str(data / "calibration.json"),
           "--distance-m", "30", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] and m["num_samples"] == 3 and m["num_skipped"] == 0 and len(m["shards"]) == 1
    samples = load_shard(out / m["shards"][0]["name"])
    assert [s["image"].shape for s in samples] == [(4, 128, 160)] * 3
    assert samples[0]["image"].dtype == torch.float32 and samples[0]["meta"]["distance_m"] == 30.0


def test_read_back_with_tarfile_webdataset_and_iter_shards(data, tmp_path):
    ds = _dataset(data, masks_dir=data / "clean/masks")
    res = export_dataset(ds, tmp_path / "out", samples_per_shard=2, progress=False)
    assert res.exit_code == 0 and res.samples_written == 3 and res.shards_written == ["shard-000000.tar",
                                                                                      "shard-000001.tar"]
    ref = [ds[i] for i in range(3)]
    # plain tarfile: member names KEY.ext with the documented extensions
    with tarfile.open(tmp_path / "out/shard-000000.tar") as tar:
        names = tar.getnames()
        key = names[0].split(".")[0]
        assert {n.split(".", 1)[1] for n in names if n.startswith(key + ".")} == {"image.pth", "valid.png",
                                                                                  "mask.png", "json"}
        image = torch.load(tar.extractfile(f"{key}.image.pth"), weights_only=True)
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
    assert torch.equal(auto["image.pth"], ref[0]["image"]) and auto["json"]["index"] == 0
    assert torch.equal(decode_sample(auto)["valid"], ref[0]["valid"])


def test_float16_images(data, tmp_path):
    ds = _dataset(data)
    export_dataset(ds, tmp_path / "out", image_dtype="float16", progress=False)
    back = next(iter_shards(tmp_path / "out"))
    assert back["image"].dtype == torch.float32 and back["meta"]["image_dtype"] == "float16"
    assert torch.allclose(back["image"], ds[0]["image"], atol=1e-3)


def test_manifest_csv_with_missing_twin(data, tmp_path):
    csv = tmp_path / "pairs.csv"
    rows = [f"{data}/clean/rgb/scene_{i:03d}.jpg,{data}/clean/thermal/scene_{i:03d}.png,,{25 + i}" for i in range(3)]
    rows.append(f"{data}/clean/rgb/scene_000.jpg,{data}/clean/thermal/missing.png,,")
    csv.write_text("rgb,thermal,mask,distance_m\n" + "\n".join(rows) + "\n")
    out = tmp_path / "out"
    rc = main(["export", "--manifest", str(csv), "--calibration", str(data / "calibration.json"),
               "--out", str(out), "--quiet"])
    assert rc == 3
    m = read_manifest(out)
    assert m["num_samples"] == 3 and [s["distance_m"] for s in m["samples"]] == [25.0, 26.0, 27.0]
    (skip,) = m["skipped"]
    assert skip["thermal"].endswith("missing.png") and "missing.png" in skip["reason"]
    assert [b["meta"]["distance_m"] for b in iter_shards(out)] == [25.0, 26.0, 27.0]


# ---------------------------------------------------------------------------------------------- never destroy
def test_existing_export_is_kept_unless_asked(data, tmp_path, capsys):
    ds = _dataset(data)
    out = tmp_path / "out"
    export_dataset(ds, out, samples_per_shard=1, progress=False)
    before = {p.name: (p.stat().st_mtime_ns, _sha(p)) for p in out.glob("shard-*.tar")}
    assert len(before) == 3
    with pytest.raises(ExportError, match="--resume"):
        export_dataset(ds, out, samples_per_shard=1, progress=False)
    args = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--calibration",
            str(data / "calibration.json"), "--distance-m", "30", "--out", str(out), "--samples-per-shard", "1",
            "--quiet"]
    assert main(args) == 2 and "already holds 3 finished shard" in capsys.readouterr().err
    assert {p.name: (p.stat().st_mtime_ns, _sha(p)) for p in out.glob("shard-*.tar")} == before
    # other settings into the same folder: refused, even with --resume
    with pytest.raises(ExportError, match="other inputs or settings"):
        export_dataset(ds, out, samples_per_shard=2, resume=True, progress=False)
    assert {p.name: (p.stat().st_mtime_ns, _sha(p)) for p in out.glob("shard-*.tar")} == before
    # --resume keeps them all
    res = export_dataset(ds, out, samples_per_shard=1, resume=True, progress=False)
    assert res.shards_written == [] and len(res.shards_resumed) == 3 and res.exit_code == 0
    assert {p.name: (p.stat().st_mtime_ns, _sha(p)) for p in out.glob("shard-*.tar")} == before
    # --overwrite writes them again: byte-identical
    assert main([*args, "--overwrite"]) == 0
    after = {p.name: (p.stat().st_mtime_ns, _sha(p)) for p in out.glob("shard-*.tar")}
    assert all(after[k][1] == before[k][1] and after[k][0] != before[k][0] for k in before)
    # --overwrite with other settings replaces the export
    res = export_dataset(ds, out, samples_per_shard=2, overwrite=True, progress=False)
    assert sorted(p.name for p in out.glob("shard-*.tar")) == ["shard-000000.tar", "shard-000001.tar"]
    assert read_manifest(out)["complete"] and res.samples_written == 3
    with pytest.raises(ExportError, match="not both"):
        export_dataset(ds, out, resume=True, overwrite=True)


def test_split_into_independent_jobs(data, tmp_path):
    ds = _dataset(data)
    assert shards_of_job(5, 2, 0) == [0, 2, 4] and shards_of_job(5, 2, 1) == [1, 3]
    with pytest.raises(ExportError):
        shards_of_job(5, 2, 2)
    single = tmp_path / "single"
    export_dataset(ds, single, samples_per_shard=1, progress=False)
    split = tmp_path / "split"
    r0 = export_dataset(ds, split, samples_per_shard=1, num_shards=2, shard_index=0, progress=False)
    assert r0.shards_written == ["shard-000000.tar", "shard-000002.tar"] and not r0.complete
    m = read_manifest(split)
    assert m["missing_shards"] == ["shard-000001.tar"] and m["num_samples"] == 2
    r1 = export_dataset(ds, split, samples_per_shard=1, num_shards=2, shard_index=1, progress=False)
    assert r1.shards_written == ["shard-000001.tar"] and r1.complete
    assert _shas(split) == _shas(single)
    assert read_manifest(split)["samples"] == read_manifest(single)["samples"]


def test_workers_write_the_same_shards(data, tmp_path):
    ds = _dataset(data)
    export_dataset(ds, tmp_path / "serial", samples_per_shard=2, progress=False)
    export_dataset(ds, tmp_path / "workers", samples_per_shard=2, workers=2, progress=False)
    assert _shas(tmp_path / "serial") == _shas(tmp_path / "workers")


# ---------------------------------------------------------------------------------------------- interruptions
def _six(data: Path) -> RGBTDataset:
    base = _dataset(data)
    return RGBTDataset(base.samples * 2, data / "calibration.json", distance_m=30.0)


def test_exception_mid_shard_leaves_no_partial_shard(data, tmp_path):
    ds = _six(data)
    clean = tmp_path / "clean"
    export_dataset(ds, clean, samples_per_shard=3, progress=False)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="interrupted at sample 4"):
        export_dataset(_Wrapped(ds, at=4), out, samples_per_shard=3, progress=False)
    assert sorted(p.name for p in out.glob("shard-*")) == ["shard-000000.tar"]
    assert not _hidden(out)  # the half-written shard's temporary file is gone
    assert _sha(out / "shard-000000.tar") == _sha(clean / "shard-000000.tar")
    res = export_dataset(ds, out, samples_per_shard=3, resume=True, progress=False)
    assert res.shards_resumed == ["shard-000000.tar"] and res.shards_written == ["shard-000001.tar"]
    assert _shas(out) == _shas(clean) and read_manifest(out)["complete"]


def test_killed_mid_shard_leaves_no_partial_shard(data, tmp_path):
    out = tmp_path / "out"
    code = f"""
import sys
sys.path.insert(0, {str(REPO)!r}); sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from test_export import _Wrapped, _six
from rgbt.export import export_dataset
export_dataset(_Wrapped(_six(Path({str(data)!r})), at=4, kill=True), {str(out)!r}, samples_per_shard=3,
               progress=False)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr
    assert sorted(p.name for p in out.glob("shard-*")) == ["shard-000000.tar"]
    (tmp,) = [p for p in out.iterdir() if p.name.startswith(".shard-000001.tar.")]
    assert tmp.stat().st_size > 0  # it died while writing shard 1
    ds = _six(data)
    res = export_dataset(ds, out, samples_per_shard=3, resume=True, progress=False)
    assert res.shards_written == ["shard-000001.tar"] and not _hidden(out)
    assert [b["meta"]["index"] for b in iter_shards(out)] == list(range(6))
    with tarfile.open(out / "shard-000001.tar") as tar:
        assert len(tar.getnames()) == 3 * 3  # image.pth, valid.png, json per sample


def test_negative_ignore_index_is_refused_before_writing(data, tmp_path):
    ds = _dataset(data, masks_dir=data / "clean/masks", ignore_index=-100)
    with pytest.raises(ExportError, match="ignore_index -100"):
        export_dataset(ds, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
