"""Per-channel statistics of a dataset's images (over valid pixels), for ``rgbt.transforms.Normalize``."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from rgbt.errors import DatasetError
from rgbt.utils import pass_through, read_json_file

__all__ = ["CHANNELS", "ChannelStats", "compute_channel_stats"]

CHANNELS = ("R", "G", "B", "T")


@dataclass(frozen=True)
class ChannelStats:
    """Per-channel mean and standard deviation (over valid pixels) of a dataset's images."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    pixels: int = 0
    samples: int = 0
    channels: tuple[str, ...] = field(default=CHANNELS)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": list(self.mean), "std": list(self.std), "pixels": self.pixels, "samples": self.samples,
                "channels": list(self.channels)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ChannelStats:
        return cls(tuple(float(v) for v in d["mean"]), tuple(float(v) for v in d["std"]), int(d.get("pixels", 0)),
                   int(d.get("samples", 0)), tuple(d.get("channels", CHANNELS[:len(d["mean"])])))

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2))
        return p

    @classmethod
    def load(cls, path: str | Path) -> ChannelStats:
        p = Path(path)
        d = read_json_file(p, "channel statistics", error=DatasetError)
        try:
            return cls.from_dict(d)
        except (ValueError, KeyError, TypeError) as e:
            raise DatasetError(f"{p}: not a channel statistics file ({e})") from None


def compute_channel_stats(dataset: Any, *, max_samples: int | None = None, valid_only: bool = True,
                          num_workers: int = 0, progress: bool | None = None,
                          mp_context: str | None = "spawn") -> ChannelStats:
    """Mean and std per channel of ``dataset[i]["image"]``, over its valid pixels.

    Use the dataset without augmentation (``transforms=None``). Samples are combined with Chan's
    parallel update in float64, so the result does not depend on the order or on ``num_workers``.

    Args:
        dataset: a map-style dataset of sample dicts (``RGBTDataset``).
        max_samples: use this many samples, evenly spaced over the dataset (None: all).
        valid_only: count only pixels where ``sample["valid"]`` is True.
        num_workers: DataLoader workers reading the samples.
        progress: show a tqdm bar (samples done, rate, time left) on stderr; None (default): when stderr is a
            terminal; True: always; False: never.
        mp_context: how workers start (``"spawn"``: clean processes, safe after OpenCV ran in this
            one; None: the DataLoader default, fork on Linux).
    """
    n = len(dataset)
    if n == 0:
        raise DatasetError("cannot compute channel statistics of an empty dataset")
    if max_samples is not None and max_samples < n:
        indices = sorted({int(round(v)) for v in np.linspace(0, n - 1, max(int(max_samples), 1))})
    else:
        indices = list(range(n))
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, sampler=indices, num_workers=num_workers,
                                         collate_fn=pass_through,
                                         multiprocessing_context=mp_context if num_workers > 0 else None)
    count = 0
    mean: torch.Tensor | None = None
    m2: torch.Tensor | None = None
    bar = tqdm(loader, total=len(indices), desc="channel statistics", unit="sample",
               disable=None if progress is None else not progress)
    for sample in bar:
        img = sample["image"].detach().to("cpu", torch.float64)
        x = img.reshape(img.shape[0], -1)
        if valid_only and sample.get("valid") is not None:
            x = x[:, sample["valid"].reshape(-1).to("cpu", torch.bool)]
        k = x.shape[1]
        if k == 0:
            continue
        mu = x.mean(dim=1)
        sq = ((x - mu[:, None]) ** 2).sum(dim=1)
        if mean is None or m2 is None:
            mean, m2, count = mu, sq, k
            continue
        delta = mu - mean
        total = count + k
        mean = mean + delta * (k / total)
        m2 = m2 + sq + delta**2 * (count * k / total)
        count = total
    if mean is None or m2 is None:
        raise DatasetError("no valid pixels in the samples used for channel statistics")
    std = torch.sqrt(m2 / count)
    channels = CHANNELS if mean.numel() == 4 else tuple(f"C{i}" for i in range(mean.numel()))
    return ChannelStats(tuple(mean.tolist()), tuple(std.tolist()), int(count), len(indices), channels)
