"""Checking a folder of shards against its export manifest (``rgbt verify OUT``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rgbt.export.folder import _mismatch
from rgbt.export.manifest import read_export_manifest

__all__ = ["VERIFY_FAILED_EXIT_CODE", "VerifyResult", "verify_export"]

VERIFY_FAILED_EXIT_CODE = 4  # ``rgbt verify``: a shard is missing or differs from the manifest, or shards are missing


@dataclass
class VerifyResult:
    """What ``verify_export`` found. ``bad``: ``{shard name: reason}`` of listed shards that do not match."""

    out_dir: Path
    manifest: Path
    checked: list[str] = field(default_factory=list)
    bad: dict[str, str] = field(default_factory=dict)
    not_written: list[str] = field(default_factory=list)
    bytes_checked: int = 0

    @property
    def ok(self) -> bool:
        """Every shard of the plan is there and matches the manifest's size and sha256."""
        return not self.bad and not self.not_written

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else VERIFY_FAILED_EXIT_CODE


def verify_export(out_dir: str | Path) -> VerifyResult:
    """Compare every tar shard ``OUT/manifest.json`` lists with its recorded size and sha256.

    Also reports the shards the manifest says are not written yet (``missing_shards``: an export whose
    jobs have not all finished); ``VerifyResult.ok`` is False then as well.

    Raises:
        ExportError: the manifest is missing, unreadable or not an export manifest (naming it).
    """
    out = Path(out_dir)
    manifest = out / "manifest.json" if out.is_dir() or not out.exists() else out
    out = manifest.parent
    m = read_export_manifest(manifest)
    result = VerifyResult(out, manifest, not_written=list(m.get("missing_shards", [])))
    for s in m["shards"]:
        name = s["name"]
        why = _mismatch(out / name, s.get("bytes"), s.get("sha256"))
        result.checked.append(name)
        if why is None:
            result.bytes_checked += int(s["bytes"])
        else:
            result.bad[name] = why
    return result
