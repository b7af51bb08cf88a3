"""Export registered RGBT samples as WebDataset tar shards with a manifest, and read them back.

Layout of an export folder::

    OUT/shard-000000.tar     WebDataset shards; per sample KEY.image.pth (torch.save of the float32
    OUT/shard-000001.tar     (4, H, W) R, G, B, T tensor), KEY.valid.png (0/255), KEY.mask.png (labels,
    ...                      8- or 16-bit, only with masks) and KEY.json (the sample's meta)
    OUT/manifest.json        samples, shards (size, sha256), calibration, settings, skipped inputs
    OUT/calibration.json     a copy of the calibration the samples were warped with
    OUT/index/plan.json      what the export is (inputs, settings); identical for every job
    OUT/index/shard-000000.json   one record per finished shard (its samples and skipped inputs)

Work splits deterministically: sample ``i`` of the dataset always lands in tar shard
``i // samples_per_shard``, and a job run with ``num_shards=N, shard_index=j`` writes the tar shards
``k`` with ``k % N == j``. Independent jobs (cluster array tasks, separate machines on a shared
disk) can therefore export one dataset into one folder; each job rewrites ``manifest.json`` under a
lock when it finishes, and the manifest says whether every shard is there (``"complete"``).

A shard is written to a hidden temporary file, flushed to disk (fsync) and renamed into place, and
only then is its record written (the same way), so an interrupted run never leaves a partial shard
under a shard name; ``resume=True`` skips shards whose record and tar are both in place. The same
inputs give byte-identical shards.

Inputs that cannot be read (corrupt or missing files, a twin that does not exist) are skipped and
named, with the reason, in the shard records and in ``manifest.json``; the export goes on.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import re
import tarfile
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from rgbt.calibration import jsonable

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "EXPORT_SCHEMA",
    "ExportError",
    "ExportResult",
    "export_dataset",
    "dataset_for_export",
    "write_manifest",
    "read_manifest",
    "shard_paths",
    "decode_sample",
    "iter_shards",
    "load_shard",
    "shards_of_job",
]

EXPORT_SCHEMA = "rgbt.export/1"
SHARD_PATTERN = "shard-{:06d}.tar"
_SHARD_RE = re.compile(r"^shard-(\d{6,})\.(tar|json)$")
_TMP_RE = re.compile(r"^\.shard-(\d{6,})\.(tar|json)\..+\.tmp$")
_MTIME = 1_700_000_000  # fixed member time: the same inputs give byte-identical shards
_IMAGE_DTYPES = {"float32": torch.float32, "float16": torch.float16}


class ExportError(ValueError):
    """A user-facing export problem (an existing export in the way, bad settings); names the folder."""


# ---------------------------------------------------------------------------------------------- planning
def shards_of_job(total_shards: int, num_shards: int = 1, shard_index: int = 0) -> list[int]:
    """The tar shards job ``shard_index`` of ``num_shards`` writes: ``k`` with ``k % num_shards == shard_index``."""
    if num_shards < 1:
        raise ExportError(f"num_shards must be >= 1, got {num_shards}")
    if not 0 <= shard_index < num_shards:
        raise ExportError(f"shard_index must be in 0..{num_shards - 1}, got {shard_index}")
    return list(range(shard_index, total_shards, num_shards))


def _shard_range(k: int, n: int, per: int) -> range:
    return range(k * per, min((k + 1) * per, n))


def _safe_stem(name: str) -> str:
    # WebDataset splits a member name at the first dot after the last slash: keys hold no dots.
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:60] or "sample"


def _describe_inputs(dataset: Any) -> list[dict[str, Any]]:
    """One JSON-able record per dataset index: the files an ``RGBTDataset`` sample is made from."""
    pairs = getattr(dataset, "samples", None)
    out = []
    for i in range(len(dataset)):
        rec: dict[str, Any] = {"index": i}
        p = pairs[i] if pairs is not None and i < len(pairs) else None
        for name in ("rgb", "thermal", "mask"):
            v = getattr(p, name, None)
            if v is not None:
                rec[name] = str(v)
        if getattr(p, "distance_m", None) is not None:
            rec["distance_m"] = float(p.distance_m)
        stem = Path(rec["rgb"]).stem if "rgb" in rec else ""
        rec["key"] = f"{i:07d}" + (f"_{_safe_stem(stem)}" if stem else "")
        out.append(rec)
    return out


def _dumps(obj: Any) -> bytes:
    return json.dumps(jsonable(obj), sort_keys=True, separators=(",", ":")).encode()


# ---------------------------------------------------------------------------------------------- files on disk
def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.{os.getpid()}-{time.monotonic_ns()}.tmp")


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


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
        self._tar.close()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.tmp, self.final)
        _fsync_dir(self.final.parent)
        return self._hash.size, self._hash.sha.hexdigest()

    def abort(self) -> None:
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


# ---------------------------------------------------------------------------------------------- encoding
def _png(arr: np.ndarray, what: str) -> bytes:
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"cannot encode the {what} as PNG")
    return buf.tobytes()


def _encode_mask(mask: torch.Tensor) -> bytes:
    m = mask.detach().to("cpu")
    if m.dim() == 3 and m.shape[0] == 1:
        m = m[0]
    if m.is_floating_point() or m.dim() != 2:
        raise ValueError(f"mask must be an integer (H, W) tensor, got {tuple(m.shape)} {m.dtype}")
    lo, hi = (int(m.min()), int(m.max())) if m.numel() else (0, 0)
    if lo < 0 or hi > 65535:
        raise ValueError(f"mask labels {lo}..{hi} do not fit a PNG (0..65535); use a non-negative ignore_index "
                         "such as 255")
    return _png(m.numpy().astype(np.uint8 if hi <= 255 else np.uint16), "mask")


def _encode_sample(sample: dict[str, Any], key: str, image_dtype: torch.dtype) -> dict[str, bytes]:
    image = sample["image"]
    if not isinstance(image, torch.Tensor) or image.dim() != 3:
        raise ValueError(f"sample image must be a (C, H, W) tensor, got {type(image).__name__}")
    buf = io.BytesIO()
    # clone: torch.save writes the whole storage, and a view may sit on a bigger one
    torch.save(image.detach().to("cpu", image_dtype).contiguous().clone(), buf)
    files = {"image.pth": buf.getvalue()}
    valid = sample.get("valid")
    if valid is not None:
        v = valid.detach().to("cpu", torch.bool).reshape(image.shape[-2:]).numpy()
        files["valid.png"] = _png(v.astype(np.uint8) * 255, "valid mask")
    if sample.get("mask") is not None:
        files["mask.png"] = _encode_mask(sample["mask"])
    meta = dict(sample.get("meta") or {})
    meta["key"] = key
    meta["image_shape"] = list(image.shape)
    meta["image_dtype"] = str(image_dtype).replace("torch.", "")
    files["json"] = _dumps(meta)
    return files


@dataclass
class _Encoded:
    index: int
    files: dict[str, bytes] | None = None
    reason: str = ""


class _Encoder(torch.utils.data.Dataset):
    """Reads and encodes samples (in DataLoader workers); a sample that cannot be read comes back as a reason."""

    def __init__(self, dataset: Any, keys: Sequence[str], image_dtype: torch.dtype) -> None:
        self.dataset = dataset
        self.keys = list(keys)
        self.image_dtype = image_dtype

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> _Encoded:
        try:
            sample = self.dataset[i]
        except (OSError, ValueError) as e:  # ImageReadError, missing files, bad sizes: skip and name it
            return _Encoded(i, reason=str(e) or type(e).__name__)
        return _Encoded(i, _encode_sample(sample, self.keys[i], self.image_dtype))


def _identity(x: Any) -> Any:
    return x


# ---------------------------------------------------------------------------------------------- inputs
def dataset_for_export(calibration: str | Path, *, rgb_dir: str | Path | None = None,
                       thermal_dir: str | Path | None = None, manifest: str | Path | None = None,
                       masks_dir: str | Path | None = None, distance_m: float | None = None,
                       **kwargs: Any) -> tuple[Any, list[dict[str, Any]]]:
    """The ``RGBTDataset`` to export, and the inputs left out while pairing (with reasons).

    Either ``rgb_dir`` and ``thermal_dir`` (paired by name, masks found in ``masks_dir`` by name) or
    a CSV ``manifest`` (columns ``rgb``, ``thermal``, optional ``mask``, ``distance_m``; a listed file
    that does not exist is skipped when it is read). ``kwargs`` go to ``RGBTDataset``.
    """
    import warnings

    from rgbt.dataset import RGBTDataset

    if manifest is not None:
        if rgb_dir is not None or thermal_dir is not None or masks_dir is not None:
            raise ExportError("give either a manifest CSV or --rgb/--thermal (and --masks) folders, not both")
        return RGBTDataset.from_manifest(manifest, calibration, distance_m=distance_m, **kwargs), []
    if rgb_dir is None or thermal_dir is None:
        raise ExportError("give --rgb and --thermal folders (or a --manifest CSV)")
    with warnings.catch_warnings():
        # the pairing warnings become manifest entries (and the command's summary) instead
        warnings.simplefilter("ignore", UserWarning)
        ds = RGBTDataset.from_folders(rgb_dir, thermal_dir, calibration=calibration, distance_m=distance_m,
                                      masks_dir=masks_dir, **kwargs)
    skipped = [{"path": str(p), "reason": f"RGB image without a thermal twin in {thermal_dir}", "stage": "pairing"}
               for p in ds.unpaired_rgb]
    skipped += [{"path": str(p), "reason": f"thermal image without an RGB twin in {rgb_dir}", "stage": "pairing"}
                for p in ds.unpaired_thermal]
    skipped += [{"path": str(p), "reason": f"no mask with this name in {masks_dir}", "stage": "pairing"}
                for p in ds.missing_masks]
    return ds, skipped


# ---------------------------------------------------------------------------------------------- the export
@dataclass
class ExportResult:
    """What one export job did. ``exit_code``: 3 when anything in this job's part was skipped, else 0."""

    out_dir: Path
    manifest: Path
    shards_written: list[str] = field(default_factory=list)
    shards_resumed: list[str] = field(default_factory=list)
    samples_written: int = 0
    bytes_written: int = 0
    seconds: float = 0.0
    skipped: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = False

    @property
    def exit_code(self) -> int:
        return 3 if self.skipped else 0

    @property
    def samples_per_second(self) -> float:
        return self.samples_written / self.seconds if self.seconds > 0 else 0.0


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _plan_of(dataset: Any, inputs: list[dict[str, Any]], samples_per_shard: int, image_dtype: str,
             skipped_inputs: Sequence[dict[str, Any]], extra: dict[str, Any]) -> dict[str, Any]:
    cal = getattr(dataset, "calibration", None)
    settings = {
        "samples_per_shard": samples_per_shard, "image_dtype": image_dtype,
        "distance_m": getattr(dataset, "distance_m", None),
        "thermal_range": getattr(dataset, "thermal_range", None),
        "mask_frame": getattr(dataset, "mask_frame", None),
        "ignore_index": getattr(dataset, "ignore_index", None),
        "reduced_decode": getattr(dataset, "reduced_decode", None),
        "calibration_hash": cal.geometry_hash() if cal is not None else None,
        **extra,
    }
    digest = hashlib.sha256(_dumps({"schema": EXPORT_SCHEMA, "settings": settings, "inputs": inputs})).hexdigest()
    n = len(inputs)
    return {
        "schema": EXPORT_SCHEMA, "plan_hash": digest[:16], "num_inputs": n,
        "total_shards": max(1, math.ceil(n / samples_per_shard)) if n else 0,
        "settings": settings, "inputs": inputs,
        "skipped_inputs": [dict(s, stage=s.get("stage", "pairing")) for s in skipped_inputs],
    }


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
    if rec is None or rec.get("plan_hash") != plan_hash:
        return False
    tar = out / SHARD_PATTERN.format(k)
    try:
        return tar.stat().st_size == rec.get("bytes")
    except OSError:
        return False


