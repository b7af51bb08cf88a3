"""The job lock: one export job at a time writes a given set of shards into a folder.

Each job holds ``OUT/.export-J-of-N.lock`` while it runs (``J`` = shard index, ``N`` = number of jobs),
created atomically (``O_CREAT | O_EXCL``) and holding its pid, host, start time and the shards it writes.
A second job whose shards overlap a running job's (the same job started twice, or another split of
the folder), or a job of another plan while one runs, is refused with ``ExportLockedError`` before it
touches anything. Jobs of one plan that write disjoint shards (``--num-shards N --shard-index J``) run
side by side. The lock is removed when the job ends, also on an error or Ctrl-C; a lock left by a
killed process (its pid no longer alive on this host, or reused by another process) is stale and is
taken over with a note. A lock of another host cannot be checked and counts as alive.

The checks and the creation happen under the manifest's ``flock`` (``OUT/index/.lock``), so two jobs
started at the same moment cannot both take over one stale lock.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from rgbt.errors import ExportLockedError
from rgbt.export.plan import shards_of_job
from rgbt.export.writer import _locked

__all__: list[str] = []

_LOCK_RE = re.compile(r"^\.export-(\d+)-of-(\d+)\.lock$")


def _lock_path(out: Path, num_shards: int, shard_index: int) -> Path:
    return out / f".export-{shard_index}-of-{num_shards}.lock"


def _proc_start(pid: int) -> tuple[str, str] | None:
    """(state, start time in clock ticks) of a process from ``/proc`` (None where there is no ``/proc``)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2:].split()
    return (fields[0], fields[19]) if len(fields) > 19 else None


def _alive(info: dict[str, Any]) -> bool:
    """Whether the process that wrote a lock still runs (a lock of another host counts as alive)."""
    if info.get("host") != socket.gethostname():
        return True
    pid = info.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        pass
    proc = _proc_start(pid)
    if proc is None:
        return True
    state, start = proc
    if state in ("Z", "X"):  # killed, not yet reaped by its parent
        return False
    return info.get("proc_start") in (None, start)  # another start time: the pid was reused


def _read_lock(path: Path) -> dict[str, Any] | None:
    """A lock's content; ``{}`` when it is broken (its writer died while writing it); None when gone."""
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _describe(info: dict[str, Any]) -> str:
    where = "" if info.get("host") == socket.gethostname() else f", on host {info.get('host')}"
    return f"pid {info.get('pid')}, started {info.get('started')}{where}"


@dataclass
class _JobLock:
    """This job's lock file; ``notes`` says which stale locks it took over."""

    path: Path
    token: str
    notes: list[str] = field(default_factory=list)

    def release(self) -> None:
        """Remove the lock file if it is still this job's."""
        info = _read_lock(self.path)
        if info is not None and info.get("token") == self.token:
            with contextlib.suppress(OSError):
                self.path.unlink()


def _in_the_way(info: dict[str, Any], name: str, mine: set[int], plan: dict[str, Any], mine_name: str) -> bool:
    """Whether a lock's job writes shards of this job, or belongs to another plan."""
    if name == mine_name or info.get("plan_hash") != plan["plan_hash"]:
        return True
    try:
        theirs = shards_of_job(plan["total_shards"], int(info["num_shards"]), int(info["shard_index"]))
    except (KeyError, TypeError, ValueError):
        return True
    return bool(mine & set(theirs))


def _acquire(out: Path, plan: dict[str, Any], num_shards: int, shard_index: int) -> _JobLock:
    """Take this job's lock, or raise ``ExportLockedError`` naming the running export in the way."""
    mine = set(shards_of_job(plan["total_shards"], num_shards, shard_index))
    path = _lock_path(out, num_shards, shard_index)
    lock = _JobLock(path, secrets.token_hex(8))
    with _locked(out / "index" / ".lock"):
        for f in sorted(out.iterdir()):
            if not _LOCK_RE.match(f.name):
                continue
            info = _read_lock(f)
            if info is None:
                continue
            if info and _alive(info):
                if _in_the_way(info, f.name, mine, plan, path.name):
                    raise ExportLockedError(
                        f"{out}: another export is writing to this folder ({_describe(info)}); wait for it to "
                        f"finish, or remove {f.name} there if that process is gone")
            elif f.name == path.name or _in_the_way(info, f.name, mine, plan, path.name):
                with contextlib.suppress(FileNotFoundError):
                    f.unlink()
                what = f"{_describe(info)}, is no longer running" if info else "is unreadable"
                lock.notes.append(f"{out}: took over the stale lock {f.name} of an interrupted export ({what})")
        me = os.getpid()
        proc = _proc_start(me)
        info = {"pid": me, "host": socket.gethostname(),
                "started": datetime.now().astimezone().isoformat(timespec="seconds"), "started_unix": time.time(),
                "proc_start": proc[1] if proc else None, "token": lock.token, "plan_hash": plan["plan_hash"],
                "num_shards": num_shards, "shard_index": shard_index}
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:  # a job that did not take the flock (another host on a shared disk)
            raise ExportLockedError(f"{out}: another export is writing to this folder "
                                    f"({_describe(_read_lock(path) or {})})") from None
        try:
            os.write(fd, json.dumps(info).encode())
            os.fsync(fd)
        finally:
            os.close(fd)
    return lock


@contextlib.contextmanager
def job_lock(out: Path, plan: dict[str, Any], num_shards: int, shard_index: int) -> Iterator[_JobLock]:
    """Hold this job's lock in ``out`` (created) for the block; released on leaving it, also on errors."""
    out.mkdir(parents=True, exist_ok=True)
    lock = _acquire(out, plan, num_shards, shard_index)
    try:
        yield lock
    finally:
        lock.release()
