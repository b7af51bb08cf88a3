"""An export folder on an fsspec file system (``s3://``, ``gs://``, ``az://``, ...): whole-object writes, no renames.

Object stores have no rename and no exclusive create, but a single upload appears whole or not at all. So
a shard is written to a local temporary folder first (the same writer, the same bytes), then uploaded,
then its record; a shard is finished exactly when its record is there and the tar has the record's size,
as on a local disk. There are no temporary objects to clean up, and no job lock: run one export job per
set of shards at a time there (a second one writes the same bytes, so it wastes work but breaks nothing).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path
from typing import Any

from rgbt.errors import ExportError
from rgbt.export.plan import _SHARD_RE
from rgbt.utils import optional_import

__all__: list[str] = []


class _Store:
    """One export folder URL: small files as whole objects, shards uploaded from local files."""

    def __init__(self, url: str) -> None:
        fsspec = optional_import("fsspec", f"an export to {url.split('://', 1)[0]}:// goes through fsspec")
        self.url = url.rstrip("/")
        try:
            self.fs, self.root = fsspec.core.url_to_fs(self.url)
        except (ImportError, ValueError) as e:  # the protocol's backend (s3fs, gcsfs) is missing or unknown
            raise ExportError(f"{url}: cannot open it with fsspec ({e}); install its backend, e.g. "
                              "pip install s3fs (s3://) or gcsfs (gs://)") from None
        self.root = self.root.rstrip("/")

    def __reduce__(self) -> tuple[Any, ...]:  # a Ray task gets the URL and opens its own file system
        return (_Store, (self.url,))

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}" if rel else self.root

    def read_json(self, rel: str) -> dict[str, Any] | None:
        """A small JSON object of the export, or None when it is missing or broken."""
        try:
            obj = json.loads(self.fs.cat_file(self.path(rel)))
        except (OSError, ValueError):
            return None
        return obj if isinstance(obj, dict) else None

    def _parent(self, rel: str) -> str:
        """The object's path, its folder made where the file system has folders (local, memory; a no-op on S3)."""
        path = self.path(rel)
        with contextlib.suppress(OSError, NotImplementedError):
            self.fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
        return path

    def write(self, rel: str, data: bytes) -> None:
        self.fs.pipe_file(self._parent(rel), data)

    def upload(self, local: Path, rel: str) -> None:
        self.fs.put_file(str(local), self._parent(rel))

    def remove(self, rel: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(self.path(rel))

    def sizes(self, sub: str = "") -> dict[str, int]:
        """Objects directly in ``sub`` (name -> bytes); empty when the folder is not there."""
        try:
            listing = self.fs.ls(self.path(sub), detail=True)
        except (FileNotFoundError, OSError):
            return {}
        return {str(e["name"]).rstrip("/").rsplit("/", 1)[-1]: int(e.get("size") or 0)
                for e in listing if e.get("type") != "directory"}

    def sha256(self, rel: str, chunk: int = 1 << 20) -> str:
        h = hashlib.sha256()
        with self.fs.open(self.path(rel), "rb") as f:
            while block := f.read(chunk):
                h.update(block)
        return h.hexdigest()

    def records(self) -> dict[int, dict[str, Any]]:
        """Shard records (``index/shard-K.json``) by shard number."""
        out = {}
        for name in self.sizes("index"):
            m = _SHARD_RE.match(name)
            if m and m.group(2) == "json":
                rec = self.read_json(f"index/{name}")
                if rec is not None:
                    out[int(m.group(1))] = rec
        return out

    def tars(self) -> dict[int, int]:
        """Tar shards by number -> size in bytes."""
        return {int(m.group(1)): size for name, size in self.sizes().items()
                if (m := _SHARD_RE.match(name)) and m.group(2) == "tar"}