def export_dataset(dataset: Any, out_dir: str | Path, *, samples_per_shard: int = 100, num_shards: int = 1,
                   shard_index: int = 0, workers: int = 0, resume: bool = False, overwrite: bool = False,
                   image_dtype: str = "float32", skipped_inputs: Sequence[dict[str, Any]] = (),
                   calibration_source: str | Path | None = None, progress: bool = True,
                   settings: dict[str, Any] | None = None, mp_context: str | None = "spawn") -> ExportResult:
    """Write ``dataset``'s samples into WebDataset shards in ``out_dir`` (see the module docstring).

    Args:
        dataset: a map-style dataset of sample dicts (``RGBTDataset``; its ``samples`` and
            ``calibration`` name the inputs and the calibration in the manifest). Apply no random
            augmentation here: the shards are the registered data.
        out_dir: the export folder (created).
        samples_per_shard: samples per tar shard (about 5.2 MB each for a 640x512 float32 sample).
        num_shards, shard_index: split the work into ``num_shards`` independent jobs; this one writes
            the tar shards ``k`` with ``k % num_shards == shard_index``.
        workers: DataLoader worker processes that read and encode samples (0: this process).
        mp_context: how workers start. ``"spawn"`` (default) gives them a clean process: a forked
            worker inherits the locks of the parent's OpenCV / OpenMP thread pools and can hang
            (seen with ``cv2.setNumThreads`` in a forked child after the parent ran OpenCV); it needs
            a picklable dataset (``RGBTDataset`` is) and costs a second or two per worker to start.
            ``None`` uses the DataLoader's default (fork on Linux).
        resume: skip this job's shards that are already finished.
        overwrite: write this job's shards again even if finished (each is replaced only when its new
            version is complete), and replace an export of other inputs or settings. Without
            ``resume`` or ``overwrite``, finding finished shards of this job raises ``ExportError``.
        image_dtype: ``"float32"`` (lossless) or ``"float16"`` (half the size).
        skipped_inputs: inputs left out before the dataset was built (``{"path", "reason"}`` each;
            files without a twin), recorded in the manifest.
        calibration_source: the calibration file's path, recorded in the manifest.
        progress: show a tqdm bar.
        settings: extra settings recorded in the plan (part of what identifies the export).

    Returns:
        ``ExportResult``; ``exit_code`` is 3 when anything of this job's part (or an input left out
        before the dataset) was skipped, 0 otherwise.

    Raises:
        ExportError: an existing export in ``out_dir`` would be overwritten, or bad settings.
    """
    from tqdm import tqdm

    if resume and overwrite:
        raise ExportError("pass either resume or overwrite, not both")
    if samples_per_shard < 1:
        raise ExportError(f"samples_per_shard must be >= 1, got {samples_per_shard}")
    if image_dtype not in _IMAGE_DTYPES:
        raise ExportError(f"image_dtype must be one of {', '.join(_IMAGE_DTYPES)}, got {image_dtype!r}")
    if workers < 0:
        raise ExportError(f"workers must be >= 0, got {workers}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    t0 = time.perf_counter()
    inputs = _describe_inputs(dataset)
    ignore = getattr(dataset, "ignore_index", None)
    if ignore is not None and any("mask" in r for r in inputs) and not 0 <= int(ignore) <= 65535:
        raise ExportError(f"ignore_index {ignore} cannot be stored in a PNG mask (0..65535); use e.g. 255 and "
                          "map it at training time")
    plan = _plan_of(dataset, inputs, samples_per_shard, image_dtype, skipped_inputs, settings or {})
    total = plan["total_shards"]
    mine = shards_of_job(total, num_shards, shard_index)

    def owned(k: int) -> bool:
        return k % num_shards == shard_index

    out.mkdir(parents=True, exist_ok=True)
    (out / "index").mkdir(exist_ok=True)
    records, tars, temps = _existing(out)
    old_plan = _read_json(out / "index" / "plan.json")
    same_plan = old_plan is not None and old_plan.get("plan_hash") == plan["plan_hash"]
    foreign = (old_plan is not None and not same_plan) or (old_plan is None and (tars or records
                                                                                   or (out / "manifest.json").exists()))
    if foreign and not overwrite:
        what = (f"an export of other inputs or settings (plan {old_plan.get('plan_hash')})" if old_plan
                else "shards or a manifest not written by this export")
        raise ExportError(f"{out}: holds {what}; choose another output folder, or pass --overwrite to replace it")
    done_mine = [k for k in mine if _finished(out, k, records.get(k), plan["plan_hash"])]
    if done_mine and not (resume or overwrite):
        names = ", ".join(SHARD_PATTERN.format(k) for k in done_mine[:3]) + (", ..." if len(done_mine) > 3 else "")
        raise ExportError(f"{out}: already holds {len(done_mine)} finished shard(s) of this export ({names}); "
                          "pass --resume to keep them and write the rest, or --overwrite to write them again")
    # Leftovers of an interrupted run of this job (never another job's: those belong to other shards).
    for f in temps:
        m = _TMP_RE.match(f.name)
        if m and owned(int(m.group(1))):
            with contextlib.suppress(OSError):
                f.unlink()
    if foreign and overwrite:
        # Replace the other export's shards that this job owns; other jobs replace theirs.
        for k in sorted(set(records) | tars):
            if owned(k) and (k >= total or records.get(k, {}).get("plan_hash") != plan["plan_hash"]):
                for f in (out / SHARD_PATTERN.format(k), out / "index" / f"shard-{k:06d}.json"):
                    with contextlib.suppress(FileNotFoundError):
                        f.unlink()
                records.pop(k, None)
    _atomic_write(out / "index" / "plan.json", _dumps(plan))
    cal = getattr(dataset, "calibration", None)
    if cal is not None:
        from rgbt.calibration import save_calibration

        save_calibration(cal, out / "calibration.json")
    if calibration_source is not None:
        _atomic_write(out / "index" / "calibration_source.txt", str(calibration_source).encode())

    pending = [k for k in mine if overwrite or k not in done_mine]
    result = ExportResult(out, out / "manifest.json")
    result.shards_resumed = [SHARD_PATTERN.format(k) for k in mine if k not in pending]
    for k in mine:
        if k not in pending:
            result.skipped.extend(records[k].get("skipped", []))
    n = len(inputs)
    keys = [r["key"] for r in inputs]
    order = [i for k in pending for i in _shard_range(k, n, samples_per_shard)]
    bar = tqdm(total=len(order), desc=f"export {out.name}" + (f" [{shard_index}/{num_shards}]" if num_shards > 1
                                                               else ""),
               unit="sample", disable=not progress, dynamic_ncols=True)
    encoder = _Encoder(dataset, keys, _IMAGE_DTYPES[image_dtype])
    loader = torch.utils.data.DataLoader(encoder, batch_size=None, sampler=order, num_workers=workers,
                                         collate_fn=_identity, persistent_workers=False,
                                         multiprocessing_context=mp_context if workers > 0 and order else None)
    stream = iter(loader)
    try:
        for k in pending:
            name = SHARD_PATTERN.format(k)
            writer = _ShardWriter(out / name)
            samples, skipped = [], []
            try:
                for i in _shard_range(k, n, samples_per_shard):
                    enc = next(stream)
                    if enc.index != i:  # the DataLoader keeps the sampler's order
                        raise RuntimeError(f"export got sample {enc.index}, expected {i}")
                    if enc.files is None:
                        skipped.append({**{x: inputs[i][x] for x in ("rgb", "thermal", "mask") if x in inputs[i]},
                                        "index": i, "reason": enc.reason, "stage": "read", "shard": name})
                    else:
                        for ext, data in enc.files.items():
                            writer.add(f"{keys[i]}.{ext}", data)
                        samples.append({"key": keys[i], "index": i})
                    bar.update(1)
                size, sha = writer.commit()
            except BaseException:
                writer.abort()
                raise
            record = {"schema": EXPORT_SCHEMA, "plan_hash": plan["plan_hash"], "shard": name, "index": k,
                      "bytes": size, "sha256": sha, "samples": samples, "skipped": skipped}
            _atomic_write(out / "index" / f"shard-{k:06d}.json", _dumps(record))
            result.shards_written.append(name)
            result.samples_written += len(samples)
            result.bytes_written += size
            result.skipped.extend(skipped)
    finally:
        bar.close()
        del stream
    result.skipped = [*plan["skipped_inputs"], *result.skipped]
    result.seconds = time.perf_counter() - t0
    manifest = write_manifest(out)
    result.complete = bool(manifest["complete"])
    return result


# ---------------------------------------------------------------------------------------------- manifest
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
        inputs = plan["inputs"]
        shards, samples, skipped, missing = [], [], [], []
        for k in range(plan["total_shards"]):
            rec = records.get(k)
            if not _finished(out, k, rec, plan["plan_hash"]):
                missing.append(SHARD_PATTERN.format(k))
                continue
            assert rec is not None
            shards.append({"name": rec["shard"], "index": k, "samples": len(rec["samples"]), "bytes": rec["bytes"],
                           "sha256": rec["sha256"]})
            for s in rec["samples"]:
                src = inputs[s["index"]]
                samples.append({**{x: src[x] for x in ("rgb", "thermal", "mask", "distance_m") if x in src},
                                "key": s["key"], "index": s["index"], "shard": rec["shard"]})
            skipped.extend(rec["skipped"])
        settings = plan["settings"]
        src = _read_text(out / "index" / "calibration_source.txt")
        manifest = {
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
            "files": {"image.pth": f"torch.save of the {settings['image_dtype']} (4, H, W) tensor R, G, B, T",
                      "valid.png": "uint8, 255 where both cameras see the pixel",
                      "mask.png": "integer labels (8- or 16-bit), ignore_index where not valid (with masks only)",
                      "json": "the sample's meta"},
            "calibration": {"hash": settings.get("calibration_hash"),
                            "file": "calibration.json" if (out / "calibration.json").exists() else None,
                            "source": src},
            "settings": settings,
            "shards": shards,
            "missing_shards": missing,
            "samples": samples,
            "skipped": [*plan["skipped_inputs"], *skipped],
        }
        _atomic_write(out / "manifest.json", json.dumps(jsonable(manifest), indent=1).encode())
    return manifest


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text()
    except OSError:
        return None


def read_manifest(out_dir: str | Path) -> dict[str, Any]:
    """Load ``OUT/manifest.json`` (``ExportError`` naming the file when it is missing or broken)."""
    p = Path(out_dir)
    p = p / "manifest.json" if p.is_dir() else p
    m = _read_json(p)
    if m is None or m.get("schema") != EXPORT_SCHEMA:
        raise ExportError(f"{p}: not an rgbt export manifest (missing, unreadable or another schema)")
    return m


# ---------------------------------------------------------------------------------------------- reading back
def shard_paths(source: str | Path | Iterable[str | Path]) -> list[Path]:
    """Tar shards of an export folder (those its manifest lists, else ``shard-*.tar``), a tar, or a list."""
    if isinstance(source, (str, Path)):
        p = Path(source)
        if p.is_dir():
            if (p / "manifest.json").exists():
                return [p / s["name"] for s in read_manifest(p)["shards"]]
            return sorted(f for f in p.iterdir() if _SHARD_RE.match(f.name) and f.suffix == ".tar")
        return [p]
    return [Path(s) for s in source]


def _decode_png(data: bytes, what: str) -> np.ndarray:
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f"cannot decode {what} PNG")
    return arr


