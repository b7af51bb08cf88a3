"""``rgbt export`` and scripts/build_dataset.py: bad inputs skipped and named, CSV pair manifests."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import REPO, export_source, hidden_files

from rgbt.cli import main
from rgbt.dataset import RGBTDataset
from rgbt.export import iter_shards, load_shard, read_manifest


def test_cli_skips_bad_inputs_names_them_and_exits_3(data, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["export", "--rgb", str(data / "dirty/rgb"), "--thermal", str(data / "dirty/thermal"),
               "--calibration", str(data / "calibration.json"), "--distance-m", "30", "--out", str(out),
               "--samples-per-shard", "2", "--quiet"])
    assert rc == 3
    err = capsys.readouterr().err
    assert "scene_003.jpg" in err and "scene_004.jpg" in err
    listed = [line for line in err.splitlines() if line.startswith("  ")]
    assert len(listed) == 2
    for line, name in zip(sorted(listed, key=lambda x: "scene_004" in x), ("scene_003.jpg", "scene_004.jpg"),
                          strict=True):
        assert line.count(name) == 1 and line.count(str(data)) == 1 + ("twin in" in line), line  # one path each
    assert "cannot decode" in listed[0] + listed[1]
    m = read_manifest(out)
    assert m["complete"] and m["num_samples"] == 3 and m["num_inputs"] == 4 and m["total_shards"] == 2
    by_stage = {s["stage"]: s for s in m["skipped"]}
    assert Path(by_stage["read"]["rgb"]).name == "scene_003.jpg" and "scene_003.jpg" in by_stage["read"]["reason"]
    assert Path(by_stage["pairing"]["path"]).name == "scene_004.jpg" and "twin" in by_stage["pairing"]["reason"]
    assert [s["samples"] for s in m["shards"]] == [2, 1]  # the corrupt sample's place stays empty
    assert m["calibration"]["hash"] == export_source(data).calibration_hash
    assert (out / m["calibration"]["file"]).exists()
    assert [Path(s["rgb"]).name for s in m["samples"]] == ["scene_000.jpg", "scene_001.jpg", "scene_002.jpg"]
    assert not hidden_files(out)


def test_a_job_with_no_shard_says_so_and_exits_2(data, tmp_path, capsys):
    """3 samples at 1 per shard make 3 shards: job 3 of 8 has none. One line, exit 2, nothing written."""
    argv = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"),
            "--calibration", str(data / "calibration.json"), "--distance-m", "30", "--samples-per-shard", "1",
            "--num-shards", "8", "--quiet"]
    assert main([*argv, "--shard-index", "3", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "job 3 of 8 has no shard to write" in err and "3 shard(s)" in err
    assert not (tmp_path / "none").exists()
    assert main([*argv, "--shard-index", "2", "--out", str(tmp_path / "some")]) == 0  # job 2 has shard 2
    assert [s["name"] for s in read_manifest(tmp_path / "some")["shards"]] == ["shard-000002.tar"]
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert "no shard to write" in " ".join(capsys.readouterr().out.split())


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



def test_cli_keeps_going_past_a_corrupt_image_a_missing_twin_and_an_unreadable_mask(data, tmp_path, capsys):
    """Five RGB images: 000 good, 001 corrupt (bytes of noise), 002 with a mask that is not an image,
    003 good, 005 without a thermal twin. Each bad file is named with its reason on stderr and in the
    manifest, the good samples are exported unchanged, and the exit code is 3."""
    src = tmp_path / "src"
    for sub in ("rgb", "thermal", "masks"):
        (src / sub).mkdir(parents=True)
    pairs = {"scene_000": 0, "scene_001": 1, "scene_002": 2, "scene_003": 0}
    for name, i in pairs.items():
        shutil.copy(data / f"clean/rgb/scene_{i:03d}.jpg", src / f"rgb/{name}.jpg")
        shutil.copy(data / f"clean/thermal/scene_{i:03d}.png", src / f"thermal/{name}.png")
        shutil.copy(data / f"clean/masks/scene_{i:03d}.png", src / f"masks/{name}.png")
    (src / "rgb/scene_001.jpg").write_bytes(np.random.default_rng(0).integers(0, 256, 5000, np.uint8).tobytes())
    (src / "masks/scene_002.png").write_bytes(b"\x89PNG\r\n\x1a\n but the rest is gone")
    shutil.copy(data / "clean/rgb/scene_001.jpg", src / "rgb/scene_005.jpg")  # no thermal twin
    out = tmp_path / "out"
    rc = main(["export", "--rgb", str(src / "rgb"), "--thermal", str(src / "thermal"), "--masks", str(src / "masks"),
               "--calibration", str(data / "calibration.json"), "--distance-m", "30", "--out", str(out),
               "--samples-per-shard", "2", "--dtype", "float32", "--quiet"])  # exact read-back below
    assert rc == 3
    err = capsys.readouterr().err
    assert "skipped 3 input(s)" in err and "Traceback" not in err
    lines = {Path(line.split(": ", 1)[0].strip()).name: line for line in err.splitlines() if line.startswith("  ")}
    assert set(lines) == {"scene_001.jpg", "scene_002.png", "scene_005.jpg"}
    assert "cannot decode" in lines["scene_001.jpg"] and "twin" in lines["scene_005.jpg"]
    m = read_manifest(out)
    assert m["num_inputs"] == 4 and m["num_samples"] == 2 and m["num_skipped"] == 3 and m["complete"]
    by_file = {Path(s["path"]).name: s for s in m["skipped"]}
    assert set(by_file) == {"scene_001.jpg", "scene_002.png", "scene_005.jpg"}
    assert by_file["scene_001.jpg"]["stage"] == "read" and "scene_001.jpg" in by_file["scene_001.jpg"]["reason"]
    assert by_file["scene_001.jpg"]["index"] == 1 and by_file["scene_001.jpg"]["shard"] == "shard-000000.tar"
    mask_skip = by_file["scene_002.png"]
    assert mask_skip["stage"] == "read" and mask_skip["path"] == mask_skip["mask"] and "scene_002.png" in \
        mask_skip["reason"] and mask_skip["index"] == 2
    assert by_file["scene_005.jpg"]["stage"] == "pairing"
    assert [(s["index"], Path(s["rgb"]).name) for s in m["samples"]] == [(0, "scene_000.jpg"), (3, "scene_003.jpg")]
    assert [s["samples"] for s in m["shards"]] == [1, 1]
    with pytest.warns(UserWarning, match="no thermal twin"):
        ds = RGBTDataset.from_folders(src / "rgb", src / "thermal", calibration=data / "calibration.json",
                                      distance_m=30.0, masks_dir=src / "masks")
    for back, i in zip(iter_shards(out), (0, 3), strict=True):
        ref = ds[i]
        assert torch.equal(back["image"], ref["image"]) and torch.equal(back["mask"], ref["mask"])
