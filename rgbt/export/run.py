"""``export_dataset``: one export job, from checking the folder to the rebuilt manifest.

Steps: check the settings, describe the inputs and make the plan, check what the folder already holds
(another export, finished shards of this one, leftovers of an interrupted run), write the plan files,
then read, encode and write this job's pending shards one by one, each shard's record after its tar.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from rgbt.calibration import save_calibration
from rgbt.errors import ExportError, PlotDependencyError
from rgbt.export.distributed import ENGINES, _write_pending_ray
from rgbt.export.encode import IMAGE_DTYPES, Scoring, _Encoder
from rgbt.export.folder import _existing, _finished, _mismatch, _read_json
from rgbt.export.inputs import _describe_inputs, _strict
from rgbt.export.lock import job_lock
from rgbt.export.manifest import write_manifest
from rgbt.export.plan import _TMP_RE, SHARD_PATTERN, _dumps, _plan_of, _shard_range, refuse_finished, shards_of_job
from rgbt.export.remote import _prepare_store, _store_of, _write_store_plan_files, write_store_manifest
from rgbt.export.scores import SCORE_PLOT, plot_scores
from rgbt.export.shard import _publish, _save_record, _write_shard
from rgbt.export.store import _Store
from rgbt.export.urls import local_path
from rgbt.export.writer import _atomic_write
from rgbt.utils.loader import pass_through

__all__ = ["ExportResult", "export_dataset"]


@dataclass
class ExportResult:
    """What one export job did. ``exit_code``: 3 when anything in this job's part was skipped, else 0."""

    out_dir: Path | str  # a str for an fsspec URL
    manifest: Path | str
    shards_written: list[str] = field(default_factory=list)
    shards_resumed: list[str] = field(default_factory=list)
    samples_written: int = 0
    bytes_written: int = 0
    seconds: float = 0.0
    skipped: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = False
    notes: list[str] = field(default_factory=list)
    registration: dict[str, Any] | None = None  # the manifest's score summary (an export that scores)
    score_plot: Path | str | None = None  # OUT/scores.png when drawn

    @property
    def exit_code(self) -> int:
        return 3 if self.skipped else 0

    @property
    def samples_per_second(self) -> float:
        return self.samples_written / self.seconds if self.seconds > 0 else 0.0


@dataclass(frozen=True)
class _Job:
    """The settings of one export job (what ``export_dataset`` was asked)."""

    samples_per_shard: int
    num_shards: int
    shard_index: int
    workers: int
    resume: bool
    overwrite: bool
    dtype: str
    progress: bool
    mp_context: str | None
    engine: str
    ray_address: str | None
    scoring: Scoring | None = None


