"""The Ray engine: the same shard plan, one Ray task per pending shard, written by the same writer.

``export_dataset(..., engine="ray")`` (``rgbt export --engine ray``) puts the dataset and the input records
in Ray's object store once and starts one task per pending shard; each task reads and encodes its samples
(``_Encoder``, as a local worker does) and writes the tar atomically and then its record
(``rgbt.export.shard.write_one_shard``). The bytes are the local engine's: the same plan, the same encoder,
the same writer.

Why tasks and not Ray Data: a shard is the unit the plan, resume and the manifest are built on, and it has
to be written in one piece by one process (temporary file, fsync, rename, record). A Ray Data pipeline
repartitions rows into blocks of its own choosing and writes files named by itself, so keeping "sample
``i`` lands in shard ``i // samples_per_shard``" and "a shard is complete or absent" would mean fighting it.
Tasks give exactly that, and Ray's retries do the rest.

Failures:
- a worker process killed mid-shard: Ray retries the task (``max_retries``); the retry first removes the
  killed attempt's temporary file, so exactly one shard is written and its record once;
- the driver killed: every task that finished has written its shard and record, so ``resume=True`` (on
  any engine) keeps them and redoes the rest; the manifest is written once, by the driver, at the end;
- an error in a task (a bad setting, a bug) stops the export with that error; finished shards stay.

The export folder is one that every node can write: a shared file system or a mount (a local path or
``file://`` URL), or an fsspec URL (``s3://``, ``gs://``: each task uploads its shard, ``rgbt.export.store``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import rgbt
from rgbt.export.encode import Scoring
from rgbt.export.plan import _shard_range
from rgbt.export.shard import write_one_shard
from rgbt.export.store import _Store
from rgbt.utils import optional_import

__all__ = ["ENGINES", "MAX_RETRIES"]

ENGINES = ("local", "ray")
MAX_RETRIES = 3  # attempts after a worker process died (killed, out of memory, its node lost)


_IN_WORKER: dict[str, tuple[Any, Any]] = {}  # this worker process's copy of the export's dataset and inputs


def _shard_task(refs: list[Any], out: str | _Store, k: int, plan_hash: str, samples_per_shard: int,
                dtype: str, scoring: Scoring | None = None) -> dict[str, Any]:
    """One Ray task: write shard ``k`` and its record (a local path, or an fsspec store); returns the record.

    ``refs`` holds the object refs of the dataset and the input records (in a list, so Ray does not
    resolve them for every task): a worker process fetches them once per export and keeps that copy,
    with the sampling grids it builds, for the export's next shards, as a DataLoader worker does.
    """
    key = refs[0].hex()
    if key not in _IN_WORKER:
        ray = optional_import("ray", "export --engine ray runs the shards on a Ray cluster")
        _IN_WORKER.clear()
        _IN_WORKER[key] = (ray.get(refs[0]), ray.get(refs[1]))
    dataset, inputs = _IN_WORKER[key]
    return write_one_shard(dataset, out if isinstance(out, _Store) else Path(out), k, inputs, plan_hash,
                           samples_per_shard, dtype, scoring)


def _runtime_env() -> dict[str, Any]:
    """Workers import this rgbt (a source checkout too): its folder goes first on their ``PYTHONPATH``."""
    here = str(Path(rgbt.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH", "")) if p)
    return {"env_vars": {"PYTHONPATH": path}}


def _connect(ray: Any, address: str | None) -> bool:
    """Join the cluster at ``address`` (or the running one, or start one); True when this call started Ray."""
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"runtime_env": _runtime_env()}
    if address is None or address == "local":  # starting a local Ray (ray:// clients take no such settings)
        kwargs.update(include_dashboard=False, configure_logging=False)
    ray.init(address=address, **kwargs)
    return True


def _cause(ray: Any, error: BaseException) -> BaseException:
    """The task's own exception (an ``ExportError`` stays one) instead of Ray's wrapper, where there is one."""
    if isinstance(error, ray.exceptions.RayTaskError):
        cause = getattr(error, "cause", None)
        if isinstance(cause, BaseException):
            return cause
    return error


def _write_pending_ray(dataset: Any, out: Path | _Store, plan: dict[str, Any], inputs: list[dict[str, Any]],
                       pending: list[int], bar: Any, *, dtype: str, samples_per_shard: int,
                       address: str | None, scoring: Scoring | None = None) -> Iterator[dict[str, Any]]:
    """Write the ``pending`` shards as Ray tasks; yields each record (in shard order) once all are written.

    The progress bar advances by a shard's samples as each task finishes.
    """
    if not pending:
        return iter(())
    ray = optional_import("ray", "export --engine ray runs the shards on a Ray cluster",
                          hint=", or export with engine='local'")
    started = _connect(ray, address)
    try:
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_shard_task)
        shared = [ray.put(dataset), ray.put(inputs)]
        where = out if isinstance(out, _Store) else str(out)
        refs = {task.remote(shared, where, k, plan["plan_hash"], samples_per_shard, dtype, scoring): k for k in pending}
        records: dict[int, dict[str, Any]] = {}
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    k = refs.pop(ref)
                    try:
                        records[k] = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - re-raised as the task's own exception
                        raise _cause(ray, e) from None
                    bar.update(len(_shard_range(k, len(inputs), samples_per_shard)))
        finally:
            for ref in refs:  # an error or Ctrl-C: the shards not written yet are redone by --resume
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()
    return iter([records[k] for k in sorted(records)])
