"""One sample as the files of a WebDataset shard (format 2): ``rgb.npy``, ``thermal.npy``, ``valid.png``,
``mask.png``, ``json``.

Arrays are plain ``.npy`` files (no pickle: every reader opens them with ``allow_pickle=False``). With
``dtype="compact"`` (the default) RGB is stored as 8-bit and the thermal channel at its source precision
(8- or 16-bit counts, float32 for float or palette sources); ``"float32"`` / ``"float16"`` store both as
floats. Each sample's ``json`` says how to get the dataset's float values back (``meta["encoding"]``):
``value = (stored - offset) / divisor`` in float32, per member.

``_Encoder`` reads and encodes samples in DataLoader workers; a sample that cannot be read comes back as
a reason, so the export skips it and names it instead of stopping. Each sample's geometry (``meta["plane"]``)
and, when the export scores (``Scoring``), its registration score go into its manifest row; with a
``min_score`` a sample scoring below it (or without a score: no edges inside ``valid``) comes back as a reason
of stage ``"score"`` and is left out. The score (:func:`rgbt.score.registration_score`, about 0.1 s per
640x512 sample on one thread) is computed only when asked, and a ``meta["registration"]`` already there
(``RGBTDataset(score=True)``) is reused.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.export.plan import _dumps
from rgbt.score import registration_score

__all__ = ["FORMAT_VERSION", "IMAGE_DTYPES", "Scoring"]

FORMAT_VERSION = 2  # 1: KEY.image.pth (torch.save of the float image); 2: KEY.rgb.npy + KEY.thermal.npy
IMAGE_DTYPES = ("compact", "float32", "float16")
_FLOATS = {"float32": np.float32, "float16": np.float16}
_COUNTS = {"uint8": (np.uint8, 255), "uint16": (np.uint16, 65535)}


def _png(arr: np.ndarray, what: str, bilevel: bool = False) -> bytes:
    """``arr`` as PNG bytes; ``bilevel``: a 1-bit PNG of a 0/255 mask (decodes twice as fast, to 0/255)."""
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_BILEVEL, 1] if bilevel else [])
    if not ok:
        raise ValueError(f"cannot encode the {what} as PNG")
    return buf.tobytes()


def _npy(arr: np.ndarray) -> bytes:
    """An array as ``.npy`` bytes (format 1.0, no pickle): the same array always gives the same bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(arr), version=(1, 0), allow_pickle=False)
    return buf.getvalue()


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


def _float_member(x: torch.Tensor, dtype: str) -> tuple[np.ndarray, dict[str, Any]]:
    return x.numpy().astype(_FLOATS[dtype]), {"dtype": dtype, "offset": 0.0, "divisor": 1.0}


def _rgb_member(rgb: torch.Tensor, dtype: str) -> tuple[np.ndarray, dict[str, Any]]:
    """The colour channels (C, H, W): 8-bit ``round(255 x)`` when compact and in [0, 1], else floats."""
    if dtype == "compact":
        if rgb.numel() == 0 or (float(rgb.min()) >= 0.0 and float(rgb.max()) <= 1.0):
            q = (rgb * 255.0).round_().clamp_(0, 255).to(torch.uint8)
            return q.numpy(), {"dtype": "uint8", "offset": 0.0, "divisor": 255.0}
        dtype = "float32"  # not an 8-bit picture: keep it exact
    return _float_member(rgb, dtype)


def _thermal_member(t: torch.Tensor, meta: dict[str, Any], dtype: str) -> tuple[np.ndarray, dict[str, Any]]:
    """The thermal channel (H, W) back in source counts when compact and the source held integers, else floats.

    The dataset scaled counts ``c`` as ``(c - lo) / (hi - lo)`` (``meta["thermal_range"]``); the stored
    value is ``round(t (hi - lo) + lo)``, so decoding with the same float32 operations gives the dataset's
    value wherever that is a source count (and within half a count elsewhere: the warp interpolates).
    """
    if dtype == "compact":
        src = str(meta.get("thermal_dtype", ""))
        rng = meta.get("thermal_range")
        if src in _COUNTS and rng is not None and len(rng) == 2:
            np_dtype, top = _COUNTS[src]
            lo, hi = float(rng[0]), float(rng[1])
            counts = np.rint(t.numpy().astype(np.float64) * (hi - lo) + lo)
            if counts.size == 0 or (counts.min() >= 0 and counts.max() <= top):
                return counts.astype(np_dtype), {"dtype": src, "offset": lo, "divisor": hi - lo}
        dtype = "float32"  # float or palette source, or counts that do not fit: keep it exact
    return _float_member(t, dtype)


def _encode_sample(sample: dict[str, Any], key: str, dtype: str) -> dict[str, bytes]:
    """The shard files of one sample dict (``"image"`` (C, H, W), optional ``"valid"``, ``"mask"``, ``"meta"``)."""
    return _encode(sample, key, dtype)[0]


