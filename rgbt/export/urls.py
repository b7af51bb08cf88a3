"""Where an export reads and writes: local paths and URLs.

Input folders and files (``--rgb``, ``--thermal``, ``--masks``, ``--manifest``, ``--calibration``) are local
paths or ``file://`` URLs: the dataset reads local files (mount a bucket to read from it). The export folder
is a local path, a ``file://`` URL (resolved to a local path: the job lock, atomic renames and resume work as
on any local or shared disk), or an fsspec URL (``s3://``, ``gs://``, ...; ``rgbt.export.store``: shards
uploaded whole, no job lock). Readers take URLs too: ``shard_pipeline("s3://bucket/out")`` opens them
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
    raise ExportError(f"{source}: {what} must be a local path or a file:// URL (the dataset and the layouts read and "
                      "write local files); mount the bucket (s3fs-fuse, gcsfuse) and pass the mount path")
