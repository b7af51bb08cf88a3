"""What an export folder holds now: finished shards' records, tar shards, leftovers of interrupted writes."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from rgbt.errors import ExportError
from rgbt.export.plan import _SHARD_RE, _TMP_RE, SHARD_PATTERN
from rgbt.utils import read_json_file

__all__: list[str] = []


def _read_json(path: Path) -> dict[str, Any] | None:
    """A JSON file of the export's own bookkeeping, or None when it is missing, unreadable or broken."""
    try:
        return read_json_file(path, "export index", error=ExportError)
    except ValueError:  # ExportError (missing, unreadable, bad JSON) or a file that is not UTF-8 text
        return None


def _existing(out: Path) -> tuple[dict[int, dict[str, Any]], set[int], list[Path]]:
    """Shard records by shard number, tar shard numbers, and leftover temporary files in ``out``."""
    records: dict[int, dict[str, Any]] = {}
    tars: set[int] = set()
    temps: list[Path] = []
    idx = out / "index"
    if idx.is_dir():
        for f in idx.iterdir():
            m = _SHARD_RE.match(f.name)
            if m and m.group(2) == "json":
                rec = _read_json(f)
                if rec is not None:
                    records[int(m.group(1))] = rec
            elif _TMP_RE.match(f.name):
                temps.append(f)
    if out.is_dir():
        for f in out.iterdir():
            m = _SHARD_RE.match(f.name)
            if m and m.group(2) == "tar":
                tars.add(int(m.group(1)))
            elif _TMP_RE.match(f.name):
                temps.append(f)
    return records, tars, temps


def _finished(out: Path, k: int, rec: dict[str, Any] | None, plan_hash: str) -> bool:
    """Whether tar shard ``k`` of the plan ``plan_hash`` is complete: its record is there and its tar has its size.

    A cheap check (no read); ``_mismatch`` also compares the content with the record's sha256.
    """
    if rec is None or rec.get("plan_hash") != plan_hash:
        return False
    tar = out / SHARD_PATTERN.format(k)
    try:
        return tar.stat().st_size == rec.get("bytes")
    except OSError:
        return False


def _sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _mismatch(path: Path, size: Any, sha256: Any, what: str = "the manifest") -> str | None:
    """Why the file ``path`` is not the shard ``what`` describes (its size and sha256); None when it is."""
    try:
        actual = path.stat().st_size
    except FileNotFoundError:
        return "missing"
    except OSError as e:
        return f"cannot read it ({e.strerror or e})"
    if actual != size:
        return f"{actual} bytes, {what} says {size}"
    try:
        digest = _sha256_file(path)
    except OSError as e:
        return f"cannot read it ({e.strerror or e})"
    if digest != sha256:
        return f"sha256 {digest[:16]}... differs from {what}'s {str(sha256)[:16]}..."
    return None