def _encode(sample: dict[str, Any], key: str, dtype: str) -> tuple[dict[str, bytes], dict[str, Any]]:
    """The shard files of one sample and its ``encoding`` (how to get the float values back)."""
    image = sample["image"]
    if not isinstance(image, torch.Tensor) or image.dim() != 3 or image.shape[0] < 2:
        raise ValueError(f"sample image must be a (C, H, W) tensor with C >= 2, got {type(image).__name__} "
                         f"{tuple(getattr(image, 'shape', ()))}")
    image = image.detach().to("cpu", torch.float32)
    meta = dict(sample.get("meta") or {})
    rgb, rgb_enc = _rgb_member(image[:-1], dtype)
    thermal, th_enc = _thermal_member(image[-1], meta, dtype)
    files = {"rgb.npy": _npy(rgb), "thermal.npy": _npy(thermal)}
    valid = sample.get("valid")
    if valid is not None:
        v = valid.detach().to("cpu", torch.bool).reshape(image.shape[-2:]).numpy()
        files["valid.png"] = _png(v.astype(np.uint8) * 255, "valid mask", bilevel=True)
    if sample.get("mask") is not None:
        files["mask.png"] = _encode_mask(sample["mask"])
    meta["key"] = key
    meta["image_shape"] = list(image.shape)
    meta["image_dtype"] = dtype
    meta["format_version"] = FORMAT_VERSION
    meta["encoding"] = {"rgb": rgb_enc, "thermal": th_enc}
    files["json"] = _dumps(meta)
    return files, meta["encoding"]


@dataclass(frozen=True)
class Scoring:
    """An export that scores its samples: each one's registration score and residual shift in its json and its
    manifest row; ``min_score``: samples below it (or without a score) are left out, named with their score."""

    min_score: float | None = None

    def settings(self) -> dict[str, Any]:
        """What the plan records (part of what identifies the export)."""
        return {"score": True, "min_score": self.min_score}


@dataclass
class _Encoded:
    index: int
    files: dict[str, bytes] | None = None
    reason: str = ""
    encoding: dict[str, Any] | None = None
    stage: str = "read"
    row: dict[str, Any] | None = None  # the sample's manifest row entries: its plane, its score


def _row_of(meta: dict[str, Any]) -> dict[str, Any]:
    """A sample's manifest row entries from its meta: the plane used (distance, normal, source), its score."""
    row: dict[str, Any] = {}
    plane = meta.get("plane")
    if isinstance(plane, dict):
        row.update(distance_m=plane.get("distance_m"), plane_normal=plane.get("normal"),
                   plane_source=plane.get("source"))
    elif meta.get("distance_m") is not None:
        row["distance_m"] = meta["distance_m"]
    for key in ("geometry", "plane_note", "depth_path"):
        if meta.get(key):
            row[key] = meta[key]
    reg = meta.get("registration")
    if isinstance(reg, dict):
        row.update(score=reg.get("score"), shift_px=reg.get("shift_px"))
    return row


def _below(score: float, min_score: float) -> str:
    """The reason a sample is left out: ``"score 0.12 < 0.30"`` (digits enough to show it is below)."""
    if not math.isfinite(score):
        return f"no registration score (no edges inside the valid region) < {min_score:.2f}"
    digits = 2
    while round(score, digits) >= min_score and digits < 6:
        digits += 1
    return f"score {score:.{digits}f} < {min_score:.2f}"


class _Encoder(torch.utils.data.Dataset):
    """Reads and encodes samples (in DataLoader workers); a sample that cannot be read, or that scores below
    ``scoring.min_score``, comes back as a reason."""

    def __init__(self, dataset: Any, keys: Sequence[str], dtype: str, scoring: Scoring | None = None) -> None:
        self.dataset = dataset
        self.keys = list(keys)
        self.dtype = dtype
        self.scoring = scoring

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> _Encoded:
        try:
            sample = self.dataset[i]
        except (OSError, ValueError) as e:  # ImageReadError, missing files, bad sizes: skip and name it
            return _Encoded(i, reason=str(e) or type(e).__name__)
        if self.scoring is not None:
            meta = sample["meta"] = dict(sample.get("meta") or {})
            if not isinstance(meta.get("registration"), dict):  # RGBTDataset(score=True) computed it already
                meta["registration"] = registration_score(sample["image"], sample.get("valid")).to_meta()
            score = meta["registration"].get("score")
            score = math.nan if score is None else float(score)
            floor = self.scoring.min_score
            if floor is not None and not score >= floor:
                return _Encoded(i, reason=_below(score, floor), stage="score", row=_row_of(meta))
        files, encoding = _encode(sample, self.keys[i], self.dtype)
        return _Encoded(i, files, encoding=encoding, row=_row_of(sample.get("meta") or {}))
