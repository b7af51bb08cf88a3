"""One sample as the files of a WebDataset shard: ``image.pth``, ``valid.png``, ``mask.png``, ``json``.

``_Encoder`` reads and encodes samples in DataLoader workers; a sample that cannot be read comes back as
a reason, so the export skips it and names it instead of stopping.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.export.plan import _dumps

__all__: list[str] = []

_IMAGE_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def _png(arr: np.ndarray, what: str) -> bytes:
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"cannot encode the {what} as PNG")
    return buf.tobytes()


def _encode_mask(mask: torch.Tensor) -> bytes:
    """An integer (H, W) or (1, H, W) label tensor as an 8-bit PNG (16-bit when a label exceeds 255)."""
    m = mask.detach().to("cpu")
    if m.dim() == 3 and m.shape[0] == 1:
        m = m[0]
    if m.is_floating_point() or m.dim() != 2:
        raise ValueError(f"mask must be an integer (H, W) tensor, got {tuple(m.shape)} {m.dtype}")
    lo, hi = (int(m.min()), int(m.max())) if m.numel() else (0, 0)
    if lo < 0 or hi > 65535:
        raise ValueError(f"mask labels {lo}..{hi} do not fit a PNG (0..65535); use a non-negative ignore_index "
                         "such as 255")
    return _png(m.numpy().astype(np.uint8 if hi <= 255 else np.uint16), "mask")


def _encode_sample(sample: dict[str, Any], key: str, image_dtype: torch.dtype) -> dict[str, bytes]:
    """The shard files of one sample dict (``"image"`` (C, H, W), optional ``"valid"``, ``"mask"``, ``"meta"``)."""
    image = sample["image"]
    if not isinstance(image, torch.Tensor) or image.dim() != 3:
        raise ValueError(f"sample image must be a (C, H, W) tensor, got {type(image).__name__}")
    buf = io.BytesIO()
    # clone: torch.save writes the whole storage, and a view may sit on a bigger one
    torch.save(image.detach().to("cpu", image_dtype).contiguous().clone(), buf)
    files = {"image.pth": buf.getvalue()}
    valid = sample.get("valid")
    if valid is not None:
        v = valid.detach().to("cpu", torch.bool).reshape(image.shape[-2:]).numpy()
        files["valid.png"] = _png(v.astype(np.uint8) * 255, "valid mask")
    if sample.get("mask") is not None:
        files["mask.png"] = _encode_mask(sample["mask"])
    meta = dict(sample.get("meta") or {})
    meta["key"] = key
    meta["image_shape"] = list(image.shape)
    meta["image_dtype"] = str(image_dtype).replace("torch.", "")
    files["json"] = _dumps(meta)
    return files


@dataclass
class _Encoded:
    index: int
    files: dict[str, bytes] | None = None
    reason: str = ""


class _Encoder(torch.utils.data.Dataset):
    """Reads and encodes samples (in DataLoader workers); a sample that cannot be read comes back as a reason."""

    def __init__(self, dataset: Any, keys: Sequence[str], image_dtype: torch.dtype) -> None:
        self.dataset = dataset
        self.keys = list(keys)
        self.image_dtype = image_dtype

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> _Encoded:
        try:
            sample = self.dataset[i]
        except (OSError, ValueError) as e:  # ImageReadError, missing files, bad sizes: skip and name it
            return _Encoded(i, reason=str(e) or type(e).__name__)
        return _Encoded(i, _encode_sample(sample, self.keys[i], self.image_dtype))
