"""``rgbt export`` and scripts/build_dataset.py: bad inputs skipped and named, CSV pair manifests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import REPO, export_data, export_source, hidden_files

from rgbt.cli import main
from rgbt.export import iter_shards, load_shard, read_manifest


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return export_data(tmp_path_factory)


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
    assert m["calibration"]["hash"] == export_source(data).calibration_hash
    assert (out / m["calibration"]["file"]).exists()
    assert [Path(s["rgb"]).name for s in m["samples"]] == ["scene_000.jpg", "scene_001.jpg", "scene_002.jpg"]
    assert not hidden_files(out)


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

