"""What an export is: the shard plan (settings, inputs, its hash), which shards a job writes, shard names.

Sample ``i`` of the dataset always lands in tar shard ``i // samples_per_shard``, and job ``j`` of ``N``
writes the tar shards ``k`` with ``k % N == j``; the plan (``OUT/index/plan.json``) is identical for every
job, and its hash identifies the export.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Sequence
from typing import Any

from rgbt.errors import ExportError
from rgbt.utils import jsonable

__all__ = ["EXPORT_SCHEMA", "SHARD_PATTERN", "shards_of_job"]

EXPORT_SCHEMA = "rgbt.export/1"
SHARD_PATTERN = "shard-{:06d}.tar"
_SHARD_RE = re.compile(r"^shard-(\d{6,})\.(tar|json)$")
# the temporary files of an unfinished write (``rgbt.export.writer._tmp_name``): ``.shard-000001.tar.PID-NS.tmp``
_TMP_RE = re.compile(r"^\.shard-(\d{6,})\.(tar|json)\..+\.tmp$")


def shards_of_job(total_shards: int, num_shards: int = 1, shard_index: int = 0) -> list[int]:
    """The tar shards job ``shard_index`` of ``num_shards`` writes: ``k`` with ``k % num_shards == shard_index``."""
    if num_shards < 1:
        raise ExportError(f"num_shards must be >= 1, got {num_shards}")
    if not 0 <= shard_index < num_shards:
        raise ExportError(f"shard_index must be in 0..{num_shards - 1}, got {shard_index}")
    return list(range(shard_index, total_shards, num_shards))


def _shard_range(k: int, n: int, per: int) -> range:
    return range(k * per, min((k + 1) * per, n))


def _dumps(obj: Any) -> bytes:
    """Compact, key-sorted JSON bytes (the plan hash, shard records and sample meta are built from these)."""
    return json.dumps(jsonable(obj), sort_keys=True, separators=(",", ":")).encode()


def _plan_of(dataset: Any, inputs: list[dict[str, Any]], samples_per_shard: int, image_dtype: str,
             skipped_inputs: Sequence[dict[str, Any]], extra: dict[str, Any]) -> dict[str, Any]:
    """The plan: settings read off ``dataset``, its inputs, the inputs left out before it, and the plan hash."""
    cal = getattr(dataset, "calibration", None)
    settings = {
        "samples_per_shard": samples_per_shard, "image_dtype": image_dtype, "format_version": 2,
        "distance_m": getattr(dataset, "distance_m", None),
        "thermal_range": getattr(dataset, "thermal_range", None),
        "mask_frame": getattr(dataset, "mask_frame", None),
        "ignore_index": getattr(dataset, "ignore_index", None),
        "reduced_decode": getattr(dataset, "reduced_decode", None),
        "calibration_hash": cal.geometry_hash() if cal is not None else None,
        **_geometry_settings(dataset),
        **extra,
    }
    digest = hashlib.sha256(_dumps({"schema": EXPORT_SCHEMA, "settings": settings, "inputs": inputs})).hexdigest()
    n = len(inputs)
    return {
        "schema": EXPORT_SCHEMA, "plan_hash": digest[:16], "num_inputs": n,
        "total_shards": max(1, math.ceil(n / samples_per_shard)) if n else 0,
        "settings": settings, "inputs": inputs,
        "skipped_inputs": [dict(s, stage=s.get("stage", "pairing")) for s in skipped_inputs],
    }


def _geometry_settings(dataset: Any) -> dict[str, Any]:
    """Per-sample geometry settings (only those not the default, so a fixed export's plan stays as before)."""
    out: dict[str, Any] = {}
    geometry = getattr(dataset, "geometry", None)
    if isinstance(geometry, str) and geometry != "fixed":
        out["geometry"] = geometry
    if getattr(dataset, "depth_dir", None) is not None:
        out.update(depth_dir=str(dataset.depth_dir), depth_scale=getattr(dataset, "depth_scale", None))
    return out


def refuse_finished(where: Any, done_mine: Sequence[int], resume: bool, overwrite: bool) -> None:
    """Refuse to write over this job's finished shards unless ``--resume`` (keep them) or ``--overwrite``."""
    if done_mine and not (resume or overwrite):
        names = ", ".join(SHARD_PATTERN.format(k) for k in done_mine[:3]) + (", ..." if len(done_mine) > 3 else "")
        raise ExportError(f"{where}: already holds {len(done_mine)} finished shard(s) of this export ({names}); "
                          "pass --resume to keep them and write the rest, or --overwrite to write them again")
