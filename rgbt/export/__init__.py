"""Export registered RGBT samples as WebDataset tar shards with a manifest, and read them back.

Layout of an export folder::

    OUT/shard-000000.tar     WebDataset shards (format 2); per sample KEY.rgb.npy (3, H, W) and
    OUT/shard-000001.tar     KEY.thermal.npy (H, W) (plain .npy, no pickle: 8-bit RGB and thermal at its
    ...                      source precision by default), KEY.valid.png (0/255), KEY.mask.png (labels,
                             8- or 16-bit, only with masks) and KEY.json (the sample's meta, with
                             "encoding": value = (stored - offset) / divisor gives the dataset's floats)
    OUT/manifest.json        samples, shards (size, sha256), calibration, settings, skipped inputs
    OUT/calibration.json     a copy of the calibration the samples were warped with
    OUT/scores.png           the registration scores' distribution (an export with score / min_score)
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
inputs give byte-identical shards. Each finished shard's size and sha256 are in its record and in the
manifest: ``resume=True`` redoes a shard whose tar no longer matches them, ``iter_shards(...,
verify=True)`` refuses to read one, and ``verify_export`` (``rgbt verify OUT``) checks a whole folder.
While a job runs it holds a lock file in the folder (``rgbt.export.lock``): the same job started
twice is refused with ``ExportLockedError`` and leaves the first untouched.

Format 1 shards (``KEY.image.pth``, a torch pickle) are still read, with the weights-only unpickler. The
same plan runs on a Ray cluster with ``engine="ray"`` (``distributed``: one task per shard, the same bytes),
and ``shard_pipeline`` (``training``) reads shards for training on many nodes; ``export_layout``
(``layouts``) writes the MFNet / RTFNet and CMX / Sigma folder layouts instead of shards.

Inputs that cannot be read (corrupt or missing files, a twin that does not exist) are skipped and
named, with the reason, in the shard records and in ``manifest.json``; the export goes on.

Modules: ``plan`` (the plan, which shards a job writes), ``inputs`` (the dataset and its input records),
``encode`` (a sample's files), ``writer`` (atomic shard and file writes, the manifest lock), ``lock`` (the
job lock: one export at a time per set of shards), ``folder`` (what a folder holds), ``manifest`` (the JSON
export manifest), ``reader`` (reading back, ``verify=True``), ``verify`` (a folder against its manifest),
``run`` (``export_dataset``), ``shard`` (one shard and its record, on any engine), ``distributed`` (the
Ray engine), ``urls`` (paths and URLs), ``store`` and ``remote`` (an export folder on an fsspec URL such
as ``s3://``: shards uploaded whole, no job lock), ``training`` (``shard_pipeline``), ``layouts``
(``export_layout``), ``scores`` (the registration scores of an export: the manifest's summary, ``scores.png``).

Per-sample geometry (``RGBTDataset(geometry="metadata", depth_dir=...)``, ``rgbt export --geometry``): each
sample's plane is in its json (``plane``, ``geometry``) and its manifest row (``distance_m``, ``plane_normal``,
``plane_source``). ``score=True`` / ``min_score=S`` (``--score`` / ``--min-score S``) add each sample's
registration score and residual shift (``score``, ``shift_px``), leave out the samples below ``S`` (skipped
rows of stage ``"score"``, exit code 3) and draw ``OUT/scores.png``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rgbt.errors import ExportError

if TYPE_CHECKING:  # static tools see every name
    from rgbt.export.distributed import ENGINES
    from rgbt.export.encode import FORMAT_VERSION, IMAGE_DTYPES
    from rgbt.export.inputs import dataset_for_export
    from rgbt.export.layouts import LAYOUTS, LayoutResult, assign_splits, export_layout, parse_split
    from rgbt.export.manifest import read_export_manifest, read_manifest, write_manifest
    from rgbt.export.plan import EXPORT_SCHEMA, shards_of_job
    from rgbt.export.reader import decode_sample, iter_shards, load_shard, shard_paths
    from rgbt.export.run import ExportResult, export_dataset
    from rgbt.export.scores import plot_scores, score_summary
    from rgbt.export.training import shard_pipeline, shard_urls, to_training_sample
    from rgbt.export.urls import local_path
    from rgbt.export.verify import VerifyResult, verify_export

# Names -> the submodule that defines them, imported on first use (PEP 562): reading a manifest or verifying a
# folder (``rgbt report``, ``rgbt verify``) does not load torch, which encoding and reading samples need.
_LAZY = {
    "ENGINES": "rgbt.export.distributed",
    "FORMAT_VERSION": "rgbt.export.encode",
    "IMAGE_DTYPES": "rgbt.export.encode",
    "dataset_for_export": "rgbt.export.inputs",
    "LAYOUTS": "rgbt.export.layouts",
    "LayoutResult": "rgbt.export.layouts",
    "assign_splits": "rgbt.export.layouts",
    "export_layout": "rgbt.export.layouts",
    "parse_split": "rgbt.export.layouts",
    "read_export_manifest": "rgbt.export.manifest",
    "read_manifest": "rgbt.export.manifest",
    "write_manifest": "rgbt.export.manifest",
    "EXPORT_SCHEMA": "rgbt.export.plan",
    "shards_of_job": "rgbt.export.plan",
    "decode_sample": "rgbt.export.reader",
    "iter_shards": "rgbt.export.reader",
    "load_shard": "rgbt.export.reader",
    "shard_paths": "rgbt.export.reader",
    "ExportResult": "rgbt.export.run",
    "export_dataset": "rgbt.export.run",
    "plot_scores": "rgbt.export.scores",
    "score_summary": "rgbt.export.scores",
    "shard_pipeline": "rgbt.export.training",
    "shard_urls": "rgbt.export.training",
    "to_training_sample": "rgbt.export.training",
    "local_path": "rgbt.export.urls",
    "VerifyResult": "rgbt.export.verify",
    "verify_export": "rgbt.export.verify",
}


__all__ = [
    "EXPORT_SCHEMA",
    "ExportError",
    "ExportResult",
    "export_dataset",
    "dataset_for_export",
    "write_manifest",
    "read_manifest",
    "read_export_manifest",
    "shard_paths",
    "decode_sample",
    "iter_shards",
    "load_shard",
    "shards_of_job",
    "verify_export",
    "VerifyResult",
    "ENGINES",
    "FORMAT_VERSION",
    "IMAGE_DTYPES",
    "LAYOUTS",
    "LayoutResult",
    "assign_splits",
    "export_layout",
    "parse_split",
    "shard_pipeline",
    "shard_urls",
    "to_training_sample",
    "local_path",
    "plot_scores",
    "score_summary",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
