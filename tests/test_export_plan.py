"""Splitting an export into independent jobs (``shards_of_job``), the same shards as one job."""

from __future__ import annotations

import pytest
from helpers import export_source, shard_shas

from rgbt.export import ExportError, export_dataset, read_manifest, shards_of_job


def test_split_into_independent_jobs(data, tmp_path):
    ds = export_source(data)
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
    assert shard_shas(split) == shard_shas(single)
    assert read_manifest(split)["samples"] == read_manifest(single)["samples"]

