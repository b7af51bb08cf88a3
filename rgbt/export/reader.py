"""Reading an export back: shard paths, samples from plain ``tarfile`` or webdataset's raw samples.

Format 2 shards (``KEY.rgb.npy``, ``KEY.thermal.npy``) are read with ``allow_pickle=False`` and scaled back
to the dataset's float values as each sample's ``json`` says (``meta["encoding"]``); format 1 shards
(``KEY.image.pth``) are still read, with torch's weights-only unpickler. Neither ever runs code from a shard.

A shard that cannot be read raises ``ShardError`` naming the shard file and the member
(``"OUT/shard-000001.tar: member '0000003_x.json': not valid JSON ..."``); with ``verify=True`` a
shard whose size or sha256 differs from the export manifest's raises ``ShardChecksumError`` before any
of its samples is yielded.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import tarfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.errors import ExportError, ShardChecksumError, ShardError
from rgbt.export.folder import _mismatch
from rgbt.export.manifest import read_export_manifest
from rgbt.export.plan import _SHARD_RE
from rgbt.export.urls import is_url, local_path

__all__ = ["decode_sample", "iter_shards", "load_shard", "shard_paths"]

_GLOBAL_RE = re.compile(r"GLOBAL ([\w.]+)")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_DTYPES = ("uint8", "uint16", "float16", "float32")
_NPY_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...]]] = {}  # npy header -> (dtype, shape), per process


def shard_paths(source: str | Path | Iterable[str | Path]) -> list[Path]:
    """Tar shards of an export folder (those its manifest lists, else ``shard-*.tar``), a tar, or a list.

    Local paths and ``file://`` URLs; read other URLs (``s3://``) with ``shard_pipeline`` or Ray Data.
    """
    if isinstance(source, (str, Path)):
        if is_url(source) and not str(source).lower().startswith("file://"):
            raise ShardError(f"{source}: iter_shards reads local files; read URLs with rgbt.export.shard_pipeline "
                             "(fsspec) or ray.data.read_webdataset")
        p = local_path(source, "the shards")
        if p.is_dir():
            if (p / "manifest.json").exists():
                return [p / s["name"] for s in read_export_manifest(p)["shards"]]
            return sorted(f for f in p.iterdir() if _SHARD_RE.match(f.name) and f.suffix == ".tar")
        return [p]
    return [Path(s) for s in source]


def _where(files: dict[str, Any], members: dict[str, str] | None, ext: str) -> str:
    """``"SHARD: member 'KEY.EXT'"`` (or ``"sample 'KEY': member ..."`` without a shard) for an error message."""
    key = files.get("__key__")
    name = members.get(ext) if members and ext in members else f"{key}.{ext}"
    url = files.get("__url__")
    return f"{url}: member {name!r}" if url is not None else f"sample {key!r}: member {name!r}"


def _load_tensor(data: bytes, where: str) -> Any:
    """``torch.load`` with ``weights_only=True``, its failures as one short ``ShardError``."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "Detected pickle protocol ..." on foreign payloads
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        m = _GLOBAL_RE.search(str(e))
        if m:
            raise ShardError(f"{where}: refuses to unpickle code (the payload asks for {m.group(1)}); rgbt "
                             "shards hold plain tensors, so this member was not written by rgbt") from None
        raise ShardError(f"{where}: not a tensor written by torch.save (refused by the weights-only "
                         "unpickler)") from None
    except Exception as e:  # noqa: BLE001 - torch.load raises many kinds on garbage (zip, EOF, runtime errors)
        raise ShardError(f"{where}: not a tensor written by torch.save ({type(e).__name__}: {str(e)[:120]})") from None


