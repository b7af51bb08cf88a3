"""Joint RGBT augmentation on kornia, and per-channel normalisation.

A sample flows through the transforms in the order of this module:

1. **Geometric** (``RGBTAugment(geometric=...)``): one kornia ``AugmentationSequential`` moves the
   (4, H, W) image, the valid mask and the label mask together. Images resample bilinearly, masks
   with nearest neighbour (kornia #2002), so labels stay integers from the original set. Pixels the
   transform pads (rotated corners, translated borders, crop padding) get the ``ignore_index`` in the
   label mask and ``False`` in the valid mask.
2. **Photometric** (``RGBTAugment(photometric=...)``): colour augmentation of the RGB channels only;
   the thermal channel passes through untouched, so every kornia colour op works on a 4-channel image.
3. **Normalisation** (``Normalize``): ``(x - mean) / std`` per channel, with the statistics stored in
   ``sample["meta"]["normalize"]``; ``compute_channel_stats`` measures them on a dataset.

Every transform takes one sample (``"image"`` (C, H, W), ``"valid"`` (1, H, W), ``"mask"`` (H, W),
``"meta"``), so it can be the ``RGBTDataset``'s ``transforms``, or a collated batch of them
(``"image"`` (B, C, H, W), ...) on any device, so it can run on the GPU after the ``DataLoader``.
A plain image tensor (C, H, W) or (B, C, H, W) works too and comes back as a tensor.

Determinism: the random parameters of each sample come from one 63-bit seed. With ``seed=`` set and
a ``meta["index"]`` in the sample, that seed is a function of (seed, epoch, index) only, so a run is
reproducible whatever the number of DataLoader workers or the batch order (``set_epoch`` changes the
draw per epoch). Without an index, a private generator seeded from ``seed`` (and the DataLoader
worker id) is used; with ``seed=None``, torch's global generator (which ``torch.manual_seed`` and the
DataLoader seed per worker). A batch gets the same parameters per element as the single samples
would, so augmenting a batch equals stacking the augmented samples.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from kornia.augmentation import (
    AugmentationBase2D,
    AugmentationBase3D,
    AugmentationSequential,
    GeometricAugmentationBase2D,
    IntensityAugmentationBase2D,
    RandomAffine,
    RandomBrightness,
    RandomContrast,
    RandomGaussianBlur,
    RandomGaussianNoise,
    RandomHorizontalFlip,
    RandomHue,
    RandomResizedCrop,
    RandomSaturation,
)
from kornia.augmentation.container.params import ParamItem
from kornia.constants import DataKey, Resample

from rgbt.stats import ChannelStats, compute_channel_stats

__all__ = [
    "RGBTAugment",
    "Normalize",
    "Compose",
    "ChannelStats",
    "compute_channel_stats",
    "default_train_transforms",
    "default_eval_transforms",
    "DEFAULT_IGNORE_INDEX",
]

DEFAULT_IGNORE_INDEX = 255
# Labels travel through kornia as float32 (exact for integers up to 2**24).
_MAX_EXACT_LABEL = 2**24
_SEED_MASK = (1 << 63) - 1

Sample = dict[str, Any]


# ---------------------------------------------------------------------------------------------- helpers
def _derive_seed(*words: int) -> int:
    """A 63-bit seed from integers (numpy's SeedSequence mixes them well; order matters)."""
    return int(np.random.SeedSequence([int(w) & 0xFFFFFFFFFFFFFFFF for w in words]).generate_state(
        1, dtype=np.uint64)[0]) & _SEED_MASK


def _sub_seeds(seed: int, n: int) -> list[int]:
    return [int(s) & _SEED_MASK for s in np.random.SeedSequence(seed).generate_state(n, dtype=np.uint64)]


def _as_sample(x: Sample | torch.Tensor) -> tuple[Sample, bool]:
    if isinstance(x, torch.Tensor):
        return {"image": x}, True
    if not isinstance(x, dict) or "image" not in x:
        raise TypeError(f"expected a sample dict with an 'image' tensor or an image tensor, got {type(x).__name__}")
    return dict(x), False


def _batched(image: torch.Tensor) -> bool:
    if image.dim() == 4:
        return True
    if image.dim() == 3:
        return False
    raise ValueError(f"image must be (C, H, W) or (B, C, H, W), got shape {tuple(image.shape)}")


def _indices(meta: Any, n: int) -> list[int] | None:
    """Per-element sample indices from ``meta["index"]`` (an int, or a collated tensor/list)."""
    if not isinstance(meta, dict) or "index" not in meta:
        return None
    idx = meta["index"]
    if isinstance(idx, torch.Tensor):
        idx = idx.reshape(-1).tolist()
    elif isinstance(idx, (int, np.integer)):
        idx = [int(idx)]
    idx = list(idx)
    return [int(i) for i in idx] if len(idx) == n else None


def _merge_params(per: list[list[ParamItem]], device: torch.device) -> list[ParamItem] | None:
    """Stack single-sample kornia parameters into batch parameters.

    Returns None when they do not stack (a child was skipped in one draw, or a parameter shared by
    the whole batch, like ``ColorJiggle``'s order, differs): the caller then applies per element.
    """
    n = len(per)
    if len({len(p) for p in per}) != 1:
        return None
    merged: list[ParamItem] = []
    for items in zip(*per, strict=True):
        if len({it.name for it in items}) != 1:
            return None
        first = items[0].data
        if not isinstance(first, dict) or not all(isinstance(it.data, dict) and it.data.keys() == first.keys()
                                                   for it in items):
            return None
        data: dict[str, Any] = {}
        for key, value in first.items():
            values = [it.data[key] for it in items]
            if key == "forward_input_shape":
                shape = value.clone()
                shape[0] = n
                data[key] = shape
            elif isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape[0] == 1:
                data[key] = torch.cat(values).to(device)
            elif isinstance(value, torch.Tensor):
                if not all(torch.equal(v, value) for v in values):
                    return None
                data[key] = value.to(device)
            else:
                if not all(v == value for v in values):
                    return None
                data[key] = value
        merged.append(ParamItem(items[0].name, data))
    return merged


def _params_to(params: list[ParamItem], device: torch.device) -> list[ParamItem]:
    return [ParamItem(p.name, {k: (v.to(device) if isinstance(v, torch.Tensor) and k != "forward_input_shape" else v)
                               for k, v in p.data.items()}) for p in params]


def _run(container: AugmentationSequential, inputs: list[torch.Tensor], seeds: list[int],
         apply_seed: int) -> tuple[list[torch.Tensor], torch.Tensor | None]:
    """Apply ``container`` to batched ``inputs`` with element ``b``'s parameters drawn from ``seeds[b]``."""
    x = inputs[0]
    one = torch.Size((1, *x.shape[1:]))
    per = []
    for s in seeds:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(s)
            per.append(container.forward_parameters(one))
    merged = _merge_params(per, x.device)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(apply_seed)
        if merged is not None:
            out = container(*inputs, params=merged)
            outs = list(out) if isinstance(out, (list, tuple)) else [out]
            return outs, _matrix(container)
        parts, mats = [], []
        for b, p in enumerate(per):
            out = container(*[t[b:b + 1] for t in inputs], params=_params_to(p, x.device))
            parts.append(list(out) if isinstance(out, (list, tuple)) else [out])
            mats.append(_matrix(container))
    outs = [torch.cat([p[i] for p in parts]) for i in range(len(inputs))]
    return outs, (torch.cat(mats) if all(m is not None for m in mats) else None)


def _matrix(container: AugmentationSequential) -> torch.Tensor | None:
    m = getattr(container, "transform_matrix", None)
    return m.detach().clone() if isinstance(m, torch.Tensor) else None


def _check_modules(modules: Sequence[Any], what: str, base: type) -> list[Any]:
    """The modules of one list, checked: kornia augmentations of the ``base`` kind (or ``AugmentationSequential``).

    Kornia augmentations that are neither geometric nor intensity 2-D ones (``RandomElasticTransform``,
    ``RandomFisheye``, ``RandomThinPlateSpline``, the 3-D ones) belong in neither list and are refused.
    """
    out = list(modules)
    for m in out:
        if not isinstance(m, (AugmentationBase2D, AugmentationBase3D, AugmentationSequential)):
            raise TypeError(f"{what} augmentations must be kornia augmentation modules, got {type(m).__name__}")
        if not isinstance(m, (base, AugmentationSequential)):
            kind = "geometric" if base is GeometricAugmentationBase2D else "intensity"
            raise TypeError(f"{type(m).__name__} is not a {kind} augmentation; pass it in the "
                            f"{'photometric' if kind == 'geometric' else 'geometric'} list instead")
    return out


# ---------------------------------------------------------------------------------------------- augmentation
class RGBTAugment(torch.nn.Module):
    """Joint geometric augmentation of image, valid and label mask; photometric on the RGB channels only.

    Args:
        geometric: kornia geometric augmentations (``RandomAffine``, ``RandomHorizontalFlip``,
            ``RandomResizedCrop``, ``RandomRotation``, ``RandomPerspective``, ``RandomCrop``,
            ``RandomElasticTransform``, ...), applied in order with one ``AugmentationSequential``.
            Their padding is theirs: with zeros or constant padding the padded pixels become
            ``ignore_index`` / not valid; with reflection or border padding the labels are reflected
            along with the image, consistently.
        photometric: kornia intensity augmentations for the RGB channels (``RandomBrightness``,
            ``RandomContrast``, ``RandomSaturation``, ``RandomHue``, ``RandomGamma``,
            ``RandomGaussianBlur``, ``RandomGaussianNoise``, ``ColorJiggle``, ...).
        thermal: optional intensity augmentations for the thermal channel(s) (default: none, T is
            left exactly as it came).
        rgb_channels: how many leading channels are RGB (3); the rest are thermal.
        ignore_index: label for padded / not-valid pixels (255, or e.g. -100 for ``CrossEntropyLoss``).
        seed: see the module docstring (None: torch's global generator).
        clamp_rgb: clip the RGB channels to [0, 1] after the photometric step.
        zero_invalid: set the image to 0 where ``valid`` is False after augmentation.

    Example:
        >>> import kornia.augmentation as K
        >>> aug = RGBTAugment([K.RandomHorizontalFlip(), K.RandomAffine(degrees=10, p=0.5)],
        ...                   [K.RandomBrightness((0.8, 1.2))], seed=0)
        >>> out = aug({"image": torch.rand(4, 32, 40), "valid": torch.ones(1, 32, 40, dtype=torch.bool),
        ...            "mask": torch.zeros(32, 40, dtype=torch.int64), "meta": {"index": 3}})
        >>> out["image"].shape, out["mask"].dtype
        (torch.Size([4, 32, 40]), torch.int64)
    """

    def __init__(self, geometric: Sequence[Any] = (), photometric: Sequence[Any] = (), *,
                 thermal: Sequence[Any] = (), rgb_channels: int = 3, ignore_index: int = DEFAULT_IGNORE_INDEX,
                 seed: int | None = None, clamp_rgb: bool = True, zero_invalid: bool = True) -> None:
        super().__init__()
        geo = _check_modules(geometric, "geometric", GeometricAugmentationBase2D)
        pho = _check_modules(photometric, "photometric", IntensityAugmentationBase2D)
        thm = _check_modules(thermal, "thermal", IntensityAugmentationBase2D)
        if rgb_channels < 0:
            raise ValueError(f"rgb_channels must be >= 0, got {rgb_channels}")
        self.geometric = AugmentationSequential(
            *geo, data_keys=["input", "mask"],
            extra_args={DataKey.MASK: {"resample": Resample.NEAREST, "align_corners": None}}) if geo else None
        self.photometric = AugmentationSequential(*pho, data_keys=["input"]) if pho else None
        self.thermal = AugmentationSequential(*thm, data_keys=["input"]) if thm else None
        self.rgb_channels = int(rgb_channels)
        self.ignore_index = int(ignore_index)
        self.seed = None if seed is None else int(seed)
        self.clamp_rgb = clamp_rgb
        self.zero_invalid = zero_invalid
        self.epoch = 0
        self._gen: torch.Generator | None = None
        self._gen_key: tuple[int, int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        """Change the draw per epoch (with ``seed`` set); the DataLoader copies it to new workers."""
        self.epoch = int(epoch)

    # --- seeds ----------------------------------------------------------------------------------------
    def _own_generator(self) -> torch.Generator:
        info = torch.utils.data.get_worker_info()
        key = (os.getpid(), info.id if info is not None else -1, self.epoch)
        if self._gen is None or self._gen_key != key:
            self._gen = torch.Generator().manual_seed(_derive_seed(self.seed or 0, self.epoch, key[1] + 1))
            self._gen_key = key
        return self._gen

    def sample_seeds(self, n: int, meta: Any = None, generator: torch.Generator | None = None) -> list[int]:
        """One 63-bit seed per element (the rule in the module docstring)."""
        if generator is not None:
            return [int(v) for v in torch.randint(0, _SEED_MASK, (n,), generator=generator, dtype=torch.int64)]
        if self.seed is not None:
            idx = _indices(meta, n)
            if idx is not None:
                return [_derive_seed(self.seed, self.epoch, i) for i in idx]
            gen = self._own_generator()
            return [int(v) for v in torch.randint(0, _SEED_MASK, (n,), generator=gen, dtype=torch.int64)]
        return [int(v) for v in torch.randint(0, _SEED_MASK, (n,), dtype=torch.int64)]

    # --- the transform --------------------------------------------------------------------------------
    def forward(self, sample: Sample | torch.Tensor, generator: torch.Generator | None = None
                ) -> Sample | torch.Tensor:
        """Augment one sample ((C, H, W) tensors) or a batch ((B, C, H, W)); see the class docstring."""
        s, bare = _as_sample(sample)
        image = s["image"]
        batched = _batched(image)
        x = image if batched else image[None]
        if not x.is_floating_point():
            raise TypeError(f"image must be a float tensor, got {x.dtype}")
        n = x.shape[0]
        valid = s.get("valid")
        mask = s.get("mask")
        if valid is not None:
            valid = valid if batched else valid[None]
            if valid.dim() == 3:
                valid = valid[:, None]
        if mask is not None:
            mask = mask if batched else mask[None]
            if mask.dim() == 4:
                mask = mask[:, 0]
            if mask.is_floating_point():
                raise TypeError(f"mask must hold integer labels, got {mask.dtype}")
            if mask.numel() and (int(mask.max()) >= _MAX_EXACT_LABEL or int(mask.min()) <= -_MAX_EXACT_LABEL):
                raise ValueError(f"mask labels must lie within ±{_MAX_EXACT_LABEL} to be resampled exactly")
        seeds = [_sub_seeds(b, 4) for b in self.sample_seeds(n, s.get("meta"), generator)]

        matrix = None
        if self.geometric is not None:
            # Coverage (1 inside the source image, padding elsewhere), valid and labels in one mask tensor.
            planes = [torch.ones_like(x[:, :1])]
            if valid is not None:
                planes.append(valid.to(x.dtype))
            if mask is not None:
                planes.append(mask[:, None].to(torch.float32 if x.dtype == torch.float16 else x.dtype))
            stacked = torch.cat(planes, dim=1)
            (x, stacked), matrix = _run(self.geometric, [x, stacked], [q[0] for q in seeds], seeds[0][3])
            covered = stacked[:, :1] == 1
            k = 1
            if valid is not None:
                valid = (stacked[:, k:k + 1] > 0.5) & covered
                k += 1
            inside = valid if valid is not None else covered
            if mask is not None:
                mask = stacked[:, k].round().to(torch.int64).masked_fill_(~inside[:, 0], self.ignore_index)
        elif mask is not None and valid is not None:
            mask = mask.masked_fill(~valid[:, 0].to(torch.bool), self.ignore_index)

        c = self.rgb_channels
        if self.photometric is not None and c > 0:
            if x.shape[1] < c:
                raise ValueError(f"image has {x.shape[1]} channels, fewer than rgb_channels={c}")
            (rgb,), _ = _run(self.photometric, [x[:, :c]], [q[1] for q in seeds], seeds[0][3] ^ 1)
            x = torch.cat([rgb.to(x.dtype), x[:, c:]], dim=1)
        if self.thermal is not None and x.shape[1] > c:
            (th,), _ = _run(self.thermal, [x[:, c:]], [q[2] for q in seeds], seeds[0][3] ^ 2)
            x = torch.cat([x[:, :c], th.to(x.dtype)], dim=1)
        if self.clamp_rgb and self.photometric is not None and c > 0:
            x = torch.cat([x[:, :c].clamp(0.0, 1.0), x[:, c:]], dim=1)
        if self.zero_invalid and valid is not None:
            x = x * valid.to(x.dtype)

        if bare:
            return x if batched else x[0]
        s["image"] = x if batched else x[0]
        if valid is not None:
            s["valid"] = valid if batched else valid[0]
        if mask is not None:
            s["mask"] = mask if batched else mask[0]
        if matrix is not None and isinstance(s.get("meta"), dict):
            meta = dict(s["meta"])
            meta["augment_matrix"] = matrix.to("cpu", torch.float64) if batched else matrix[0].to("cpu", torch.float64)
            s["meta"] = meta
        return s

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_gen"] = None
        state["_gen_key"] = None
        return state

    def extra_repr(self) -> str:
        return f"rgb_channels={self.rgb_channels}, ignore_index={self.ignore_index}, seed={self.seed}"


# ---------------------------------------------------------------------------------------------- normalisation
class Normalize(torch.nn.Module):
    """``(image - mean) / std`` per channel; the statistics go into ``meta["normalize"]``.

    Args:
        mean, std: one value per channel (R, G, B, T), or a ``ChannelStats`` as ``mean``.
        fill_invalid: value of pixels where ``valid`` is False after normalising (0.0, the mean;
            None: leave them as computed).

    ``meta["normalize"]`` holds ``{"mean": (C,), "std": (C,)}`` float32 tensors for a sample (they
    collate to (B, C)), ``(B, C)`` for a batch. ``inverse`` undoes the normalisation (for display).
    """

    def __init__(self, mean: Sequence[float] | ChannelStats, std: Sequence[float] | None = None, *,
                 fill_invalid: float | None = 0.0) -> None:
        super().__init__()
        if isinstance(mean, ChannelStats):
            mean, std = mean.mean, mean.std
        if std is None:
            raise ValueError("Normalize needs std (or a ChannelStats as its first argument)")
        m = torch.as_tensor([float(v) for v in mean], dtype=torch.float32)
        sd = torch.as_tensor([float(v) for v in std], dtype=torch.float32)
        if m.shape != sd.shape or m.dim() != 1 or m.numel() == 0:
            raise ValueError(f"mean and std need one value per channel each, got {len(m)} and {len(sd)}")
        if not bool((sd > 0).all()) or not all(math.isfinite(v) for v in [*m.tolist(), *sd.tolist()]):
            raise ValueError(f"std must be positive and finite, got {sd.tolist()}")
        self.register_buffer("mean", m, persistent=False)
        self.register_buffer("std", sd, persistent=False)
        self.fill_invalid = fill_invalid

    @classmethod
    def from_stats(cls, stats: ChannelStats | str | Path, **kwargs: Any) -> Normalize:
        """From ``ChannelStats`` or its saved JSON file."""
        return cls(stats if isinstance(stats, ChannelStats) else ChannelStats.load(stats), **kwargs)

    def _shape(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = image.shape[-3]
        if c != self.mean.numel():
            raise ValueError(f"image has {c} channels, the statistics {self.mean.numel()}")
        view = (c, 1, 1)
        return self.mean.to(image).view(view), self.std.to(image).view(view)

    def forward(self, sample: Sample | torch.Tensor) -> Sample | torch.Tensor:
        s, bare = _as_sample(sample)
        image = s["image"]
        batched = _batched(image)
        m, sd = self._shape(image)
        out = (image - m) / sd
        valid = s.get("valid")
        if self.fill_invalid is not None and valid is not None:
            v = valid if valid.dim() == image.dim() else valid.unsqueeze(-3)
            out = out.masked_fill(~v.to(torch.bool), float(self.fill_invalid))
        if bare:
            return out
        s["image"] = out
        meta = dict(s["meta"]) if isinstance(s.get("meta"), dict) else {}
        mean, std = self.mean.clone(), self.std.clone()
        if batched:
            mean, std = mean.expand(image.shape[0], -1).clone(), std.expand(image.shape[0], -1).clone()
        meta["normalize"] = {"mean": mean, "std": std}
        s["meta"] = meta
        return s

    def inverse(self, image: torch.Tensor) -> torch.Tensor:
        """``image * std + mean``: back to the dataset's value ranges."""
        m, sd = self._shape(image)
        return image * sd + m

    def extra_repr(self) -> str:
        return f"mean={[round(v, 4) for v in self.mean.tolist()]}, std={[round(v, 4) for v in self.std.tolist()]}"


# ---------------------------------------------------------------------------------------------- pipelines
class Compose:
    """Apply transforms in order (each a callable on a sample dict, a batch dict or a tensor)."""

    def __init__(self, transforms: Iterable[Callable[[Any], Any]]) -> None:
        self.transforms = list(transforms)

    def __call__(self, sample: Any) -> Any:
        for t in self.transforms:
            sample = t(sample)
        return sample

    def set_epoch(self, epoch: int) -> None:
        for t in self.transforms:
            if hasattr(t, "set_epoch"):
                t.set_epoch(epoch)

    def __repr__(self) -> str:
        inner = ",\n  ".join(repr(t).replace("\n", "\n  ") for t in self.transforms)
        return f"Compose([\n  {inner}\n])"


def default_train_transforms(size: tuple[int, int] | None = None, *, stats: ChannelStats | None = None,
                             flip: bool = True, degrees: float = 10.0, translate: float = 0.05,
                             scale: tuple[float, float] = (0.9, 1.1), crop_scale: tuple[float, float] = (0.5, 1.0),
                             photometric: bool = True, ignore_index: int = DEFAULT_IGNORE_INDEX,
                             seed: int | None = None) -> Compose:
    """A training pipeline: flip, small affine, optional random resized crop, RGB colour, normalise.

    Args:
        size: ``(height, width)`` of a ``RandomResizedCrop`` (None: keep the full frame).
        stats: channel statistics for ``Normalize`` (None: no normalisation).
        flip, degrees, translate, scale: horizontal flip and ``RandomAffine`` ranges (no vertical
            flip: facades and sky have an up).
        crop_scale: area range of the random resized crop.
        photometric: brightness, contrast, saturation, hue, blur and noise on RGB (T untouched).
        ignore_index, seed: as in ``RGBTAugment``.
    """
    geo: list[Any] = []
    if flip:
        geo.append(RandomHorizontalFlip(p=0.5))
    if degrees or translate or tuple(scale) != (1.0, 1.0):
        geo.append(RandomAffine(degrees=degrees, translate=(translate, translate) if translate else None,
                                scale=tuple(scale), p=0.5))
    if size is not None:
        geo.append(RandomResizedCrop(tuple(size), scale=tuple(crop_scale), ratio=(3 / 4, 4 / 3), p=1.0))
    pho: list[Any] = []
    if photometric:
        pho = [RandomBrightness((0.85, 1.15), p=0.8), RandomContrast((0.8, 1.2), p=0.8),
               RandomSaturation((0.8, 1.2), p=0.5), RandomHue((-0.03, 0.03), p=0.3),
               RandomGaussianBlur((3, 3), (0.1, 1.0), p=0.2), RandomGaussianNoise(std=0.01, p=0.2)]
    steps: list[Callable[[Any], Any]] = [RGBTAugment(geo, pho, ignore_index=ignore_index, seed=seed)]
    if stats is not None:
        steps.append(Normalize(stats))
    return Compose(steps)


def default_eval_transforms(stats: ChannelStats | None = None) -> Compose:
    """The evaluation counterpart of ``default_train_transforms``: only the normalisation."""
    return Compose([Normalize(stats)] if stats is not None else [])
