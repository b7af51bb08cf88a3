"""Writing shards: worker processes write the same bytes; settings that cannot be stored are refused first."""

from __future__ import annotations

import pytest
from helpers import export_source, shard_shas

from rgbt.export import ExportError, export_dataset


def test_workers_write_the_same_shards(data, tmp_path):
    ds = export_source(data)
    export_dataset(ds, tmp_path / "serial", samples_per_shard=2, progress=False)
    export_dataset(ds, tmp_path / "workers", samples_per_shard=2, workers=2, progress=False)
    assert shard_shas(tmp_path / "serial") == shard_shas(tmp_path / "workers")


def test_negative_ignore_index_is_refused_before_writing(data, tmp_path):
    ds = export_source(data, masks_dir=data / "clean/masks", ignore_index=-100)
    with pytest.raises(ExportError, match="ignore_index -100"):
        export_dataset(ds, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
