"""RGBTDataset(on_error="skip"): a bad file is replaced by the next readable sample, logged and listed afterwards."""

from __future__ import annotations

import gc
import os
import pickle
import warnings
from pathlib import Path

import kornia.augmentation as K
import pytest
import torch
from helpers import WORKER_START, export_data
from torch.utils.data import DataLoader

from rgbt.dataset import RGBTDataset
from rgbt.errors import DatasetError
from rgbt.export import export_dataset, read_manifest
from rgbt.io import ImageReadError
from rgbt.transforms import RGBTAugment

pytestmark = pytest.mark.usefixtures("one_torch_thread")

BAD = {1: "corrupt.jpg", 2: "missing.png", 5: "corrupt_thermal.png"}
SOURCE = [0, 3, 3, 3, 4, 0]  # the sample served for each index: the next readable one, cyclically


@pytest.fixture(scope="module")
def pairs(tmp_path_factory) -> list[tuple[Path, Path]]:
    data = export_data(tmp_path_factory)
    bad = tmp_path_factory.mktemp("bad")
    (bad / "corrupt.jpg").write_bytes((data / "clean/rgb/scene_000.jpg").read_bytes()[:2500])
    (bad / "corrupt_thermal.png").write_bytes(b"\x89PNG\r\n\x1a\nnothing more")
    rgb = [data / f"clean/rgb/scene_{i:03d}.jpg" for i in range(3)]
    th = [data / f"clean/thermal/scene_{i:03d}.png" for i in range(3)]
    return [(rgb[0], th[0]), (bad / "corrupt.jpg", th[1]), (rgb[1], bad / "missing.png"), (rgb[1], th[1]),
            (rgb[2], th[2]), (rgb[2], bad / "corrupt_thermal.png")]


@pytest.fixture(scope="module")
def cal(pairs) -> Path:
    return pairs[0][0].parents[2] / "calibration.json"


@pytest.fixture(scope="module")
def ref(pairs, cal) -> list[dict | None]:
    ds = RGBTDataset(pairs, cal, distance_m=30.0)
    return [None if i in BAD else ds[i] for i in range(len(ds))]


def test_raise_is_the_default(pairs, cal):
    ds = RGBTDataset(pairs, cal, distance_m=30.0)
    assert ds.on_error == "raise" and ds.skipped_files() == [] and ds.skip_log_dir is None
    with pytest.raises(ImageReadError, match="corrupt.jpg"):
        ds[1]
    with pytest.raises(ValueError, match="on_error must be 'raise' or 'skip'"):
        RGBTDataset(pairs, cal, on_error="ignore")


def test_skip_serves_the_next_readable_sample_and_lists_the_bad_files(pairs, cal, ref):
    ds = RGBTDataset(pairs, cal, distance_m=30.0, on_error="skip")
    with pytest.warns(UserWarning) as caught:
        got = [ds[i] for i in range(len(ds))]
    assert len(ds) == len(pairs) == 6
    assert [s["meta"]["index"] for s in got] == list(range(6))  # the requested index
    assert [s["meta"]["source_index"] for s in got] == SOURCE
    for s, j in zip(got, SOURCE, strict=True):
        assert torch.equal(s["image"], ref[j]["image"]) and s["meta"]["rgb_path"] == ref[j]["meta"]["rgb_path"]
    msgs = [str(w.message) for w in caught]
    assert len(msgs) == 3  # each bad file once per process
    for (i, name), msg in zip(BAD.items(), msgs, strict=True):
        assert msg.startswith(f"skipping sample {i} (on_error='skip'): ") and name in msg
    skipped = ds.skipped_files()
    assert [(r["index"], Path(r["path"]).name) for r in skipped] == list(BAD.items())
    assert all(Path(r["path"]).name in r["reason"] for r in skipped)
    assert "cannot decode JPEG" in skipped[0]["reason"] and skipped[0]["rgb"] == str(pairs[1][0])
    # again (a second epoch): the same samples, nothing new logged or listed
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [ds[i]["meta"]["source_index"] for i in range(6)] == SOURCE
        assert ds[-1]["meta"]["index"] == 5 and ds[-1]["meta"]["source_index"] == 0
    assert ds.skipped_files() == skipped


