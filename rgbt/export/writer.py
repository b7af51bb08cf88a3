"""Writing an export's files so a reader never sees half of one: tar shards, small files, the manifest lock.

A shard is written to a hidden temporary file (``.shard-000001.tar.PID-NS.tmp``), flushed to disk
(fsync) and renamed into place; small files (plan, shard records, manifest) go the same way through
``rgbt.utils.atomic_write_bytes``. Tar members carry a fixed time, owner and mode, so the same inputs give
byte-identical shards.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tarfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rgbt.utils import atomic_write_bytes, fsync_dir

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

__all__: list[str] = []

_MTIME = 1_700_000_000  # fixed member time: the same inputs give byte-identical shards


def _tmp_name(final: Path) -> Path:
    """The temporary file a write of ``final`` goes through (``rgbt.export.plan._TMP_RE`` matches it)."""
    return final.with_name(f".{final.name}.{os.getpid()}-{time.monotonic_ns()}.tmp")


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file, fsync'd, renamed into place."""
    atomic_write_bytes(path, data, fsync=True, tmp=_tmp_name(path))


class _HashingWriter(io.RawIOBase):
    """A write-only file that hashes what passes through (the shard's sha256 without a second read)."""

    def __init__(self, f: Any) -> None:
        self._f = f
        self.sha = hashlib.sha256()
        self.size = 0

    def writable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.size

    def write(self, b: Any) -> int:
        mv = memoryview(b)
        self._f.write(mv)
        self.sha.update(mv)
        self.size += mv.nbytes
        return mv.nbytes


class _ShardWriter:
    """Write one tar shard to a temporary file; ``commit`` makes it appear complete or not at all."""

    def __init__(self, final: Path) -> None:
        self.final = final
        self.tmp = _tmp_name(final)
        self._file = open(self.tmp, "wb")  # noqa: SIM115 - closed in commit/abort
        try:
            self._hash = _HashingWriter(self._file)
            self._tar = tarfile.open(fileobj=self._hash, mode="w", format=tarfile.PAX_FORMAT)  # noqa: SIM115
        except BaseException:
            self._file.close()
            self.tmp.unlink(missing_ok=True)
            raise

    def add(self, name: str, data: bytes) -> None:
        info = tarfile.TarInfo(name)
        info.size = len(data)
        info.mtime = _MTIME
        info.mode = 0o644
        info.uid = info.gid = 0
        info.uname = info.gname = ""
        self._tar.addfile(info, io.BytesIO(data))

    def commit(self) -> tuple[int, str]:
        """Finish the tar, flush it to disk and rename it into place; returns its (size in bytes, sha256)."""
        self._tar.close()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.tmp, self.final)
        fsync_dir(self.final.parent)
        return self._hash.size, self._hash.sha.hexdigest()

    def abort(self) -> None:
        """Drop the unfinished shard (its temporary file)."""
        with contextlib.suppress(Exception):
            self._file.close()
        with contextlib.suppress(OSError):
            self.tmp.unlink()


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock (POSIX ``flock``) so concurrent jobs write the manifest in turn."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        if fcntl is not None:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)