def _decode_png(data: Any, where: str, size: tuple[int, int]) -> np.ndarray:
    """A PNG member of the (w, h) ``size`` of the sample's image; its header is checked before decoding."""
    if isinstance(data, np.ndarray):  # already decoded (webdataset)
        arr = data
    else:
        if not isinstance(data, (bytes, bytearray, memoryview)) or bytes(data[:8]) != _PNG_MAGIC or len(data) < 24:
            raise ShardError(f"{where}: cannot decode it as a PNG image (no PNG header)")
        claimed = (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big"))
        if claimed != size:
            raise ShardError(f"{where}: a {claimed[0]}x{claimed[1]} PNG for a {size[0]}x{size[1]} image")
        try:
            arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            arr = None
        if arr is None:
            raise ShardError(f"{where}: cannot decode it as a PNG image (corrupt)")
    if arr.shape[:2] != (size[1], size[0]):
        raise ShardError(f"{where}: a {arr.shape[1]}x{arr.shape[0]} mask for a {size[0]}x{size[1]} image")
    return arr


def _decode_meta(meta: Any, where: str) -> dict[str, Any]:
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        try:
            meta = json.loads(meta)
        except (TypeError, ValueError) as e:
            raise ShardError(f"{where}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise ShardError(f"{where}: not a JSON object (a {type(meta).__name__})")
    return meta


def _plain_npy(data: Any) -> np.ndarray | None:
    """A version-1.0 ``.npy`` of one of ``_NPY_DTYPES`` as a view of ``data`` (no copy, no pickle); None otherwise.

    The header (a dict literal) is parsed by numpy once per distinct header: the shards of one export
    repeat a handful of them. Anything else goes to ``np.load(..., allow_pickle=False)``.
    """
    if not isinstance(data, bytes) or len(data) < 10 or data[:8] != b"\x93NUMPY\x01\x00":
        return None
    end = 10 + int.from_bytes(data[8:10], "little")
    key = data[10:end]
    hit = _NPY_HEADERS.get(key)
    if hit is None:
        try:
            fp = io.BytesIO(data[:end])
            np.lib.format.read_magic(fp)
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        except ValueError:
            return None
        if fortran or dtype.name not in _NPY_DTYPES or dtype.byteorder == ">":
            return None
        hit = (dtype, tuple(shape))
        if len(_NPY_HEADERS) < 256:
            _NPY_HEADERS[key] = hit
    dtype, shape = hit
    count = int(np.prod(shape)) if shape else 1
    if len(data) - end != count * dtype.itemsize:
        return None
    return np.frombuffer(data, dtype, count, offset=end).reshape(shape)


def _load_npy(data: Any, where: str) -> np.ndarray:
    """A ``.npy`` member read with ``allow_pickle=False`` (an object array or pickle inside is refused)."""
    if isinstance(data, np.ndarray):  # already decoded (webdataset, Ray Data: both load .npy without pickles)
        arr = data
    elif (plain := _plain_npy(data)) is not None:
        arr = plain
    else:
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except ValueError as e:
            if "pickle" in str(e):
                raise ShardError(f"{where}: refuses to unpickle it (an object array; rgbt shards hold plain "
                                 "numbers, so this member was not written by rgbt)") from None
            raise ShardError(f"{where}: not a .npy array ({str(e)[:120]})") from None
        except Exception as e:  # noqa: BLE001 - np.load raises many kinds on garbage (EOF, bad header)
            raise ShardError(f"{where}: not a .npy array ({type(e).__name__}: {str(e)[:120]})") from None
    if arr.dtype.name not in _NPY_DTYPES:
        raise ShardError(f"{where}: holds a {arr.dtype} array, not one of {', '.join(_NPY_DTYPES)}")
    return arr


def _scale_into(out: np.ndarray, arr: np.ndarray, enc: Any, where: str) -> None:
    """``out[...] = (stored - offset) / divisor`` in float32 (the dataset's float values), as ``encoding`` says."""
    if not isinstance(enc, dict) or enc.get("dtype") != arr.dtype.name:
        raise ShardError(f"{where}: a {arr.dtype} array whose encoding the sample's json does not give "
                         f"(got {enc!r})")
    try:
        offset, divisor = float(enc["offset"]), float(enc["divisor"])
    except (KeyError, TypeError, ValueError):
        raise ShardError(f"{where}: encoding {enc!r} needs numeric 'offset' and 'divisor'") from None
    if not divisor > 0:
        raise ShardError(f"{where}: encoding divisor must be > 0, got {divisor}")
    # one pass each, float32 throughout: (float32(q) - float32(offset)) / float32(divisor), as RGBTDataset computes
    if offset != 0.0:
        np.subtract(arr, np.float32(offset), out=out, dtype=np.float32)
        src: np.ndarray = out
    else:
        src = arr
    if divisor != 1.0:
        np.divide(src, np.float32(divisor), out=out, dtype=np.float32)
    elif src is not out:
        out[...] = src


def _image_v2(files: dict[str, Any], members: dict[str, str] | None, meta: dict[str, Any]) -> torch.Tensor:
    """The float32 (C, H, W) image of a format-2 sample: ``rgb.npy`` (C-1, H, W) and ``thermal.npy`` (H, W)."""
    enc = meta.get("encoding") if isinstance(meta.get("encoding"), dict) else {}
    arrays = []
    for ext, ndim in (("rgb.npy", 3), ("thermal.npy", 2)):
        where = _where(files, members, ext)
        if files.get(ext) is None:
            have = ", ".join(sorted(k for k in files if not k.startswith("__"))) or "nothing"
            raise ShardError(f"{where}: missing (sample {files.get('__key__')!r} has {have})")
        arr = _load_npy(files[ext], where)
        if arr.ndim != ndim:
            want = "(C, H, W)" if ndim == 3 else "(H, W)"
            raise ShardError(f"{where}: holds an array of shape {arr.shape}, not {want}")
        arrays.append(arr)
    rgb, thermal = arrays
    if rgb.shape[1:] != thermal.shape:
        raise ShardError(f"{_where(files, members, 'thermal.npy')}: {tuple(thermal.shape)} does not match the "
                         f"RGB's {tuple(rgb.shape[1:])}")
    out = np.empty((rgb.shape[0] + 1, *thermal.shape), np.float32)
    _scale_into(out[:-1], rgb, enc.get("rgb"), _where(files, members, "rgb.npy"))
    _scale_into(out[-1], thermal, enc.get("thermal"), _where(files, members, "thermal.npy"))
    return torch.from_numpy(out)


def _image_v1(files: dict[str, Any], members: dict[str, str] | None) -> torch.Tensor:
    """The float32 (C, H, W) image of a format-1 sample (``image.pth``, loaded weights-only)."""
    raw = files["image.pth"]
    where = _where(files, members, "image.pth")
    image = raw if isinstance(raw, torch.Tensor) else _load_tensor(raw, where)
    if isinstance(image, dict) and isinstance(image.get("image"), torch.Tensor):
        image = image["image"]
    if not isinstance(image, torch.Tensor):
        raise ShardError(f"{where}: holds a {type(image).__name__}, not an image tensor")
    if image.dim() != 3:
        raise ShardError(f"{where}: holds a tensor of shape {tuple(image.shape)}, not a (C, H, W) image")
    return image.to(torch.float32)


def _decode(files: dict[str, Any], members: dict[str, str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {k: v for k, v in files.items() if k.startswith("__")}
    meta = _decode_meta(files.get("json"), _where(files, members, "json"))
    if files.get("image.pth") is not None and files.get("rgb.npy") is None:
        image = _image_v1(files, members)
    else:
        image = _image_v2(files, members, meta)
    out["image"] = image
    size = (image.shape[2], image.shape[1])
    if files.get("valid.png") is not None:
        v = _decode_png(files["valid.png"], _where(files, members, "valid.png"), size)
        out["valid"] = torch.from_numpy(v > 0)[None]
    if files.get("mask.png") is not None:
        out["mask"] = torch.from_numpy(_decode_png(files["mask.png"], _where(files, members, "mask.png"), size)
                                       .astype(np.int64))
    out["meta"] = meta
    return out


def decode_sample(files: dict[str, Any]) -> dict[str, Any]:
    """One exported sample from its raw files (``{"rgb.npy": bytes, "thermal.npy": bytes, "json": bytes, ...}``).

    Works on what plain ``tarfile`` reading gives, on ``webdataset``'s raw or ``.decode()``d samples
    (``wds.WebDataset(urls).map(decode_sample)``) and on ``ray.data.read_webdataset`` rows; format-1
    samples (``"image.pth"``) too. Returns a sample like ``RGBTDataset``'s:
    ``"image"`` float32 (C, H, W), ``"valid"`` bool (1, H, W), ``"mask"`` int64 (H, W) when exported,
    ``"meta"`` dict; ``"__key__"`` (and ``"__url__"``) pass through.

    Raises:
        ShardError: a missing or malformed member (no image, an array that is not a plain ``.npy`` of
            numbers or a tensor, a payload that would run code, an undecodable PNG, a ``.json`` that is
            not a JSON object), naming the shard (``__url__``) and the member.
    """
    return _decode(files, None)


def _raw_samples(path: Path) -> Iterator[tuple[dict[str, Any], dict[str, str]]]:
    """The raw files of each sample of one tar (and their member names), its read errors as ``ShardError``."""
    current: dict[str, Any] = {}
    members: dict[str, str] = {}
    try:
        with tarfile.open(path, "r:") as tar:
            for member in tar:
                if not member.isfile():
                    continue
                base = member.name.rsplit("/", 1)[-1]
                key, _, ext = base.partition(".")
                if current and current["__key__"] != key:
                    yield current, members
                    current, members = {}, {}
                if not current:
                    current = {"__key__": key, "__url__": str(path)}
                f = tar.extractfile(member)
                current[ext] = f.read() if f is not None else b""
                members[ext] = member.name
    except FileNotFoundError:
        raise ShardError(f"{path}: no such shard file") from None
    except (tarfile.TarError, EOFError, OSError) as e:
        at = f" (after member {next(reversed(members.values()))!r})" if members else ""
        raise ShardError(f"{path}: not a readable tar shard{at}: {e}") from None
    if current:
        yield current, members


class _Expected:
    """The size and sha256 the export manifest beside each shard records for it (``verify=True``)."""

    def __init__(self) -> None:
        self._by_folder: dict[Path, tuple[Path, dict[str, dict[str, Any]]] | None] = {}

    def check(self, path: Path) -> None:
        folder = path.parent
        if folder not in self._by_folder:
            manifest = folder / "manifest.json"
            try:
                m = read_export_manifest(manifest)
            except ExportError:
                self._by_folder[folder] = None
            else:
                self._by_folder[folder] = (manifest, {s["name"]: s for s in m.get("shards", [])})
        found = self._by_folder[folder]
        entry = found[1].get(path.name) if found else None
        if found is None or entry is None:
            raise ShardChecksumError(f"{path}: cannot verify it: no export manifest beside it lists this shard")
        why = _mismatch(path, entry.get("bytes"), entry.get("sha256"))
        if why is not None:
            raise ShardChecksumError(f"{path}: does not match the export manifest {found[0]}: {why}")


def iter_shards(source: str | Path | Iterable[str | Path], *, decode: bool = True,
                verify: bool = False) -> Iterator[dict[str, Any]]:
    """Samples of tar shards, read with plain ``tarfile`` (no webdataset needed).

    Args:
        source: an export folder, one tar, or a list of tars.
        decode: decode each sample (``decode_sample``); False yields the raw ``{ext: bytes}`` files.
        verify: before reading each shard, check its size and sha256 against the export manifest in
            its folder (one extra read of the file).

    Raises:
        ShardError: a shard that is missing or not a tar, or a malformed member (named).
        ShardChecksumError: with ``verify``, a shard that differs from its manifest entry or that no
            manifest lists; raised before any sample of that shard is yielded.
    """
    expected = _Expected() if verify else None
    for path in shard_paths(source):
        if expected is not None:
            expected.check(path)
        for files, members in _raw_samples(path):
            yield _decode(files, members) if decode else files


def load_shard(path: str | Path, *, decode: bool = True, verify: bool = False) -> list[dict[str, Any]]:
    """All samples of one tar shard (``iter_shards`` of it; ``verify`` as there)."""
    return list(iter_shards([Path(path)], decode=decode, verify=verify))
