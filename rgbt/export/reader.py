"""Reading an export back: shard paths, samples from plain ``tarfile`` or webdataset's raw samples."""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.export.manifest import read_export_manifest
from rgbt.export.plan import _SHARD_RE

__all__ = ["decode_sample", "iter_shards", "load_shard", "shard_paths"]


def shard_paths(source: str | Path | Iterable[str | Path]) -> list[Path]:
    """Tar shards of an export folder (those its manifest lists, else ``shard-*.tar``), a tar, or a list."""
    if isinstance(source, (str, Path)):
        p = Path(source)
        if p.is_dir():
            if (p / "manifest.json").exists():
                return [p / s["name"] for s in read_export_manifest(p)["shards"]]
            return sorted(f for f in p.iterdir() if _SHARD_RE.match(f.name) and f.suffix == ".tar")
        return [p]
    return [Path(s) for s in source]


def _decode_png(data: bytes, what: str) -> np.ndarray:
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f"cannot decode {what} PNG")
    return arr


def decode_sample(files: dict[str, Any]) -> dict[str, Any]:
    """One exported sample from its raw files (``{"image.pth": bytes, "json": bytes, ...}``).

    Works on what plain ``tarfile`` reading gives and on ``webdataset``'s raw samples
    (``wds.WebDataset(urls).map(decode_sample)``). Returns a sample like ``RGBTDataset``'s:
    ``"image"`` float32 (C, H, W), ``"valid"`` bool (1, H, W), ``"mask"`` int64 (H, W) when exported,
    ``"meta"`` dict; ``"__key__"`` (and ``"__url__"``) pass through.
    """
    out: dict[str, Any] = {k: v for k, v in files.items() if k.startswith("__")}
    raw = files.get("image.pth")
    if raw is None:
        raise ValueError(f"sample {files.get('__key__')!r} has no image.pth")
    image = raw if isinstance(raw, torch.Tensor) else torch.load(io.BytesIO(raw), map_location="cpu",
                                                                 weights_only=True)
    if isinstance(image, dict):
        image = image["image"]
    out["image"] = image.to(torch.float32)
    if files.get("valid.png") is not None:
        v = _decode_png(files["valid.png"], "valid")
        out["valid"] = torch.from_numpy(v > 0)[None]
    if files.get("mask.png") is not None:
        out["mask"] = torch.from_numpy(_decode_png(files["mask.png"], "mask").astype(np.int64))
    meta = files.get("json")
    out["meta"] = meta if isinstance(meta, dict) else (json.loads(meta) if meta is not None else {})
    return out


def iter_shards(source: str | Path | Iterable[str | Path], *, decode: bool = True) -> Iterator[dict[str, Any]]:
    """Samples of tar shards, read with plain ``tarfile`` (no webdataset needed).

    Args:
        source: an export folder, one tar, or a list of tars.
        decode: decode each sample (``decode_sample``); False yields the raw ``{ext: bytes}`` files.
    """
    for path in shard_paths(source):
        current: dict[str, Any] = {}
        with tarfile.open(path, "r:") as tar:
            for member in tar:
                if not member.isfile():
                    continue
                base = member.name.rsplit("/", 1)[-1]
                key, _, ext = base.partition(".")
                if current and current["__key__"] != key:
                    yield decode_sample(current) if decode else current
                    current = {}
                if not current:
                    current = {"__key__": key, "__url__": str(path)}
                f = tar.extractfile(member)
                current[ext] = f.read() if f is not None else b""
        if current:
            yield decode_sample(current) if decode else current


def load_shard(path: str | Path, *, decode: bool = True) -> list[dict[str, Any]]:
    """All samples of one tar shard (``iter_shards`` of it)."""
    return list(iter_shards([Path(path)], decode=decode))
