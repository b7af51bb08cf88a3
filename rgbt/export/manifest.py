"""The JSON export manifest ``OUT/manifest.json``: rebuilt from the plan and the finished shards, read back.

Not to be confused with the CSV *pair* manifests (rgb, thermal[, mask][, distance_m]) that list an
export's inputs; those belong to pairing and ``RGBTDataset.from_manifest``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rgbt.errors import ExportError
from rgbt.export.folder import _existing, _finished, _read_json
from rgbt.export.plan import EXPORT_SCHEMA, SHARD_PATTERN
from rgbt.export.scores import score_summary
from rgbt.export.writer import _atomic_write, _locked
from rgbt.utils import jsonable, read_json_file

__all__ = ["read_export_manifest", "read_manifest", "write_manifest"]


def write_manifest(out_dir: str | Path) -> dict[str, Any]:
    """(Re)build ``OUT/manifest.json`` from the plan and the finished shards' records, under a lock.

    Every job calls it when it finishes; call it yourself to refresh the manifest of a folder that
    several jobs write. Returns the manifest.
    """
    out = Path(out_dir)
    with _locked(out / "index" / ".lock"):
        plan = _read_json(out / "index" / "plan.json")
        if plan is None:
            raise ExportError(f"{out}: no export plan (index/plan.json); not an rgbt export folder")
        records, _, _ = _existing(out)
        finished = {k: rec for k, rec in records.items() if _finished(out, k, rec, plan["plan_hash"])}
        manifest = _manifest_of(plan, finished, (out / "calibration.json").exists(),
                                _read_text(out / "index" / "calibration_source.txt"))
        _atomic_write(out / "manifest.json", json.dumps(jsonable(manifest), indent=1).encode())
    return manifest


def _manifest_of(plan: dict[str, Any], finished: dict[int, dict[str, Any]], has_calibration: bool,
                 calibration_source: str | None) -> dict[str, Any]:
    """The manifest of a plan whose shards ``finished`` (shard number -> record) are written."""
    inputs = plan["inputs"]
    shards, samples, skipped, missing = [], [], [], []
    encodings: dict[str, Any] = {}
    for k in range(plan["total_shards"]):
        rec = finished.get(k)
        if rec is None:
            missing.append(SHARD_PATTERN.format(k))
            continue
        shards.append({"name": rec["shard"], "index": k, "samples": len(rec["samples"]), "bytes": rec["bytes"],
                       "sha256": rec["sha256"]})
        for s in rec["samples"]:
            src = inputs[s["index"]]
            samples.append({**{x: src[x] for x in ("rgb", "thermal", "mask", "distance_m") if x in src},
                            **s, "shard": rec["shard"]})  # the record's row: key, index, plane, score
        skipped.extend(rec["skipped"])
        for e in rec.get("encodings", []):
            encodings.setdefault(json.dumps(e, sort_keys=True), e)
    settings = plan["settings"]
    version = int(settings.get("format_version", 1))
    return {
        "schema": EXPORT_SCHEMA,
        "plan_hash": plan["plan_hash"],
        "complete": not missing,
        "num_samples": len(samples),
        "num_inputs": plan["num_inputs"],
        "num_skipped": len(plan["skipped_inputs"]) + len(skipped),
        "total_shards": plan["total_shards"],
        "samples_per_shard": settings["samples_per_shard"],
        "shard_pattern": (f"shard-{{{0:06d}..{plan['total_shards'] - 1:06d}}}.tar"
                          if plan["total_shards"] else None),
        "format_version": version,
        "files": _files(version, settings["image_dtype"]),
        "encoding": ({"dtype": settings["image_dtype"], "decode": _DECODE,
                      "used": [encodings[k] for k in sorted(encodings)]} if version >= 2 else None),
        "calibration": {"hash": settings.get("calibration_hash"),
                        "file": "calibration.json" if has_calibration else None, "source": calibration_source},
        "settings": settings,
        "shards": shards,
        "missing_shards": missing,
        "samples": samples,
        "skipped": [*plan["skipped_inputs"], *skipped],
    } | _registration(settings, samples, [*plan["skipped_inputs"], *skipped])


def _registration(settings: dict[str, Any], samples: list[dict[str, Any]],
                  skipped: list[dict[str, Any]]) -> dict[str, Any]:
    """``{"registration": summary}`` when the export scored its samples (``rgbt.export.scores``), else ``{}``."""
    summary = score_summary({"settings": settings, "samples": samples, "skipped": skipped})
    return {} if summary is None else {"registration": summary}


_DECODE = ("value = (stored - offset) / divisor in float32, per member, with the sample json's "
           "encoding.rgb / encoding.thermal (listed under 'used'): the RGBTDataset tensor's values")


def _files(version: int, dtype: str) -> dict[str, str]:
    """What each member of a sample is, for the manifest's readers."""
    common = {"valid.png": "uint8, 255 where both cameras see the pixel",
              "mask.png": "integer labels (8- or 16-bit), ignore_index where not valid (with masks only)",
              "json": "the sample's meta (with 'encoding': how to get the float values back)"}
    if version < 2:
        return {"image.pth": f"torch.save of the {dtype} (4, H, W) tensor R, G, B, T", **common}
    what = ("8-bit (3, H, W) R, G, B" if dtype == "compact" else f"{dtype} (3, H, W) R, G, B")
    th = ("(H, W) thermal at the source's precision (uint8 / uint16 counts, float32 for float sources)"
          if dtype == "compact" else f"{dtype} (H, W) thermal")
    return {"rgb.npy": f"numpy .npy (no pickle), {what}", "thermal.npy": f"numpy .npy (no pickle), {th}", **common}


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text()
    except OSError:
        return None


def read_export_manifest(out_dir: str | Path) -> dict[str, Any]:
    """Load ``OUT/manifest.json`` (or a manifest file) of an export.

    Raises:
        ExportError: naming the file, when it is missing, unreadable, not JSON or not an export manifest.
    """
    p = Path(out_dir)
    p = p / "manifest.json" if p.is_dir() else p
    m = read_json_file(p, "export manifest", error=ExportError)
    schema = m.get("schema") if isinstance(m, dict) else None
    if schema != EXPORT_SCHEMA:
        raise ExportError(f"{p}: not an rgbt export manifest (schema {schema!r}, expected {EXPORT_SCHEMA!r})")
    return m


read_manifest = read_export_manifest  # the old name, kept importable from rgbt.export
