"""The export job lock: a second export into a folder in use is refused, touching nothing; stale locks are taken."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import (
    WrappedDataset,
    export_source,
    folder_snapshot,
    hidden_files,
    shard_shas,
    six_samples,
    start_paused_export,
)

from rgbt.cli import main
from rgbt.errors import ExportError, ExportLockedError
from rgbt.export import export_dataset, read_manifest
from rgbt.export.lock import _proc_start


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    return int(proc.stdout)


def _write_lock(out: Path, name: str, **info) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    path.write_text(json.dumps(info))
    return path


def _locks(out: Path) -> list[str]:
    return sorted(p.name for p in out.glob(".export-*.lock"))


def test_second_export_into_a_folder_in_use_is_refused_and_touches_nothing(data, tmp_path, capsys):
    clean = tmp_path / "clean"
    export_dataset(six_samples(data), clean, samples_per_shard=3, progress=False)
    out = tmp_path / "out"
    ready, go = tmp_path / "ready", tmp_path / "go"
    proc = start_paused_export(data, out, ready, go, at=4)  # paused while writing shard 1
    try:
        (lock,) = _locks(out)
        info = json.loads((out / lock).read_text())
        assert info["pid"] == proc.pid and info["host"] == socket.gethostname()
        assert sorted(p.name for p in out.glob("shard-*")) == ["shard-000000.tar"]
        assert [p.name for p in out.iterdir() if p.name.startswith(".shard-000001.tar.")]  # its half-written shard
        before = folder_snapshot(out)
        msg = rf"another export is writing to this folder \(pid {proc.pid}, started {re.escape(info['started'])}\)"
        for kw in ({}, {"resume": True}, {"overwrite": True}, {"samples_per_shard": 2, "overwrite": True}):
            with pytest.raises(ExportLockedError, match=msg) as e:
                export_dataset(six_samples(data), out, **{"samples_per_shard": 3, **kw}, progress=False)
            assert isinstance(e.value, ExportError) and str(out) in str(e.value)
        # the command: one line, exit 2 (another plan into the same folder is refused the same way)
        args = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"),
                "--calibration", str(data / "calibration.json"), "--distance-m", "30", "--out", str(out), "--quiet"]
        assert main([*args, "--resume"]) == 2
        err = capsys.readouterr().err
        assert f"another export is writing to this folder (pid {proc.pid}, started" in err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert folder_snapshot(out) == before  # nothing of the first export was touched
    finally:
        go.write_text("go")
        _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert shard_shas(out) == shard_shas(clean) and read_manifest(out)["complete"]
    assert not hidden_files(out) and not _locks(out)  # the first export removed its lock


def test_stale_lock_of_a_dead_process_is_taken_over(data, tmp_path, capsys):
    out = tmp_path / "out"
    pid = _dead_pid()
    _write_lock(out, ".export-0-of-1.lock", pid=pid, host=socket.gethostname(), started="2024-01-01T00:00:00+00:00",
                plan_hash="x", num_shards=1, shard_index=0, token="old")
    res = export_dataset(export_source(data), out, samples_per_shard=2, progress=False)
    assert res.exit_code == 0 and res.shards_written == ["shard-000000.tar", "shard-000001.tar"]
    (note,) = res.notes
    assert "took over the stale lock .export-0-of-1.lock" in note and f"pid {pid}" in note and "no longer running" \
        in note
    assert not _locks(out) and not hidden_files(out)
    # the command prints the note
    pid = _dead_pid()
    _write_lock(out, ".export-0-of-1.lock", pid=pid, host=socket.gethostname(), started="then")
    args = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--calibration",
            str(data / "calibration.json"), "--distance-m", "30", "--out", str(out), "--samples-per-shard", "2",
            "--quiet", "--resume"]
    assert main(args) == 0
    assert f"note: {out}: took over the stale lock .export-0-of-1.lock" in capsys.readouterr().err
    assert not _locks(out)


def test_lock_of_a_reused_pid_or_broken_is_stale_another_hosts_is_not(data, tmp_path):
    ds = export_source(data)
    out = tmp_path / "out"
    me = os.getpid()
    # this pid is alive, but it is not the process that wrote the lock (another start time): stale
    _write_lock(out, ".export-0-of-1.lock", pid=me, host=socket.gethostname(), started="then", proc_start="1")
    res = export_dataset(ds, out, progress=False)
    assert "no longer running" in res.notes[0] and not _locks(out)
    # a lock its writer died writing (empty): stale
    (out / ".export-0-of-1.lock").write_text("")
    res = export_dataset(ds, out, resume=True, progress=False)
    assert "is unreadable" in res.notes[0] and not _locks(out)
    # another host's lock cannot be checked: refused, and left alone
    lock = _write_lock(out, ".export-0-of-1.lock", pid=me, host="elsewhere", started="then", plan_hash="x")
    with pytest.raises(ExportLockedError, match=r"\(pid \d+, started then, on host elsewhere\)"):
        export_dataset(ds, out, resume=True, progress=False)
    assert lock.exists()


def test_jobs_of_one_plan_with_disjoint_shards_run_side_by_side(data, tmp_path):
    ds = export_source(data)
    out = tmp_path / "out"
    export_dataset(ds, out, samples_per_shard=1, num_shards=2, shard_index=0, progress=False)
    plan_hash = json.loads((out / "index/plan.json").read_text())["plan_hash"]
    # pretend job 0 of 2 is running again (a live lock: this very process)
    live = _write_lock(out, ".export-0-of-2.lock", pid=os.getpid(), host=socket.gethostname(), started="now",
                       proc_start=_proc_start(os.getpid())[1], plan_hash=plan_hash, num_shards=2, shard_index=0)
    r1 = export_dataset(ds, out, samples_per_shard=1, num_shards=2, shard_index=1, progress=False)
    assert r1.shards_written == ["shard-000001.tar"] and not r1.notes
    for n, j in ((2, 0), (1, 0), (4, 2)):  # the same job, and jobs whose shards overlap job 0 of 2's
        with pytest.raises(ExportLockedError, match=f"pid {os.getpid()}, started now"):
            export_dataset(ds, out, samples_per_shard=1, num_shards=n, shard_index=j, resume=True, progress=False)
    assert _locks(out) == [".export-0-of-2.lock"]
    live.unlink()
    assert export_dataset(ds, out, samples_per_shard=1, resume=True, progress=False).complete


class _CtrlC(WrappedDataset):
    """Ctrl-C while reading sample ``at``."""

    def __getitem__(self, i):
        if i == self._at:
            raise KeyboardInterrupt
        return self._ds[i]


def test_lock_is_removed_on_errors_and_ctrl_c(data, tmp_path):
    ds = export_source(data)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        export_dataset(_CtrlC(ds, at=1), out, samples_per_shard=1, progress=False)
    assert not _locks(out) and not hidden_files(out)
    with pytest.raises(ExportError, match="already holds 1 finished shard"):
        export_dataset(ds, out, samples_per_shard=1, progress=False)
    assert not _locks(out)
    assert export_dataset(ds, out, samples_per_shard=1, resume=True, progress=False).shards_resumed == [
        "shard-000000.tar"]
