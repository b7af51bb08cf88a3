"""Crafted shards: a pickle in an array member never runs, with any reader (rgbt's, webdataset's, tarfile + numpy).

Each crafted payload would create a marker file when unpickled; every reader must refuse (or ignore) the
member and leave no marker. ``ray.data.read_webdataset`` is tested the same way in test_export_ray.py.
"""

from __future__ import annotations

import io
import tarfile

import numpy as np
import pytest
from helpers import crafted_shard, export_source

from rgbt.errors import ShardError
from rgbt.export import decode_sample, export_dataset, iter_shards, load_shard, shard_pipeline


@pytest.mark.parametrize("kind", ["npy", "pth"])
def test_rgbt_readers_refuse_the_payload(tmp_path, kind):
    marker = tmp_path / "ran"
    tar = crafted_shard(tmp_path / "evil.tar", marker, kind)
    want = "refuses to unpickle it" if kind == "npy" else "refuses to unpickle code"
    with pytest.raises(ShardError, match=rf"evil\.tar: member 'x\.(rgb\.npy|image\.pth)': {want}"):
        load_shard(tar)
    with pytest.raises(ShardError):
        list(iter_shards([tar]))
    with pytest.raises(ShardError):
        list(shard_pipeline([str(tar)], shuffle=0))  # the training pipeline decodes with decode_sample too
    raw = load_shard(tar, decode=False)[0]  # raw bytes: nothing is unpickled
    with pytest.raises(ShardError):
        decode_sample(raw)
    assert not marker.exists()


def test_webdataset_default_decode_refuses_a_pickled_npy(tmp_path):
    import webdataset as wds

    marker = tmp_path / "ran"
    tar = crafted_shard(tmp_path / "evil.tar", marker, "npy")
    with pytest.raises(wds.autodecode.DecodingError) as e:
        list(wds.WebDataset(str(tar), shardshuffle=False).decode())
    assert isinstance(e.value.__cause__, ValueError) and "allow_pickle" in str(e.value.__cause__)
    with pytest.raises(ShardError):  # its raw samples through rgbt's decoder
        list(wds.WebDataset(str(tar), shardshuffle=False).map(decode_sample))
    assert not marker.exists()


def test_plain_tarfile_and_numpy_refuse_a_pickled_npy(tmp_path):
    marker = tmp_path / "ran"
    tar = crafted_shard(tmp_path / "evil.tar", marker, "npy")
    with tarfile.open(tar) as t:
        data = t.extractfile("x.rgb.npy").read()
    with pytest.raises(ValueError, match="allow_pickle"):
        np.load(io.BytesIO(data), allow_pickle=False)
    assert not marker.exists()
    np.load(io.BytesIO(data), allow_pickle=True)  # the control: the payload is live once pickles are allowed
    assert marker.exists()


def test_real_shards_open_with_every_reader_without_pickles(data, tmp_path):
    """rgbt's own shards hold no pickle at all: webdataset's default decode() and numpy read them as they are."""
    import webdataset as wds

    export_dataset(export_source(data), tmp_path / "out", progress=False)
    url = str(tmp_path / "out/shard-000000.tar")
    with tarfile.open(url) as t:
        names = t.getnames()
        for n in names:
            if n.endswith(".npy"):
                assert np.load(io.BytesIO(t.extractfile(n).read()), allow_pickle=False).dtype.kind in "uf"
    assert not any(n.endswith((".pth", ".pkl", ".pickle", ".pyd")) for n in names)
    decoded = list(wds.WebDataset(url, shardshuffle=False).decode())
    assert len(decoded) == 3 and decoded[0]["rgb.npy"].dtype == np.uint8
    assert decode_sample(decoded[0])["image"].shape == (4, 128, 160)
