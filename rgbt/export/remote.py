"""An export job whose folder is an fsspec URL (``s3://``, ``gs://``): what it holds, the plan files, the manifest.

The same rules as a local folder (``run._prepare_folder``, ``manifest.write_manifest``) on a ``_Store``:
another export's folder is refused unless ``overwrite``, finished shards need ``resume`` or ``overwrite``,
``resume`` checks each kept shard's sha256, and the manifest is rebuilt from the plan and the records.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from rgbt.calibration import save_calibration
from rgbt.errors import ExportError
from rgbt.export.manifest import _manifest_of
from rgbt.export.plan import SHARD_PATTERN, _dumps, refuse_finished
from rgbt.export.store import _Store
from rgbt.export.urls import is_url
from rgbt.utils import jsonable

__all__: list[str] = []


def _store_of(out_dir: Any) -> _Store | None:
    """The fsspec store of an export folder URL other than ``file://``; None for local paths."""
    if is_url(out_dir) and not str(out_dir).lower().startswith("file://"):
        return _Store(str(out_dir))
    return None


def _finished_in(store_records: dict[int, dict[str, Any]], tars: dict[int, int], plan_hash: str) -> dict[int, Any]:
    return {k: r for k, r in store_records.items() if r.get("plan_hash") == plan_hash and tars.get(k) == r.get("bytes")}


def _prepare_store(store: _Store, plan: dict[str, Any], mine: list[int], num_shards: int, shard_index: int,
                   resume: bool, overwrite: bool, notes: list[str]) -> tuple[dict[int, dict[str, Any]], list[int]]:
    """``run._prepare_folder`` for a store: refuse to destroy what it holds unless asked; the finished shards."""
    records, tars = store.records(), store.tars()
    old_plan = store.read_json("index/plan.json")
    same_plan = old_plan is not None and old_plan.get("plan_hash") == plan["plan_hash"]
    foreign = (old_plan is not None and not same_plan) or (old_plan is None and bool(
        tars or records or "manifest.json" in store.sizes()))
    if foreign and not overwrite:
        what = (f"an export of other inputs or settings (plan {old_plan.get('plan_hash')})" if old_plan
                else "shards or a manifest not written by this export")
        raise ExportError(f"{store.url}: holds {what}; choose another output folder, or pass --overwrite to "
                          "replace it")
    finished = _finished_in(records, tars, plan["plan_hash"])
    done_mine = [k for k in mine if k in finished]
    refuse_finished(store.url, done_mine, resume, overwrite)
    if resume:
        for k in list(done_mine):
            name = SHARD_PATTERN.format(k)
            digest = store.sha256(name)
            if digest != records[k].get("sha256"):
                done_mine.remove(k)
                notes.append(f"{store.url}/{name}: sha256 {digest[:16]}... differs from its record's; written again")
    if foreign and overwrite:
        for k in sorted(set(records) | set(tars)):
            if k % num_shards == shard_index and (k >= plan["total_shards"]
                                                  or records.get(k, {}).get("plan_hash") != plan["plan_hash"]):
                store.remove(SHARD_PATTERN.format(k))
                store.remove(f"index/shard-{k:06d}.json")
                records.pop(k, None)
    return records, done_mine


def _write_store_plan_files(store: _Store, plan: dict[str, Any], dataset: Any,
                            calibration_source: str | Path | None) -> None:
    """``index/plan.json``, a copy of the calibration, and where the calibration came from."""
    store.write("index/plan.json", _dumps(plan))
    cal = getattr(dataset, "calibration", None)
    if cal is not None:
        with tempfile.TemporaryDirectory(prefix="rgbt-cal-") as tmp:
            store.upload(save_calibration(cal, Path(tmp) / "calibration.json"), "calibration.json")
    if calibration_source is not None:
        store.write("index/calibration_source.txt", str(calibration_source).encode())


def write_store_manifest(store: _Store) -> dict[str, Any]:
    """``manifest.write_manifest`` for a store: the manifest rebuilt from the plan and the finished records."""
    plan = store.read_json("index/plan.json")
    if plan is None:
        raise ExportError(f"{store.url}: no export plan (index/plan.json); not an rgbt export folder")
    finished = _finished_in(store.records(), store.tars(), plan["plan_hash"])
    try:
        source: str | None = store.fs.cat_file(store.path("index/calibration_source.txt")).decode()
    except (OSError, UnicodeDecodeError):
        source = None
    manifest = _manifest_of(plan, finished, "calibration.json" in store.sizes(), source)
    store.write("manifest.json", json.dumps(jsonable(manifest), indent=1).encode())
    return manifest