def decode_sample(files: dict[str, Any]) -> dict[str, Any]:
    """One exported sample from its raw files (``{"image.pth": bytes, "json": bytes, ...}``).

    Works on what plain ``tarfile`` reading gives and on ``webdataset``'s raw samples
    (``wds.WebDataset(urls).map(decode_sample)``). Returns a sample like ``RGBTDataset``'s:
    ``"image"`` float32 (C, H, W), ``"valid"`` bool (1, H, W), ``"mask"`` int64 (H, W) when exported,
    ``"meta"`` dict; ``"__key__"`` (and ``"__url__"``) pass through.
    """
    out: dict[str, Any] = {k: v for k, v in files.items() if k.startswith("__")}
    raw = files.get("image.pth")
    if raw is None:
        raise ValueError(f"sample {files.get('__key__')!r} has no image.pth")
    image = raw if isinstance(raw, torch.Tensor) else torch.load(io.BytesIO(raw), map_location="cpu",
                                                                 weights_only=True)
    if isinstance(image, dict):
        image = image["image"]
    out["image"] = image.to(torch.float32)
    if files.get("valid.png") is not None:
        v = _decode_png(files["valid.png"], "valid")
        out["valid"] = torch.from_numpy(v > 0)[None]
    if files.get("mask.png") is not None:
        out["mask"] = torch.from_numpy(_decode_png(files["mask.png"], "mask").astype(np.int64))
    meta = files.get("json")
    out["meta"] = meta if isinstance(meta, dict) else (json.loads(meta) if meta is not None else {})
    return out


def iter_shards(source: str | Path | Iterable[str | Path], *, decode: bool = True) -> Iterator[dict[str, Any]]:
    """Samples of tar shards, read with plain ``tarfile`` (no webdataset needed).

    Args:
        source: an export folder, one tar, or a list of tars.
        decode: decode each sample (``decode_sample``); False yields the raw ``{ext: bytes}`` files.
    """
    for path in shard_paths(source):
        current: dict[str, Any] = {}
        with tarfile.open(path, "r:") as tar:
            for member in tar:
                if not member.isfile():
                    continue
                base = member.name.rsplit("/", 1)[-1]
                key, _, ext = base.partition(".")
                if current and current["__key__"] != key:
                    yield decode_sample(current) if decode else current
                    current = {}
                if not current:
                    current = {"__key__": key, "__url__": str(path)}
                f = tar.extractfile(member)
                current[ext] = f.read() if f is not None else b""
        if current:
            yield decode_sample(current) if decode else current


def load_shard(path: str | Path, *, decode: bool = True) -> list[dict[str, Any]]:
    """All samples of one tar shard (``iter_shards`` of it)."""
    return list(iter_shards([Path(path)], decode=decode))
