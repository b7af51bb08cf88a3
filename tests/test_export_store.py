"""Exports into an fsspec folder (``rgbt.export.store``): fsspec's in-memory file system stands in for S3 / GCS.

The same shards as a local export, the same refusals (another export, finished shards without --resume),
resume keeping finished shards, and ``shard_pipeline`` reading the folder by its URL.
"""

from __future__ import annotations

import pytest
from helpers import export_source, shard_shas, six_samples

from rgbt.errors import ExportError
from rgbt.export import export_dataset, shard_pipeline

fsspec = pytest.importorskip("fsspec", reason="fsspec is not installed (pip install 'rgbt[fsspec]')")


@pytest.fixture
def bucket():
    fs = fsspec.filesystem("memory")
    yield fs
    if fs.exists("/bucket"):
        fs.rm("/bucket", recursive=True)


def _shas(fs, prefix: str) -> dict[str, str]:
    import hashlib

    return {p.rsplit("/", 1)[-1]: hashlib.sha256(fs.cat_file(p)).hexdigest()
            for p in sorted(fs.ls(prefix, detail=False)) if p.endswith(".tar")}


def test_export_to_an_fsspec_url_writes_the_local_shards(data, bucket, tmp_path):
    ds = six_samples(data)
    export_dataset(ds, tmp_path / "local", samples_per_shard=2, progress=False)
    res = export_dataset(ds, "memory://bucket/out", samples_per_shard=2, progress=False)
    assert res.complete and res.samples_written == 6 and res.out_dir == "memory://bucket/out"
    assert _shas(bucket, "/bucket/out") == shard_shas(tmp_path / "local")
    names = set(bucket.ls("/bucket/out", detail=False))
    assert {"/bucket/out/manifest.json", "/bucket/out/calibration.json"} <= names
    assert any("no job lock" in n for n in res.notes)
    got = list(shard_pipeline("memory://bucket/out", shuffle=0))
    assert sorted(s["meta"]["index"] for s in got) == list(range(6))


def test_store_keeps_finished_shards_and_refuses_what_it_must(data, bucket):
    ds = six_samples(data)
    export_dataset(ds, "memory://bucket/out", samples_per_shard=2, progress=False)
    with pytest.raises(ExportError, match="already holds 3 finished shard"):
        export_dataset(ds, "memory://bucket/out", samples_per_shard=2, progress=False)
    bucket.rm_file("/bucket/out/shard-000001.tar")  # lost: written again on resume
    bucket.pipe_file("/bucket/out/shard-000002.tar", b"x" * bucket.info("/bucket/out/shard-000002.tar")["size"])
    res = export_dataset(ds, "memory://bucket/out", samples_per_shard=2, resume=True, progress=False)
    assert res.shards_resumed == ["shard-000000.tar"] and res.shards_written == ["shard-000001.tar", "shard-000002.tar"]
    assert any("differs from its record" in n for n in res.notes) and res.complete
    with pytest.raises(ExportError, match="holds an export of other inputs or settings"):
        export_dataset(export_source(data), "memory://bucket/out", progress=False)
    res = export_dataset(export_source(data), "memory://bucket/out", overwrite=True, progress=False)
    assert res.complete and sorted(p.rsplit("/", 1)[-1] for p in bucket.ls("/bucket/out", detail=False)
                                   if p.endswith(".tar")) == ["shard-000000.tar"]


def test_unknown_protocol_is_a_named_error(data):
    with pytest.raises(ExportError, match="nosuch://b/out: cannot open it with fsspec"):
        export_dataset(export_source(data), "nosuch://b/out", progress=False)


def test_cli_out_as_an_fsspec_url(data, bucket, capsys):
    from rgbt.cli import main

    rc = main(["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--calibration",
               str(data / "calibration.json"), "--distance-m", "30", "--out", "memory://bucket/cli", "--quiet"])
    assert rc == 0 and "memory://bucket/cli: wrote 3 sample(s) in 1 shard(s)" in capsys.readouterr().out
    assert bucket.exists("/bucket/cli/manifest.json")
