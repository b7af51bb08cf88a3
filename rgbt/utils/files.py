"""Files on disk, one implementation each: listing image files, atomic writes, JSON reads, JSON-safe values."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rgbt.errors import CalibrationError, RgbtError

__all__ = [
    "IMAGE_SUFFIXES",
    "atomic_write_bytes",
    "atomic_write_text",
    "fsync_dir",
    "jsonable",
    "list_images",
    "read_json_file",
    "read_text_file",
]

# every image file ending rgbt reads (detection, pairing, calibrate-camera, the dataset's masks)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".bmp", ".webp")


def list_images(folder: str | Path, suffixes: tuple[str, ...] = IMAGE_SUFFIXES, *,
                missing: Callable[[Path], Exception] | None = None) -> list[Path]:
    """The image files directly inside ``folder``, sorted by name.

    One rule everywhere: regular files whose lower-cased suffix is in ``suffixes``; hidden files (a name
    starting with ".", e.g. macOS ``._x.jpg`` resource forks and our own temporary files) are skipped.

    Args:
        folder: the folder to list.
        suffixes: lower-case endings with the dot.
        missing: builds the error raised when ``folder`` is not a folder (it gets the path); ``None``
            returns an empty list instead.
    """
    p = Path(folder)
    if not p.is_dir():
        if missing is None:
            return []
        raise missing(p)
    return sorted(q for q in p.iterdir()
                  if not q.name.startswith(".") and q.suffix.lower() in suffixes and q.is_file())


def fsync_dir(path: str | Path) -> None:
    """Flush a folder's entries (a rename) to disk; a no-op where folders cannot be opened."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes, *, fsync: bool = True, tmp: Path | None = None) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Readers never see half a file, and an existing file is replaced only once the new one is complete; on
    any error (or an interrupt) the temporary file is removed and ``path`` is untouched. The file gets the
    umask's default permissions (it is meant to be shared), not ``mkstemp``'s 0600.

    Args:
        path: the file to write; its folder is created.
        data: the bytes.
        fsync: flush the file and the folder's entry to disk before returning (survives a power cut).
        tmp: the temporary file's path (same folder); default a unique hidden name ``.NAME.XXXX.tmp``.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if tmp is None:
        fd, name = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
        tmp_path = Path(name)
        f = os.fdopen(fd, "wb")
    else:
        tmp_path = Path(tmp)
        f = open(tmp_path, "wb")  # noqa: SIM115 - closed below, before the rename
    try:
        with f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise
    if fsync:
        fsync_dir(p.parent)
    return p


def atomic_write_text(path: str | Path, text: str, *, fsync: bool = False) -> Path:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode(), fsync=fsync)


def read_text_file(path: str | Path, what: str, error: type[RgbtError] = CalibrationError) -> str:
    """The text of a file; a missing or unreadable one raises ``error`` naming the file ("cannot read WHAT file")."""
    p = Path(path)
    try:
        return p.read_text()
    except OSError as e:
        raise error(f"{p}: cannot read {what} file ({e.strerror or e})") from None


def read_json_file(path: str | Path, what: str, error: type[RgbtError] = CalibrationError) -> Any:
    """Parse a JSON file; a missing/unreadable file or bad JSON raises ``error`` naming the file.

    Args:
        path: the file.
        what: what the file is, in words ("calibration", "export manifest").
        error: the named error class to raise.
    """
    p = Path(path)
    text = read_text_file(p, what, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{p}: not valid JSON ({e})") from None


def jsonable(x: Any) -> Any:
    """Make ``x`` JSON-safe, recursively: arrays and tensors to lists, numpy scalars to numbers, paths to
    strings, non-finite floats to None (JSON has no infinity: a plane at infinity is null)."""
    t = type(x)  # the common leaves first, by exact type: long lists of numbers are most of a calibration's errors
    if t is float:
        return x if math.isfinite(x) else None
    if t is int or t is str or t is bool or x is None:
        return x
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, np.ndarray) and (x.dtype.kind in "biu" or (x.dtype.kind == "f" and np.isfinite(x).all())):
        return x.tolist()  # already JSON-safe numbers: no walk over every element
    if hasattr(x, "tolist") and callable(x.tolist):  # numpy arrays, torch tensors
        return jsonable(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, (str, int, bool)):
        return x
    return str(x)
