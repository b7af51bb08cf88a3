"""Look at what a dataset serves: one PNG per sample with RGB | thermal | overlay | mask | valid panels.

Each panel is the sample's own frame (the thermal camera's undistorted frame, H x W) exactly as
``dataset[i]`` returns it: ``image[:3]`` (RGB), ``image[3]`` (T), the registration overlay (thermal in
grey, the RGB's edges green, the thermal edges magenta, both white: they must lie on each other), the
label mask colour-coded (pixels at ``ignore_index`` black) and the valid pixels (white). Images served
normalised (``Normalize``) are stretched for display.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.errors import DatasetError
from rgbt.report import overlay_edges
from rgbt.synthetic_scenes import CLASS_COLOURS
from rgbt.utils import atomic_write_bytes, read_json_file

__all__ = ["PANELS", "class_colours", "preview_panels", "save_preview"]

PANELS = ("RGB", "thermal", "overlay", "mask", "valid")
_TITLE_H = 22
_GAP = 4
# after the synthetic scenes' four classes: a tab20-like palette, then grey
_MORE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
         (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120))


def class_colours(n: int = 256, classes: str | Path | dict[str, Any] | None = None) -> np.ndarray:
    """(n, 3) uint8 colour of each label: from a ``classes.json`` (``rgbt demo``'s) when given, else a fixed palette."""
    pal = np.full((n, 3), 160, dtype=np.uint8)
    base = list(CLASS_COLOURS) + list(_MORE)
    pal[: min(n, len(base))] = np.array(base[:n], dtype=np.uint8)
    if classes is not None:
        doc = read_json_file(classes, "classes", error=DatasetError) if not isinstance(classes, dict) else classes
        try:
            for c in doc["classes"]:
                if 0 <= int(c["label"]) < n:
                    pal[int(c["label"])] = np.clip(np.asarray(c["colour"], dtype=int)[:3], 0, 255)
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{classes}: not a classes file ({type(e).__name__}: {e})") from None
    return pal


def _to_u8(x: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """[0, 1] values as they are; anything else stretched from its 1st to its 99th percentile (valid pixels)."""
    vals = x[valid] if valid is not None and valid.any() else x.reshape(-1)
    if vals.size and float(vals.min()) >= 0.0 and float(vals.max()) <= 1.0:
        return np.round(np.clip(x, 0, 1) * 255).astype(np.uint8)
    lo, hi = (np.percentile(vals, [1, 99]) if vals.size else (0.0, 1.0))
    return np.round(np.clip((x - lo) / max(float(hi - lo), 1e-12), 0, 1) * 255).astype(np.uint8)


def preview_panels(sample: dict[str, Any], colours: np.ndarray | None = None,
                   ignore_index: int = 255) -> dict[str, np.ndarray]:
    """The panels of one sample, each (H, W, 3) uint8 RGB: ``RGB``, ``thermal``, ``overlay``, ``mask`` (only
    with a mask) and ``valid``.

    Args:
        sample: ``{"image": (4, H, W), "valid": (1, H, W) bool, ["mask": (H, W) int]}`` (torch or numpy).
        colours: (N, 3) uint8 colour per label (default :func:`class_colours`).
    """
    img = _np(sample["image"]).astype(np.float32)
    if img.ndim != 3 or img.shape[0] < 4:
        raise ValueError(f"expected an image (4, H, W), got {img.shape}")
    valid = _np(sample["valid"]).reshape(img.shape[1:]).astype(bool) if sample.get("valid") is not None else None
    rgb = np.stack([_to_u8(img[c], valid) for c in range(3)], axis=-1)
    th = _to_u8(img[3], valid)
    out = {"RGB": rgb, "thermal": np.repeat(th[..., None], 3, axis=2), "overlay": overlay_edges(rgb, th)}
    if sample.get("mask") is not None:
        m = _np(sample["mask"]).astype(np.int64)
        pal = class_colours() if colours is None else np.asarray(colours, dtype=np.uint8)
        col = pal[np.clip(m, 0, len(pal) - 1)]
        col[m == ignore_index] = 0
        out["mask"] = col
    v = valid if valid is not None else np.ones(img.shape[1:], bool)
    out["valid"] = np.repeat((v * 255).astype(np.uint8)[..., None], 3, axis=2)
    return out


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _titled(panel: np.ndarray, title: str) -> np.ndarray:
    bar = np.full((_TITLE_H, panel.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, title, (4, _TITLE_H - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def _mask_title(mask: Any, names: Sequence[str] | None, ignore_index: int) -> str:
    m = _np(mask)
    labels = [int(v) for v in np.unique(m) if int(v) != ignore_index]
    if names:
        return "mask: " + ", ".join(f"{v} {names[v]}" if v < len(names) else str(v) for v in labels)
    return "mask: labels " + ", ".join(str(v) for v in labels)


def save_preview(dataset: Any, indices: Sequence[int], out_dir: str | Path, *,
                 classes: str | Path | dict[str, Any] | None = None, ignore_index: int | None = None) -> list[Path]:
    """Write one panel PNG per sample, ``OUT/preview_NNNN_STEM.png``: RGB | thermal | overlay | mask | valid.

    Args:
        dataset: a map-style dataset of sample dicts (``RGBTDataset``; ``dataset[i]`` is what is drawn).
        indices: the samples to draw.
        out_dir: created if missing.
        classes: a ``classes.json`` (label, name, colour) for the mask colours and names.
        ignore_index: the mask's padding label (default the dataset's, else 255).

    Returns:
        The PNG files written, in the order of ``indices``. Each is (H + 22) x (k W + 4 (k - 1)) RGB for k
        panels (5 with masks, 4 without) of the sample's H x W.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ignore = int(getattr(dataset, "ignore_index", 255) if ignore_index is None else ignore_index)
    doc = None
    if classes is not None:
        doc = classes if isinstance(classes, dict) else read_json_file(classes, "classes", error=DatasetError)
    colours = class_colours(classes=doc)
    names = [str(c.get("name", c["label"])) for c in doc["classes"]] if doc else None
    n = len(dataset)
    written = []
    for i in indices:
        if not -n <= int(i) < n:
            raise DatasetError(f"sample {i} is out of range: the dataset has {n} samples")
        sample = dataset[int(i)]
        panels = preview_panels(sample, colours, ignore)
        titles = {"RGB": "RGB (warped)", "thermal": "thermal", "overlay": "edges: RGB green, T magenta",
                  "valid": f"valid {float(panels['valid'][..., 0].mean()) / 2.55:.0f}%"}
        if "mask" in panels:
            titles["mask"] = _mask_title(sample["mask"], names, ignore)
        row = [_titled(panels[k], titles[k]) for k in PANELS if k in panels]
        gap = np.full((row[0].shape[0], _GAP, 3), 255, dtype=np.uint8)
        sheet = np.concatenate([x for p in row for x in (p, gap)][:-1], axis=1)
        meta = sample.get("meta") or {}
        stem = Path(str(meta.get("rgb_path", f"sample_{i}"))).stem
        path = out / f"preview_{int(i) % n:04d}_{stem}.png"
        ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError("PNG encoding failed")
        atomic_write_bytes(path, buf.tobytes(), fsync=False)
        written.append(path)
    return written
