"""The folder layouts RGB-T segmentation repos read: MFNet / RTFNet and CMX / Sigma.

``mfnet`` (MFNet's and RTFNet's ``MF_dataset``: ``{split}.txt`` of names, ``images/NAME.png`` read with PIL
as (H, W, 4) and divided by 255, ``labels/NAME.png`` class ids)::

    OUT/images/NAME.png    8-bit, 4 channels: R, G, B, T (T in the alpha channel)
    OUT/labels/NAME.png    class ids (8-bit; 16-bit when a label exceeds 255), ignore_index where not valid
    OUT/valid/NAME.png     255 where both cameras see the pixel
    OUT/train.txt, val.txt, test.txt    one NAME per line

``cmx`` (CMX's and Sigma's ``RGBXDataset``: ``rgb_root`` / ``x_root`` / ``gt_root`` + ``NAME.png``, read
with OpenCV; ``train_source`` / ``eval_source`` lists)::

    OUT/RGB/NAME.png       8-bit colour
    OUT/ModalX/NAME.png    8-bit single channel: the thermal channel (``x_is_single_channel = True``)
    OUT/Label/NAME.png     class ids as stored (``gt_transform = False``), ignore_index where not valid
    OUT/Valid/NAME.png     255 where both cameras see the pixel
    OUT/train.txt, test.txt (and val.txt when the split has one)

Both write ``OUT/layout.json`` (the format, the split and its seed, how values were scaled, skipped inputs).
Values are the ``RGBTDataset`` tensor's at 8 bits: ``round(255 x)`` for R, G, B and for T (its
dataset scaling, ``meta["thermal_range"]``, clipped to [0, 1]); these repos read 8-bit images.

Splits are deterministic: the samples are shuffled by ``seed`` (``numpy.random.default_rng``) and cut by
the fractions (largest remainder), each list sorted by name. An input that cannot be read is skipped,
named in ``layout.json``, and left out of its list.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from rgbt.errors import ExportError
from rgbt.export.encode import _encode_mask, _png
from rgbt.export.inputs import _describe_inputs, _strict
from rgbt.export.plan import _dumps
from rgbt.export.urls import local_path
from rgbt.utils import atomic_write_bytes, jsonable

__all__ = ["LAYOUTS", "LayoutResult", "assign_splits", "export_layout", "parse_split"]

LAYOUTS = ("webdataset", "mfnet", "cmx")
DEFAULT_SPLITS = {"mfnet": {"train": 0.8, "val": 0.1, "test": 0.1}, "cmx": {"train": 0.9, "test": 0.1}}
_FOLDERS = {"mfnet": {"image": "images", "label": "labels", "valid": "valid"},
            "cmx": {"rgb": "RGB", "x": "ModalX", "label": "Label", "valid": "Valid"}}


@dataclass
class LayoutResult:
    """What ``export_layout`` wrote. ``splits``: list name -> sample names; ``exit_code`` 3 when inputs were skipped."""

    out_dir: Path
    format: str
    samples_written: int = 0
    splits: dict[str, list[str]] = field(default_factory=dict)
    skipped: list[dict[str, Any]] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        return 3 if self.skipped else 0


def parse_split(text: str) -> dict[str, float]:
    """``"train=0.8,val=0.1,test=0.1"`` -> ``{"train": 0.8, "val": 0.1, "test": 0.1}`` (fractions summing to 1)."""
    split: dict[str, float] = {}
    for part in str(text).split(","):
        name, sep, value = part.strip().partition("=")
        try:
            fraction = float(value)
        except ValueError:
            fraction = -1.0
        if not sep or not name.strip() or not 0 <= fraction <= 1 or name.strip() in split:
            raise ExportError(f"--split {text!r}: give NAME=FRACTION pairs such as train=0.8,val=0.1,test=0.1")
        split[name.strip()] = fraction
    if abs(sum(split.values()) - 1.0) > 1e-6:
        raise ExportError(f"--split {text!r}: the fractions add up to {sum(split.values()):g}, not 1")
    return split


def assign_splits(names: Sequence[str], split: dict[str, float], seed: int = 0) -> dict[str, list[str]]:
    """Deterministic lists: ``names`` shuffled by ``seed`` and cut by the fractions; each list sorted."""
    n = len(names)
    exact = [f * n for f in split.values()]
    counts = [int(np.floor(x)) for x in exact]
    by_remainder = sorted(range(len(exact)), key=lambda j: (-(exact[j] - counts[j]), j))
    for j in by_remainder[: n - sum(counts)]:
        counts[j] += 1
    order = np.random.default_rng(seed).permutation(n)
    out, start = {}, 0
    for name, c in zip(split, counts, strict=True):
        out[name] = sorted(names[i] for i in order[start:start + c])
        start += c
    return out


def _u8(x: torch.Tensor) -> np.ndarray:
    """Values in [0, 1] (clipped) as ``round(255 x)`` uint8."""
    return (x.detach().to("cpu", torch.float32).clamp(0, 1) * 255.0).round_().to(torch.uint8).numpy()


def _sample_files(sample: dict[str, Any], fmt: str) -> dict[str, bytes]:
    """The files of one sample by layout folder key (``"image"``, ``"label"``, ...)."""
    image = sample["image"]
    rgb = np.ascontiguousarray(_u8(image[:3]).transpose(1, 2, 0))
    t = _u8(image[3])
    bgr = rgb[..., ::-1]
    files: dict[str, bytes] = {}
    if fmt == "mfnet":
        files["image"] = _png(np.ascontiguousarray(np.dstack([bgr, t])), "4-channel image")  # OpenCV: B, G, R, A
    else:
        files["rgb"] = _png(np.ascontiguousarray(bgr), "RGB image")
        files["x"] = _png(t, "thermal image")
    if sample.get("mask") is not None:
        files["label"] = _encode_mask(sample["mask"])
    if sample.get("valid") is not None:
        files["valid"] = _png(sample["valid"].reshape(t.shape).numpy().astype(np.uint8) * 255, "valid mask")
    return files


def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ExportError(f"{out}: is not empty; choose another output folder, or pass --overwrite to replace "
                              "what it holds")
        for f in out.iterdir():
            if f.is_dir():
                shutil.rmtree(f)
            else:
                with contextlib.suppress(FileNotFoundError):
                    f.unlink()


def export_layout(dataset: Any, out_dir: str | Path, *, format: str = "mfnet", split: dict[str, float] | None = None,
                  seed: int = 0, overwrite: bool = False, skipped_inputs: Sequence[dict[str, Any]] = (),
                  progress: bool = True) -> LayoutResult:
    """Write ``dataset``'s samples in the ``mfnet`` or ``cmx`` folder layout (see this module).

    Args:
        dataset: a map-style dataset of sample dicts (``RGBTDataset``).
        out_dir: the folder (created; a path or ``file://`` URL); one that is not empty needs ``overwrite``.
        format: ``"mfnet"`` (MFNet, RTFNet) or ``"cmx"`` (CMX, Sigma).
        split: list name -> fraction (default ``train=0.8,val=0.1,test=0.1`` for mfnet, ``train=0.9,
            test=0.1`` for cmx).
        seed: seed of the split assignment.
        skipped_inputs: inputs left out before the dataset was built, recorded in ``layout.json``.

    Raises:
        ExportError: an unknown format or split, or a folder that is not empty without ``overwrite``.
    """
    if format not in _FOLDERS:
        raise ExportError(f"format must be one of {', '.join(_FOLDERS)}, got {format!r}")
    split = dict(split or DEFAULT_SPLITS[format])
    out = local_path(out_dir, "the layout folder")
    _check_out(out, overwrite)
    dataset = _strict(dataset)
    inputs = _describe_inputs(dataset)
    lists = assign_splits([r["key"] for r in inputs], split, seed)
    result = LayoutResult(out, format, skipped=[dict(s) for s in skipped_inputs])
    bad: set[str] = set()
    for i in tqdm(range(len(inputs)), desc=f"{format} {out.name}", unit="sample", disable=not progress):
        key = inputs[i]["key"]
        try:
            sample = dataset[i]
        except (OSError, ValueError) as e:
            files = {x: inputs[i][x] for x in ("rgb", "thermal", "mask") if x in inputs[i]}
            result.skipped.append({**files, "index": i, "reason": str(e) or type(e).__name__, "stage": "read"})
            bad.add(key)
            continue
        for what, data in _sample_files(sample, format).items():
            atomic_write_bytes(out / _FOLDERS[format][what] / f"{key}.png", data, fsync=False)
        result.samples_written += 1
    result.splits = {name: [k for k in keys if k not in bad] for name, keys in lists.items()}
    for name, keys in result.splits.items():
        atomic_write_bytes(out / f"{name}.txt", "".join(f"{k}\n" for k in keys).encode(), fsync=False)
    info = {"format": format, "split": split, "seed": seed, "folders": _FOLDERS[format],
            "values": "8-bit round(255 x) of the RGBTDataset tensor: R, G, B, and T clipped to [0, 1]",
            "ignore_index": getattr(dataset, "ignore_index", None),
            "thermal_range": getattr(dataset, "thermal_range", None),
            "counts": {name: len(keys) for name, keys in result.splits.items()},
            "skipped": result.skipped}
    atomic_write_bytes(out / "layout.json", _dumps(jsonable(info)), fsync=True)
    return result