def export_dataset(dataset: Any, out_dir: str | Path, *, samples_per_shard: int = 100, num_shards: int = 1,
                   shard_index: int = 0, workers: int = 0, resume: bool = False, overwrite: bool = False,
                   dtype: str | None = None, image_dtype: str | None = None,
                   skipped_inputs: Sequence[dict[str, Any]] = (), calibration_source: str | Path | None = None,
                   progress: bool = True, settings: dict[str, Any] | None = None, mp_context: str | None = "spawn",
                   engine: str = "local", ray_address: str | None = None, score: bool = False,
                   min_score: float | None = None) -> ExportResult:
    """Write ``dataset``'s samples into WebDataset shards in ``out_dir`` (see ``rgbt.export``).

    Args:
        dataset: a map-style dataset of sample dicts (``RGBTDataset``; its ``samples`` and
            ``calibration`` name the inputs and the calibration in the manifest). Apply no random
            augmentation here: the shards are the registered data.
        out_dir: the export folder (created): a path, a ``file://`` URL, or an fsspec URL (``s3://``,
            ``gs://``, ... with its backend installed: ``rgbt.export.store``; no job lock there).
        samples_per_shard: samples per tar shard (about 1.6 MB each for a 640x512 compact sample with
            16-bit thermal, 5.2 MB as float32).
        num_shards, shard_index: split the work into ``num_shards`` independent jobs; this one writes
            the tar shards ``k`` with ``k % num_shards == shard_index``.
        workers: local engine: DataLoader worker processes that read and encode samples (0: this process).
        mp_context: how local workers start. ``"spawn"`` (default) gives them a clean process: a forked
            worker inherits the locks of the parent's OpenCV / OpenMP thread pools and can hang
            (seen with ``cv2.setNumThreads`` in a forked child after the parent ran OpenCV); it needs
            a picklable dataset (``RGBTDataset`` is) and costs a second or two per worker to start.
            ``None`` uses the DataLoader's default (fork on Linux).
        resume: skip this job's shards that are already finished: their record is there and the tar has
            the record's size and sha256 (a shard that differs is written again, with a note).
        overwrite: write this job's shards again even if finished (each is replaced only when its new
            version is complete), and replace an export of other inputs or settings. Without
            ``resume`` or ``overwrite``, finding finished shards of this job raises ``ExportError``.
        dtype: ``"compact"`` (default: RGB 8-bit, thermal at its source precision: 8- or 16-bit counts,
            float32 for float sources), ``"float32"`` (lossless) or ``"float16"``. ``image_dtype`` is
            the old name of the same setting.
        skipped_inputs: inputs left out before the dataset was built (``{"path", "reason"}`` each;
            files without a twin), recorded in the manifest.
        calibration_source: the calibration file's path, recorded in the manifest.
        progress: show a tqdm bar.
        settings: extra settings recorded in the plan (part of what identifies the export).
        engine: ``"local"`` (this process and its DataLoader workers) or ``"ray"``: one Ray task per
            pending shard on a Ray cluster (``rgbt.export.distributed``); the same plan and the same bytes.
        ray_address: the cluster to join with ``engine="ray"`` (``"auto"``, ``"ray://HOST:10001"``,
            ``"HOST:6379"``); None joins the running one (``RAY_ADDRESS``) or starts a local one.
        score: each sample's registration score and residual shift (``rgbt.score``, ~0.1 s per 640x512
            sample) in its json and manifest row, their summary in the manifest's ``"registration"`` and
            ``OUT/scores.png`` (with matplotlib). Also on with ``min_score`` or an ``RGBTDataset(score=True)``
            (whose scores are reused).
        min_score: leave out samples scoring below it (or without a score), named with their score in the
            manifest's ``skipped`` (stage ``"score"``); they make ``exit_code`` 3.

    Returns:
        ``ExportResult``; ``exit_code`` is 3 when anything of this job's part (or an input left out
        before the dataset) was skipped, 0 otherwise.

    While it runs, the job holds a lock file in ``out_dir`` (``rgbt.export.lock``): a second export
    writing the same shards there is refused, and a lock left by a killed run is taken over (a note
    in ``ExportResult.notes``). A dataset with ``on_error="skip"`` is read with ``"raise"`` here, so
    unreadable inputs are skipped and named instead of replaced.

    Raises:
        ExportError: an existing export in ``out_dir`` would be overwritten, bad settings, or this job has no
            shard to write (``shard_index`` at or past the number of shards; nothing is written);
            ``ExportLockedError`` (a subclass) when another export is writing these shards there.
        MissingDependencyError: ``engine="ray"`` without ray installed (``pip install 'rgbt[ray]'``).
    """
    scores = score or min_score is not None or getattr(dataset, "score", False) is True
    job = _Job(samples_per_shard, num_shards, shard_index, workers, resume, overwrite,
               _pick_dtype(dtype, image_dtype), progress, mp_context, engine, ray_address,
               Scoring(_check_min_score(min_score)) if scores else None)
    _check_settings(job)
    store = _store_of(out_dir)
    out = local_path(out_dir, "the export folder") if store is None else None
    if out is not None and out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    t0 = time.perf_counter()
    dataset = _strict(dataset)
    inputs = _describe_inputs(dataset)
    _check_ignore_index(dataset, inputs)
    plan = _plan_of(dataset, inputs, samples_per_shard, job.dtype, skipped_inputs,
                    {**(settings or {}), **(job.scoring.settings() if job.scoring else {})})
    mine = shards_of_job(plan["total_shards"], num_shards, shard_index)
    if not mine:
        raise ExportError(_no_shards_message(plan["total_shards"], len(inputs), job))
    if store is not None:
        return _export_to_store(dataset, store, plan, inputs, mine, job, calibration_source, t0)
    assert out is not None
    result = ExportResult(out, out / "manifest.json")
    with job_lock(out, plan, num_shards, shard_index) as lock:
        result.notes.extend(lock.notes)
        _run_job(dataset, out, plan, inputs, mine, result, job, calibration_source)
        result.skipped = [*plan["skipped_inputs"], *result.skipped]
        result.seconds = time.perf_counter() - t0
        manifest = write_manifest(out)
        _score_plot(manifest, out / SCORE_PLOT, lambda data: _atomic_write(out / SCORE_PLOT, data), result)
        if result.registration is None:  # an export without scores replaced one with scores (--overwrite)
            with contextlib.suppress(FileNotFoundError):
                (out / SCORE_PLOT).unlink()
    result.complete = bool(manifest["complete"])
    return result


