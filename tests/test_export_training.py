"""Training from shards: ``shard_pipeline`` on N nodes x M workers, resampled epochs, the loop of RGBTDataset."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from helpers import WORKER_START, export_source

from rgbt.dataset import RGBTDataset
from rgbt.export import export_dataset, shard_pipeline, shard_urls

pytest.importorskip("webdataset", reason="webdataset is not installed (pip install 'rgbt[webdataset]')")


@pytest.fixture(scope="module")
def masked(data) -> RGBTDataset:
    """The three clean pairs with masks, twice: six samples."""
    base = export_source(data, masks_dir=data / "clean/masks")
    return RGBTDataset(base.samples * 2, data / "calibration.json", distance_m=30.0)


@pytest.fixture(scope="module")
def shards(masked, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train") / "out"
    export_dataset(masked, out, samples_per_shard=1, progress=False)  # six shards
    return out


def _train_steps(loader, steps: int = 3) -> list[float]:
    """A training loop written against RGBTDataset's batches (image, valid, mask, meta)."""
    torch.manual_seed(0)
    net = torch.nn.Conv2d(4, 5, 3, padding=1)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    losses = []
    for batch, _ in zip(loader, range(steps), strict=False):
        logits = net(batch["image"])
        assert batch["valid"].dtype == torch.bool and batch["meta"]["calibration_hash"][0]
        loss = torch.nn.functional.cross_entropy(logits, batch["mask"], ignore_index=255)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


def test_pipeline_yields_the_dataset_samples(masked, shards):
    got = sorted(shard_pipeline(shards, shuffle=0), key=lambda s: s["meta"]["key"])
    # RGBTDataset's keys, and webdataset's "__key__" (its map stage keeps it on every sample)
    assert len(got) == 6 and set(got[0]) - {"__key__"} == set(masked[0]) == {"image", "valid", "mask", "meta"}
    for s in got:
        ref = masked[s["meta"]["index"]]
        assert float((s["image"] - ref["image"]).abs().max()) <= 0.5 / 255 + 1e-6
        assert torch.equal(s["valid"], ref["valid"]) and torch.equal(s["mask"], ref["mask"])
    assert shard_urls(shards) == [str(shards / f"shard-{k:06d}.tar") for k in range(6)]
    assert shard_urls("s3://bucket/out/shard-{000000..000005}.tar") == "s3://bucket/out/shard-{000000..000005}.tar"


def test_nodes_and_workers_each_get_their_own_shards(shards, monkeypatch):
    seen = []
    for rank in range(2):
        for worker in range(2):
            for name, value in (("RANK", rank), ("WORLD_SIZE", 2), ("WORKER", worker), ("NUM_WORKERS", 2)):
                monkeypatch.setenv(name, str(value))
            seen.append(sorted(s["meta"]["key"] for s in shard_pipeline(shards, shuffle=10, seed=1)))
    flat = [k for keys in seen for k in keys]
    assert len(flat) == len(set(flat)) == 6 and all(seen)  # disjoint, every sample once, nobody idle


def test_resampled_epochs_have_the_asked_length_and_repeat_with_the_seed(shards):
    a = [s["meta"]["key"] for s in shard_pipeline(shards, resampled=True, epoch_length=9, shuffle=4, seed=3)]
    b = [s["meta"]["key"] for s in shard_pipeline(shards, resampled=True, epoch_length=9, shuffle=4, seed=3)]
    assert len(a) == 9 and a == b
    batches = list(shard_pipeline(shards, resampled=True, epoch_length=2, batch_size=3, seed=3))
    assert len(batches) == 2


def test_the_same_training_loop_runs_on_the_dataset_and_on_shards(masked, shards):
    on_dataset = _train_steps(torch.utils.data.DataLoader(masked, batch_size=2))
    pipe = shard_pipeline(shards, shuffle=0, split_by_worker=True)
    loader = torch.utils.data.DataLoader(pipe, batch_size=2, num_workers=2, multiprocessing_context=WORKER_START)
    on_shards = _train_steps(loader)
    assert len(on_dataset) == len(on_shards) == 3 and all(torch.isfinite(torch.tensor(on_shards)))
    assert abs(on_dataset[0] - sorted(on_shards)[0]) < 1.0  # the same kind of data: losses of one scale


def test_pipeline_opens_fsspec_urls(shards, masked):
    """An object-store URL opens through fsspec (here its in-memory file system: what s3fs / gcsfs do remotely)."""
    fsspec = pytest.importorskip("fsspec", reason="fsspec is not installed (pip install 'rgbt[fsspec]')")
    fs = fsspec.filesystem("memory")
    for p in sorted(shards.glob("shard-*.tar")):
        fs.pipe(f"/bucket/rgbt-out/{p.name}", p.read_bytes())
    got = list(shard_pipeline("memory://bucket/rgbt-out/shard-{000000..000005}.tar", shuffle=0))
    assert sorted(s["meta"]["index"] for s in got) == list(range(6))
    assert float((got[0]["image"] - masked[got[0]["meta"]["index"]]["image"]).abs().max()) <= 0.5 / 255 + 1e-6
    fs.rm("/bucket", recursive=True)