def test_replacement_keeps_the_requested_index_for_augmentation_seeds(pairs, cal, ref):
    aug = RGBTAugment(geometric=[K.RandomAffine(degrees=30.0, translate=(0.2, 0.2), p=1.0)], seed=0)
    ds = RGBTDataset(pairs, cal, distance_m=30.0, on_error="skip", transforms=aug)
    with pytest.warns(UserWarning):
        s1 = ds[1]
    plain = {**ref[3], "meta": {**ref[3]["meta"], "index": 1, "source_index": 3}}
    assert torch.equal(s1["image"], aug(plain)["image"])  # seeded by index 1, as a readable sample 1 would be
    as_three = aug({**ref[3], "meta": {**ref[3]["meta"], "source_index": 3}})["image"]
    assert torch.equal(ds[3]["image"], as_three) and not torch.equal(s1["image"], as_three)


@pytest.mark.parametrize("workers", [0, 2])
def test_skipped_files_are_listed_after_an_epoch_with_workers(pairs, cal, ref, tmp_path, workers):
    log = tmp_path / "skips"
    ds = RGBTDataset(pairs, cal, distance_m=30.0, on_error="skip", skip_log_dir=log if workers else None)
    # not fork: OpenCV ran in this process (helpers.WORKER_START)
    loader = DataLoader(ds, batch_size=2, num_workers=workers, timeout=300 if workers else 0,
                        multiprocessing_context=WORKER_START if workers else None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        batches = list(loader)
    assert [int(i) for b in batches for i in b["meta"]["index"]] == list(range(6))
    assert [int(i) for b in batches for i in b["meta"]["source_index"]] == SOURCE
    images = torch.cat([b["image"] for b in batches])
    assert torch.equal(images, torch.stack([ref[j]["image"] for j in SOURCE]))
    assert [(r["index"], Path(r["path"]).name) for r in ds.skipped_files()] == list(BAD.items())
    files = sorted(p.name for p in ds.skip_log_dir.glob("skipped-*.jsonl"))
    if workers:
        assert ds.skip_log_dir == log and files and not any(f.endswith(f"-{os.getpid()}.jsonl") for f in files)
    else:
        assert len(files) == 1 and files[0].endswith(f"-{os.getpid()}.jsonl")


def test_from_manifest_and_export_with_skip(pairs, cal, tmp_path):
    csv = tmp_path / "pairs.csv"
    csv.write_text("rgb,thermal\n" + "".join(f"{r},{t}\n" for r, t in pairs))
    ds = RGBTDataset.from_manifest(csv, cal, distance_m=30.0, on_error="skip")
    assert ds.on_error == "skip" and len(ds) == 6
    # the export reads every input itself: bad ones are skipped and named, never replaced
    res = export_dataset(ds, tmp_path / "out", progress=False)
    assert res.exit_code == 3 and res.samples_written == 3 and sorted(s["index"] for s in res.skipped) == [1, 2, 5]
    m = read_manifest(tmp_path / "out")
    assert [Path(s["path"]).name for s in m["skipped"]] == list(BAD.values())
    assert ds.skipped_files() == []  # the export did not go through the skip rule
    bad_only = RGBTDataset([pairs[1], pairs[2]], cal, on_error="skip")
    with pytest.warns(UserWarning), pytest.raises(DatasetError, match="none of the 2 samples can be read"):
        bad_only[0]


def test_default_log_folder_belongs_to_the_dataset(pairs, cal):
    ds = RGBTDataset(pairs, cal, distance_m=30.0, on_error="skip")
    folder = ds.skip_log_dir
    with pytest.warns(UserWarning):
        ds[5]
    copy = pickle.loads(pickle.dumps(ds))  # what a worker gets: the same folder, and it never removes it
    assert copy.skip_log_dir == folder and copy.skipped_files() == ds.skipped_files()
    del copy
    gc.collect()
    assert folder.is_dir()
    del ds
    gc.collect()
    assert not folder.exists()