def _check_min_score(min_score: float | None) -> float | None:
    if min_score is None:
        return None
    if not 0.0 <= float(min_score) <= 1.0:
        raise ExportError(f"min_score must be in [0, 1] (the registration score's range), got {min_score}")
    return float(min_score)


def _score_plot(manifest: dict[str, Any], where: Path | str, write: Any, result: ExportResult) -> None:
    """``scores.png`` of an export that scored its samples (``rgbt.export.scores``), and its summary."""
    result.registration = manifest.get("registration")
    if result.registration is None:
        return
    try:
        write(plot_scores(manifest))
    except PlotDependencyError as e:
        result.notes.append(f"{SCORE_PLOT} not drawn: {e}")
        return
    result.score_plot = where


def _no_shards_message(total: int, n_samples: int, job: _Job) -> str:
    """Why job ``shard_index`` of ``num_shards`` has no tar shard to write (one line)."""
    work = f"only shard indices 0..{total - 1} have work" if total > 1 else (
        "only shard index 0 has work" if total == 1 else "no job has work")
    fewer = f"; use {total} job(s) or fewer" if total else ""
    smaller = ", or fewer samples per shard" if total and job.samples_per_shard > 1 else ""
    return (f"export job {job.shard_index} of {job.num_shards} has no shard to write: {n_samples} sample(s) at "
            f"{job.samples_per_shard} per shard make {total} shard(s), so {work}; nothing written{fewer}{smaller}")


def _pick_dtype(dtype: str | None, image_dtype: str | None) -> str:
    if dtype is not None and image_dtype is not None and dtype != image_dtype:
        raise ExportError(f"dtype {dtype!r} and image_dtype {image_dtype!r} differ; image_dtype is the old name "
                          "of dtype, pass one")
    return dtype or image_dtype or "compact"


def _export_to_store(dataset: Any, store: _Store, plan: dict[str, Any], inputs: list[dict[str, Any]], mine: list[int],
                     job: _Job, calibration_source: str | Path | None, t0: float) -> ExportResult:
    """``export_dataset`` into an fsspec folder (``rgbt.export.store``): no job lock, shards uploaded whole."""
    result = ExportResult(store.url, f"{store.url}/manifest.json")
    result.notes.append(f"{store.url}: no job lock on an object store; run one export job per set of shards there "
                        "at a time")
    records, done_mine = _prepare_store(store, plan, mine, job.num_shards, job.shard_index, job.resume,
                                        job.overwrite, result.notes)
    _write_store_plan_files(store, plan, dataset, calibration_source)
    _write_all(dataset, store, plan, inputs, mine, records, done_mine, result, job)
    result.skipped = [*plan["skipped_inputs"], *result.skipped]
    result.seconds = time.perf_counter() - t0
    manifest = write_store_manifest(store)
    _score_plot(manifest, f"{store.url}/{SCORE_PLOT}", lambda data: store.write(SCORE_PLOT, data), result)
    result.complete = bool(manifest["complete"])
    return result


