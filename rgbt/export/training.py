"""Training from shards on N nodes x M workers: a WebDataset pipeline yielding ``RGBTDataset``'s samples.

::

    from torch.utils.data import DataLoader
    from rgbt.export import shard_pipeline
    from rgbt.utils.loader import pass_through

    pipe = shard_pipeline("out", shuffle=1000, resampled=True, epoch_length=10_000, batch_size=8)
    loader = DataLoader(pipe, batch_size=None, num_workers=4)
    for batch in loader:                      # the same dicts as a DataLoader over RGBTDataset
        batch["image"], batch["valid"], batch.get("mask"), batch["meta"]

Without ``resampled`` every shard is read once per epoch: ``split_by_node`` gives each rank of
``torch.distributed`` (RANK / WORLD_SIZE) its own shards and ``split_by_worker`` each DataLoader worker
its own, so an epoch sees each sample once across all nodes and workers; that needs at least N x M
shards, and the nodes see different numbers of samples when shards do not divide evenly. With
``resampled=True`` each worker draws shards at random (with replacement, seeded per node and worker) and
``epoch_length`` samples make an epoch: every node sees the same number of samples, however many shards
there are (``with_epoch``), which is what DDP's lock-step training wants.

Decoding is ``decode_sample`` (``allow_pickle=False``, the shards' own scale), so nothing in a shard runs
code. The pipeline is an ``IterableDataset``; put it in a ``DataLoader`` with ``batch_size=None`` when
it batches itself (``batch_size=``), or let the DataLoader batch samples.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

from rgbt.errors import ExportError
from rgbt.export.reader import decode_sample, shard_paths
from rgbt.export.store import _Store
from rgbt.export.urls import is_url
from rgbt.utils import optional_import

__all__ = ["shard_pipeline", "shard_urls", "to_training_sample"]


def shard_urls(source: str | Path | Iterable[str | Path]) -> list[str] | str:
    """What ``shard_pipeline`` reads: an export folder's shards (a path or a URL: the shards its manifest lists),
    a brace pattern or shard URL as given, or a list."""
    if isinstance(source, str) and is_url(source) and "{" not in source and not source.endswith(".tar"):
        manifest = _Store(source).read_json("manifest.json")  # an export folder URL: the shards its manifest lists
        if manifest is None:
            raise ExportError(f"{source}: no readable manifest.json there; give the shards' URLs or a brace pattern")
        return [f"{source.rstrip('/')}/{s['name']}" for s in manifest.get("shards", [])]
    if isinstance(source, str) and (is_url(source) or "{" in source):
        return source  # "s3://b/out/shard-{000000..000099}.tar": webdataset expands and opens it
    if isinstance(source, (str, Path)):
        return [str(p) for p in shard_paths(source)]
    return [str(s) for s in source]


def to_training_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """A decoded shard sample as ``RGBTDataset`` gives it: ``image``, ``valid``, ``mask`` (with masks), ``meta``.

    (In ``shard_pipeline`` webdataset's ``map`` stage puts ``"__key__"`` back on each sample; it collates
    as a list of strings and training loops ignore it.)
    """
    return {k: v for k, v in sample.items() if not k.startswith("__")}


def _decode(sample: dict[str, Any]) -> dict[str, Any]:
    return to_training_sample(decode_sample(sample))


# schemes webdataset opens itself (gopen); any other URL (s3://, gs://, az://, memory://, ...) opens through fsspec
_GOPEN_SCHEMES = ("file", "pipe", "http", "https")


def _open_streams(urls: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
    """webdataset's ``url_opener``, with fsspec for object-store URLs (its backend, e.g. s3fs or gcsfs, installed)."""
    wds = optional_import("webdataset", "shard_pipeline reads shards")
    for item in urls:
        url = str(item["url"])
        scheme = url.split("://", 1)[0] if is_url(url) else "file"
        if scheme in _GOPEN_SCHEMES:
            yield from wds.tariterators.url_opener([item], handler=wds.reraise_exception)
            continue
        fsspec = optional_import("fsspec", f"shard_pipeline opens {scheme}:// URLs")
        with fsspec.open(url, "rb") as stream:
            yield {**item, "stream": stream}  # read to its end by the tar expander before the next one opens


def shard_pipeline(source: str | Path | Iterable[str | Path], *, shuffle: int = 1000, resampled: bool = False,
                   epoch_length: int | None = None, seed: int = 0, batch_size: int | None = None,
                   split_by_node: bool = True, split_by_worker: bool = True, transforms: Any = None) -> Any:
    """A ``webdataset.DataPipeline`` over rgbt shards yielding ``RGBTDataset``-style sample dicts.

    Args:
        source: an export folder, a list of shard paths or URLs, or a brace pattern
            (``"s3://bucket/out/shard-{000000..000099}.tar"``): ``file``, ``pipe:``, ``http(s)`` open as
            webdataset opens them, any other scheme through fsspec (``pip install 'rgbt[fsspec]'`` and
            its backend: ``s3fs``, ``gcsfs``, ``adlfs``).
        shuffle: size of the sample shuffle buffer (0: no shuffling; shards are shuffled too then).
        resampled: draw shards at random with replacement (an endless stream; set ``epoch_length``).
        epoch_length: samples per epoch *per DataLoader worker process* (``with_epoch``); with
            ``batch_size``, batches per worker.
        seed: seed of the shard and sample shuffling (the same seed gives the same order).
        batch_size: batch in the pipeline (``DataLoader(pipe, batch_size=None)`` then).
        split_by_node, split_by_worker: give each ``torch.distributed`` rank / each DataLoader worker its
            own shards (ignored with ``resampled``, where every worker draws its own).
        transforms: a callable on each sample dict (``rgbt.transforms.RGBTAugment``), applied after decoding.

    Raises:
        MissingDependencyError: webdataset is not installed (``pip install 'rgbt[webdataset]'``).
    """
    wds = optional_import("webdataset", "shard_pipeline reads shards",
                          hint=", or read them with rgbt.export.iter_shards")
    urls = shard_urls(source)
    if resampled:
        stages: list[Any] = [wds.ResampledShards(urls, seed=seed, deterministic=True)]
    else:
        stages = [wds.SimpleShardList(urls)]
        if shuffle:
            stages.append(wds.detshuffle(max(1, min(shuffle, 100)), seed=seed))  # shard order: same on every node
        if split_by_node:
            stages.append(wds.split_by_node)
        if split_by_worker:
            stages.append(wds.split_by_worker)
    stages += [_open_streams, partial(wds.tariterators.tar_file_expander, handler=wds.reraise_exception),
               partial(wds.tariterators.group_by_keys, handler=wds.reraise_exception)]
    if shuffle:
        stages.append(wds.shuffle(shuffle, seed=seed))
    stages.append(wds.map(_decode))
    if transforms is not None:
        stages.append(wds.map(transforms))
    if batch_size is not None:
        stages.append(wds.batched(batch_size, partial=False))
    pipe = wds.DataPipeline(*stages)
    if epoch_length is not None:
        pipe = pipe.with_epoch(epoch_length)
    return pipe
