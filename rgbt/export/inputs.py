"""What goes into an export: the dataset built from folders or a CSV, and one record per dataset index."""

from __future__ import annotations

import copy
import re
import warnings
from pathlib import Path
from typing import Any

from rgbt.dataset import RGBTDataset
from rgbt.errors import ExportError
from rgbt.export.urls import local_path

__all__ = ["dataset_for_export"]


def _safe_stem(name: str) -> str:
    # WebDataset splits a member name at the first dot after the last slash: keys hold no dots.
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:60] or "sample"


def _strict(dataset: Any) -> Any:
    """The dataset as the export reads it: an ``RGBTDataset`` with ``on_error="skip"`` becomes a copy that raises,
    so an unreadable input is skipped and named in the manifest, never replaced by another sample."""
    if isinstance(dataset, RGBTDataset) and dataset.on_error != "raise":
        dataset = copy.copy(dataset)
        dataset.on_error = "raise"
    return dataset


def _describe_inputs(dataset: Any) -> list[dict[str, Any]]:
    """One JSON-able record per dataset index: the files an ``RGBTDataset`` sample is made from."""
    pairs = getattr(dataset, "samples", None)
    out = []
    for i in range(len(dataset)):
        rec: dict[str, Any] = {"index": i}
        p = pairs[i] if pairs is not None and i < len(pairs) else None
        for name in ("rgb", "thermal", "mask"):
            v = getattr(p, name, None)
            if v is not None:
                rec[name] = str(v)
        if getattr(p, "distance_m", None) is not None:
            rec["distance_m"] = float(p.distance_m)
        if getattr(p, "plane_normal", None) is not None:
            rec["plane_normal"] = [float(v) for v in p.plane_normal]
        if getattr(p, "depth", None) is not None:
            rec["depth"] = str(p.depth)
        stem = Path(rec["rgb"]).stem if "rgb" in rec else ""
        rec["key"] = f"{i:07d}" + (f"_{_safe_stem(stem)}" if stem else "")
        out.append(rec)
    return out


def dataset_for_export(calibration: str | Path, *, rgb_dir: str | Path | None = None,
                       thermal_dir: str | Path | None = None, manifest: str | Path | None = None,
                       masks_dir: str | Path | None = None, distance_m: float | None = None,
                       **kwargs: Any) -> tuple[Any, list[dict[str, Any]]]:
    """The ``RGBTDataset`` to export, and the inputs left out while pairing (with reasons).

    Either ``rgb_dir`` and ``thermal_dir`` (paired by name, masks found in ``masks_dir`` by name) or
    a CSV ``manifest`` (columns ``rgb``, ``thermal``, optional ``mask``, ``distance_m``, ``plane_normal``,
    ``depth``; a listed file that does not exist is skipped when it is read). ``kwargs`` go to ``RGBTDataset``
    (``geometry="metadata"`` / ``"manifest"``, ``depth_dir=``, ``score=``: ``rgbt.sample_geometry``). Paths may be
    ``file://`` URLs (``rgbt.export.urls.local_path``).
    """
    calibration = local_path(calibration, "the calibration file")
    rgb_dir, thermal_dir, manifest, masks_dir = (None if p is None else local_path(p, "an input path")
                                                 for p in (rgb_dir, thermal_dir, manifest, masks_dir))
    if manifest is not None:
        if rgb_dir is not None or thermal_dir is not None or masks_dir is not None:
            raise ExportError("give either a manifest CSV or --rgb/--thermal (and --masks) folders, not both")
        return RGBTDataset.from_manifest(manifest, calibration, distance_m=distance_m, **kwargs), []
    if rgb_dir is None or thermal_dir is None:
        raise ExportError("give --rgb and --thermal folders (or a --manifest CSV)")
    with warnings.catch_warnings():
        # the pairing warnings become manifest entries (and the command's summary) instead
        warnings.simplefilter("ignore", UserWarning)
        ds = RGBTDataset.from_folders(rgb_dir, thermal_dir, calibration=calibration, distance_m=distance_m,
                                      masks_dir=masks_dir, **kwargs)
    skipped = [{"path": str(p), "reason": f"RGB image without a thermal twin in {thermal_dir}", "stage": "pairing"}
               for p in ds.unpaired_rgb]
    skipped += [{"path": str(p), "reason": f"thermal image without an RGB twin in {rgb_dir}", "stage": "pairing"}
                for p in ds.unpaired_thermal]
    skipped += [{"path": str(p), "reason": f"no mask with this name in {masks_dir}", "stage": "pairing"}
                for p in ds.missing_masks]
    return ds, skipped
