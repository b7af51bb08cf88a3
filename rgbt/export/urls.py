"""Where an export reads and writes: local paths and fsspec URLs.

The export folder and the input folders are local paths or ``file://`` URLs (resolved to local paths, so
the job lock, atomic renames and resume work as on any local or shared disk). Object stores (``s3://``,
``gs://``) have no atomic rename and no exclusive create, which the export's bookkeeping relies on: mount
them (s3fs-fuse, gcsfuse, a cluster's shared file system) and pass the mount path, or export to a local
folder and copy the finished shards up (they are immutable files: ``fsspec``'s ``put`` or ``gsutil cp``).
Readers take URLs directly: ``shard_pipeline("s3://bucket/out/shard-{000000..000099}.tar")`` opens them
through fsspec where its backend (``s3fs``, ``gcsfs``) is installed, and ``ray.data.read_webdataset``
reads them with pyarrow's file systems.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote, urlparse

from rgbt.errors import ExportError

__all__ = ["is_url", "local_path"]

_URL_RE = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


def is_url(source: object) -> bool:
    """Whether ``source`` is a URL (``scheme://...``) rather than a plain path."""
    return isinstance(source, str) and bool(_URL_RE.match(source))


def local_path(source: str | Path, what: str) -> Path:
    """A local path or ``file://`` URL as a ``Path``; other URLs raise ``ExportError`` saying what to do.

    Args:
        source: ``"out"``, ``Path("out")``, ``"file:///data/out"`` (``"file://localhost/data/out"``).
        what: what the path is, for the message ("the export folder").
    """
    if not is_url(source):
        return Path(source)
    parsed = urlparse(str(source))
    if parsed.scheme == "file" and parsed.netloc in ("", "localhost"):
        return Path(unquote(parsed.path))
    raise ExportError(f"{source}: {what} must be a local path or a file:// URL ({parsed.scheme}:// has no atomic "
                      "rename for the export's bookkeeping); mount the bucket (s3fs-fuse, gcsfuse) and pass the "
                      "mount path, or export locally and copy the finished shards up")
