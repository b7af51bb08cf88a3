"""The Ray engine in an in-process Ray (``ray.init(num_cpus=2)``): the local engine's bytes, a killed worker's
task retried, ``ray.data.read_webdataset`` reading the shards (and refusing crafted pickles).

A small export (6 samples, 3 shards, 160x128) keeps it kind to a 2-core machine. The cluster tests (a head
and a worker node started with ``ray start``) are in test_export_ray_cluster.py.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import (
    KillOnceDataset,
    crafted_shard,
    export_source,
    hidden_files,
    shard_shas,
    six_samples,
)

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'rgbt[ray]')")

from rgbt.export import decode_sample, export_dataset, read_export_manifest, shard_paths  # noqa: E402
from rgbt.export.distributed import MAX_RETRIES  # noqa: E402

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def local_reference(data, tmp_path_factory) -> Path:
    """The six samples exported by the local engine (3 shards of 2)."""
    out = tmp_path_factory.mktemp("local") / "out"
    export_dataset(six_samples(data), out, samples_per_shard=2, progress=False)
    return out


@pytest.fixture(scope="module")
def ray_local():
    """An in-process Ray with 2 CPUs; its workers import this checkout's rgbt and the tests' helpers."""
    path = os.pathsep.join([str(TESTS.parent), str(TESTS), os.environ.get("PYTHONPATH", "")])
    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    yield
    ray.shutdown()


def test_ray_engine_writes_the_local_engines_shards(data, local_reference, ray_local, tmp_path):
    res = export_dataset(six_samples(data), tmp_path / "out", samples_per_shard=2, engine="ray", progress=False)
    assert res.shards_written == ["shard-000000.tar", "shard-000001.tar", "shard-000002.tar"]
    assert res.samples_written == 6 and res.exit_code == 0 and res.complete
    assert shard_shas(tmp_path / "out") == shard_shas(local_reference) and len(shard_shas(local_reference)) == 3
    a, b = read_export_manifest(tmp_path / "out"), read_export_manifest(local_reference)
    assert a["plan_hash"] == b["plan_hash"] and a["shards"] == b["shards"] and a["samples"] == b["samples"]
    assert ray.is_initialized()  # a Ray the caller started is left running


def test_ray_engine_names_skipped_inputs_as_the_local_engine_does(data, ray_local, tmp_path):
    ds = export_source(data, "dirty")  # a truncated JPEG (read stage) and an RGB without a twin (pairing)
    skipped = [{"path": str(p), "reason": "no twin", "stage": "pairing"} for p in ds.unpaired_rgb]
    a = export_dataset(ds, tmp_path / "local", samples_per_shard=2, skipped_inputs=skipped, progress=False)
    b = export_dataset(ds, tmp_path / "ray", samples_per_shard=2, skipped_inputs=skipped, progress=False, engine="ray")
    assert a.exit_code == b.exit_code == 3 and a.skipped == b.skipped and len(b.skipped) == 2
    ma, mb = read_export_manifest(tmp_path / "local"), read_export_manifest(tmp_path / "ray")
    assert ma["skipped"] == mb["skipped"] and {s["stage"] for s in mb["skipped"]} == {"read", "pairing"}
    assert shard_shas(tmp_path / "local") == shard_shas(tmp_path / "ray")


def test_ray_engine_scores_and_leaves_out_as_the_local_engine_does(data, ray_local, tmp_path):
    ds = six_samples(data)
    for name, engine in (("local", "local"), ("ray", "ray")):
        export_dataset(ds, tmp_path / name, samples_per_shard=2, progress=False, min_score=0.5, engine=engine)
    a, b = (read_export_manifest(tmp_path / name) for name in ("local", "ray"))
    assert a["samples"] and all(isinstance(s["score"], float) for s in a["samples"])
    assert (a["samples"], a["skipped"], a["shards"], a["registration"]) == (b["samples"], b["skipped"], b["shards"],
                                                                          b["registration"])
    assert (tmp_path / "ray" / "scores.png").stat().st_size > 1000


def test_killed_worker_is_retried_nothing_lost_or_doubled(data, local_reference, ray_local, tmp_path):
    marker = tmp_path / "killed"
    ds = KillOnceDataset(six_samples(data), at=3, marker=marker)  # sample 3: the middle of shard 1
    res = export_dataset(ds, tmp_path / "out", samples_per_shard=2, engine="ray", progress=False)
    assert marker.exists() and MAX_RETRIES >= 1  # the worker did die mid-shard, and its task ran again
    assert res.samples_written == 6 and res.complete and not res.skipped
    assert shard_shas(tmp_path / "out") == shard_shas(local_reference)
    m = read_export_manifest(tmp_path / "out")
    keys = [s["key"] for s in m["samples"]]
    assert len(keys) == len(set(keys)) == 6 and m["num_skipped"] == 0
    assert not hidden_files(tmp_path / "out")  # the killed attempt's temporary file is gone


def test_ray_engine_uploads_to_an_fsspec_folder(data, local_reference, ray_local, tmp_path):
    """Each task writes its shard locally and uploads it through fsspec (its "local://" file system here, as s3fs
    or gcsfs would to a bucket): the same bytes."""
    pytest.importorskip("fsspec", reason="fsspec is not installed (pip install 'rgbt[fsspec]')")
    res = export_dataset(six_samples(data), f"local://{tmp_path}/out", samples_per_shard=2, engine="ray",
                         progress=False)
    assert res.complete and res.shards_written == ["shard-000000.tar", "shard-000001.tar", "shard-000002.tar"]
    assert shard_shas(tmp_path / "out") == shard_shas(local_reference)
    assert read_export_manifest(tmp_path / "out")["samples"] == read_export_manifest(local_reference)["samples"]


def test_ray_data_read_webdataset_yields_the_samples(data, local_reference, ray_local):
    ds = six_samples(data)
    rows = ray.data.read_webdataset(str(local_reference), file_extensions=["tar"]).take_all()
    also = ray.data.read_webdataset([str(p) for p in shard_paths(local_reference)]).count()
    assert len(rows) == also == 6
    for row in sorted(rows, key=lambda r: r["__key__"]):
        sample = decode_sample(row)
        ref = ds[sample["meta"]["index"]]
        assert float((sample["image"][:3] - ref["image"][:3]).abs().max()) <= 0.5 / 255 + 1e-6
        assert float((sample["image"][3] - ref["image"][3]).abs().max()) <= 0.5 / 255 + 1e-6  # 8-bit source
        assert bool((sample["valid"] == ref["valid"]).all())


@pytest.mark.parametrize("kind", ["npy", "pth"])
def test_ray_data_refuses_a_crafted_pickle(ray_local, tmp_path, kind):
    marker = tmp_path / "ran"
    tar = crafted_shard(tmp_path / "evil.tar", marker, kind)
    with pytest.raises(Exception) as e:  # noqa: B017 - Ray wraps the reader's ValueError in its own errors
        ray.data.read_webdataset(str(tar)).take_all()
    assert "pickle" in str(e.value).lower() or "unsafe" in str(e.value).lower() or "refusing" in str(e.value).lower()
    assert not marker.exists()
