"""One tar shard of a plan: write it from encoded samples, then its record; the same on every engine.

``_write_shard`` takes the encoded samples of shard ``k`` in order (from the local engine's DataLoader or
straight from an ``_Encoder`` in a Ray task) and writes the tar atomically (``_ShardWriter``); its record
(``OUT/index/shard-K.json``: samples, skipped inputs, size, sha256) is written after it, the same way.
A shard is therefore finished exactly when its record and a tar of the record's size are both there.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rgbt.export.encode import Scoring, _Encoded, _Encoder
from rgbt.export.plan import _TMP_RE, EXPORT_SCHEMA, SHARD_PATTERN, _dumps, _shard_range
from rgbt.export.store import _Store
from rgbt.export.writer import _atomic_write, _ShardWriter

__all__: list[str] = []


class _NoBar:
    """A progress bar that shows nothing (shards written where no bar is drawn: Ray tasks)."""

    def update(self, n: int = 1) -> None:
        pass


def _write_shard(out: Path, k: int, indices: range, stream: Iterator[_Encoded], inputs: list[dict[str, Any]],
                 plan_hash: str, bar: Any) -> dict[str, Any]:
    """Write tar shard ``k`` from the next encoded samples of ``stream``; returns its record (not yet written)."""
    name = SHARD_PATTERN.format(k)
    writer = _ShardWriter(out / name)
    samples, skipped = [], []
    encodings: dict[bytes, dict[str, Any]] = {}
    try:
        for i in indices:
            enc = next(stream)
            if enc.index != i:  # the DataLoader keeps the sampler's order
                raise RuntimeError(f"export got sample {enc.index}, expected {i}")
            if enc.files is None:
                files = {x: inputs[i][x] for x in ("rgb", "thermal", "mask") if x in inputs[i]}
                bad = next((f for f in files.values() if f in enc.reason), None)
                skipped.append({**({"path": bad} if bad else {}), **files, "index": i, "reason": enc.reason,
                                "stage": enc.stage, "shard": name, **(enc.row or {})})
            else:
                for ext, data in enc.files.items():
                    writer.add(f"{inputs[i]['key']}.{ext}", data)
                samples.append({"key": inputs[i]["key"], "index": i, **(enc.row or {})})
                encodings.setdefault(_dumps(enc.encoding), enc.encoding or {})
            bar.update(1)
        size, sha = writer.commit()
    except BaseException:
        writer.abort()
        raise
    return {"schema": EXPORT_SCHEMA, "plan_hash": plan_hash, "shard": name, "index": k,
            "bytes": size, "sha256": sha, "samples": samples, "skipped": skipped,
            "encodings": [encodings[b] for b in sorted(encodings)]}


def _save_record(out: Path, record: dict[str, Any]) -> None:
    """The shard's record, written (atomically) after its tar: the shard counts as finished from now on."""
    _atomic_write(out / "index" / f"shard-{record['index']:06d}.json", _dumps(record))


def _clear_temps(out: Path, k: int) -> None:
    """Remove the temporary files an interrupted write of shard ``k`` left (a killed worker's)."""
    for folder in (out, out / "index"):
        with contextlib.suppress(OSError):
            for f in folder.iterdir():
                m = _TMP_RE.match(f.name)
                if m and int(m.group(1)) == k:
                    with contextlib.suppress(OSError):
                        f.unlink()


def _publish(store: _Store, local: Path, record: dict[str, Any]) -> None:
    """Upload a shard written into the local folder ``local``, then its record (fsspec export folders)."""
    store.upload(local / record["shard"], record["shard"])
    store.write(f"index/shard-{record['index']:06d}.json", _dumps(record))
    (local / record["shard"]).unlink()


def write_one_shard(dataset: Any, out: Path | _Store, k: int, inputs: list[dict[str, Any]], plan_hash: str,
                    samples_per_shard: int, dtype: str, scoring: Scoring | None = None) -> dict[str, Any]:
    """Read, encode and write tar shard ``k`` and its record in this process (one Ray task); returns the record.

    Leftovers of an earlier, killed attempt at the same shard are removed first, so a retried task
    leaves exactly one shard behind. ``out`` is a local folder or an fsspec ``_Store`` (the shard is
    written to a local temporary folder, then uploaded).
    """
    indices = _shard_range(k, len(inputs), samples_per_shard)
    encoder = _Encoder(dataset, [r["key"] for r in inputs], dtype, scoring)
    stream = (encoder[i] for i in indices)
    if isinstance(out, _Store):
        with tempfile.TemporaryDirectory(prefix="rgbt-shard-") as tmp:
            record = _write_shard(Path(tmp), k, indices, stream, inputs, plan_hash, _NoBar())
            _publish(out, Path(tmp), record)
        return record
    _clear_temps(out, k)
    record = _write_shard(out, k, indices, stream, inputs, plan_hash, _NoBar())
    _save_record(out, record)
    return record