def _run_job(dataset: Any, out: Path, plan: dict[str, Any], inputs: list[dict[str, Any]], mine: list[int],
             result: ExportResult, job: _Job, calibration_source: str | Path | None) -> None:
    """Check the folder, write the plan files and this job's pending shards (the job lock is held)."""
    records, done_mine = _prepare_folder(out, plan, mine, job.num_shards, job.shard_index, job.resume, job.overwrite,
                                         result.notes)
    _write_plan_files(out, plan, dataset, calibration_source)
    _write_all(dataset, out, plan, inputs, mine, records, done_mine, result, job)


def _write_all(dataset: Any, out: Path | _Store, plan: dict[str, Any], inputs: list[dict[str, Any]], mine: list[int],
               records: dict[int, dict[str, Any]], done_mine: list[int], result: ExportResult, job: _Job) -> None:
    """Write this job's pending shards on its engine (a progress bar in this process) and count them."""
    pending = [k for k in mine if job.overwrite or k not in done_mine]
    result.shards_resumed = [SHARD_PATTERN.format(k) for k in mine if k not in pending]
    for k in mine:
        if k not in pending:
            result.skipped.extend(records[k].get("skipped", []))
    name = out.url.rsplit("/", 1)[-1] if isinstance(out, _Store) else out.name
    desc = f"export {name}" + (f" [{job.shard_index}/{job.num_shards}]" if job.num_shards > 1 else "")
    bar = tqdm(total=sum(len(_shard_range(k, len(inputs), job.samples_per_shard)) for k in pending), desc=desc,
               unit="sample", disable=not job.progress, dynamic_ncols=True)
    try:
        if job.engine == "ray":
            records_out = _write_pending_ray(dataset, out, plan, inputs, pending, bar, dtype=job.dtype,
                                             samples_per_shard=job.samples_per_shard, address=job.ray_address,
                                             scoring=job.scoring)
        elif isinstance(out, _Store):
            records_out = _write_pending_to_store(dataset, out, plan, inputs, pending, bar, job)
        else:
            records_out = _write_pending(dataset, out, plan, inputs, pending, bar, job)
        for record in records_out:
            result.shards_written.append(record["shard"])
            result.samples_written += len(record["samples"])
            result.bytes_written += record["bytes"]
            result.skipped.extend(record["skipped"])
    finally:
        bar.close()


def _check_settings(job: _Job) -> None:
    if job.resume and job.overwrite:
        raise ExportError("pass either resume or overwrite, not both")
    if job.samples_per_shard < 1:
        raise ExportError(f"samples_per_shard must be >= 1, got {job.samples_per_shard}")
    if job.dtype not in IMAGE_DTYPES:
        raise ExportError(f"dtype must be one of {', '.join(IMAGE_DTYPES)}, got {job.dtype!r}")
    if job.workers < 0:
        raise ExportError(f"workers must be >= 0, got {job.workers}")
    if job.engine not in ENGINES:
        raise ExportError(f"engine must be one of {', '.join(ENGINES)}, got {job.engine!r}")


def _check_ignore_index(dataset: Any, inputs: list[dict[str, Any]]) -> None:
    """Masks are stored as PNGs: the label of pixels outside the valid region must fit one."""
    ignore = getattr(dataset, "ignore_index", None)
    if ignore is not None and any("mask" in r for r in inputs) and not 0 <= int(ignore) <= 65535:
        raise ExportError(f"ignore_index {ignore} cannot be stored in a PNG mask (0..65535); use e.g. 255 and "
                          "map it at training time")


def _prepare_folder(out: Path, plan: dict[str, Any], mine: list[int], num_shards: int, shard_index: int,
                    resume: bool, overwrite: bool, notes: list[str]) -> tuple[dict[int, dict[str, Any]], list[int]]:
    """Refuse to destroy what ``out`` holds unless asked; clear this job's leftovers.

    Returns the shard records found and this job's shards that are already finished (with ``resume``:
    whose tar also has its record's sha256; the others are written again and named in ``notes``).
    """
    total = plan["total_shards"]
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
    refuse_finished(out, done_mine, resume, overwrite)
    if resume:
        for k in list(done_mine):
            name = SHARD_PATTERN.format(k)
            why = _mismatch(out / name, records[k]["bytes"], records[k].get("sha256"), "its record")
            if why is not None:
                done_mine.remove(k)
                notes.append(f"{out / name}: {why}; written again")
    # Leftovers of an interrupted run of this job (never another job's: those belong to other shards).
    for f in temps:
        m = _TMP_RE.match(f.name)
        if m and int(m.group(1)) % num_shards == shard_index:
            with contextlib.suppress(OSError):
                f.unlink()
    if foreign and overwrite:
        # Replace the other export's shards that this job owns; other jobs replace theirs.
        for k in sorted(set(records) | tars):
            if k % num_shards == shard_index and (k >= total
                                                  or records.get(k, {}).get("plan_hash") != plan["plan_hash"]):
                for f in (out / SHARD_PATTERN.format(k), out / "index" / f"shard-{k:06d}.json"):
                    with contextlib.suppress(FileNotFoundError):
                        f.unlink()
                records.pop(k, None)
    return records, done_mine


def _write_plan_files(out: Path, plan: dict[str, Any], dataset: Any, calibration_source: str | Path | None) -> None:
    """``index/plan.json``, a copy of the calibration, and where the calibration came from."""
    _atomic_write(out / "index" / "plan.json", _dumps(plan))
    cal = getattr(dataset, "calibration", None)
    if cal is not None:
        save_calibration(cal, out / "calibration.json")
    if calibration_source is not None:
        _atomic_write(out / "index" / "calibration_source.txt", str(calibration_source).encode())


def _write_pending_to_store(dataset: Any, store: _Store, plan: dict[str, Any], inputs: list[dict[str, Any]],
                            pending: list[int], bar: Any, job: _Job) -> Iterator[dict[str, Any]]:
    """The local engine into a store: each shard written to a local temporary folder, then uploaded."""
    with tempfile.TemporaryDirectory(prefix="rgbt-export-") as tmp:
        yield from _write_pending(dataset, Path(tmp), plan, inputs, pending, bar, job,
                                  publish=lambda record: _publish(store, Path(tmp), record))


def _write_pending(dataset: Any, out: Path, plan: dict[str, Any], inputs: list[dict[str, Any]], pending: list[int],
                   bar: Any, job: _Job, publish: Any = None) -> Iterator[dict[str, Any]]:
    """Read and encode the samples of the ``pending`` shards in order (in ``workers`` processes) and write them.

    Yields each shard's record once the shard and its record are written (``publish(record)`` instead of
    writing the record into ``out``: the store's upload).
    """
    per = job.samples_per_shard
    n = len(inputs)
    keys = [r["key"] for r in inputs]
    order = [i for k in pending for i in _shard_range(k, n, per)]
    encoder = _Encoder(dataset, keys, job.dtype, job.scoring)
    loader = torch.utils.data.DataLoader(encoder, batch_size=None, sampler=order, num_workers=job.workers,
                                         collate_fn=pass_through, persistent_workers=False,
                                         multiprocessing_context=job.mp_context if job.workers > 0 and order else None)
    stream = iter(loader)
    try:
        for k in pending:
            record = _write_shard(out, k, _shard_range(k, n, per), stream, inputs, plan["plan_hash"], bar)
            if publish is None:
                _save_record(out, record)
            else:
                publish(record)
            yield record
    finally:
        del stream
