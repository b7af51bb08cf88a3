"""An export never destroys what is there unless asked; interrupted runs leave no partial shard and resume."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
from helpers import (
    REPO,
    InterruptedDataset,
    export_source,
    hidden_files,
    sha256_of,
    shard_shas,
    six_samples,
)

from rgbt.cli import main
from rgbt.export import ExportError, export_dataset, iter_shards, read_manifest


# ---------------------------------------------------------------------------------------------- never destroy
def _shard_files(out, links):
    """{shard name: (inode, mtime_ns, sha256)}; each shard is also hard-linked into ``links``, so that its inode
    stays taken: a shard written again (a new file renamed into place) cannot get the same inode back."""
    links.mkdir(exist_ok=True)
    res = {}
    for p in out.glob("shard-*.tar"):
        st = p.stat()
        link = links / f"{p.name}.{st.st_ino}"
        if not link.exists():
            os.link(p, link)
        res[p.name] = (st.st_ino, st.st_mtime_ns, sha256_of(p))
    return res


def test_existing_export_is_kept_unless_asked(data, tmp_path, capsys):
    """Refusals and --resume leave every shard as it was (same file, same bytes); --overwrite writes each again,
    byte-identical. "Written again" is a new file in place (another inode), not a newer mtime: that needs no
    timestamp resolution from the filesystem."""
    ds = export_source(data)
    out, links = tmp_path / "out", tmp_path / "links"
    export_dataset(ds, out, samples_per_shard=1, progress=False)
    before = _shard_files(out, links)
    assert len(before) == 3
    with pytest.raises(ExportError, match="--resume"):
        export_dataset(ds, out, samples_per_shard=1, progress=False)
    args = ["export", "--rgb", str(data / "clean/rgb"), "--thermal", str(data / "clean/thermal"), "--calibration",
            str(data / "calibration.json"), "--distance-m", "30", "--out", str(out), "--samples-per-shard", "1",
            "--quiet"]
    assert main(args) == 2 and "already holds 3 finished shard" in capsys.readouterr().err
    assert _shard_files(out, links) == before
    # other settings into the same folder: refused, even with --resume
    with pytest.raises(ExportError, match="other inputs or settings"):
        export_dataset(ds, out, samples_per_shard=2, resume=True, progress=False)
    assert _shard_files(out, links) == before
    # --resume keeps them all
    res = export_dataset(ds, out, samples_per_shard=1, resume=True, progress=False)
    assert res.shards_written == [] and len(res.shards_resumed) == 3 and res.exit_code == 0
    assert _shard_files(out, links) == before
    # --overwrite writes them again: byte-identical, each a new file
    assert main([*args, "--overwrite"]) == 0
    after = _shard_files(out, links)
    assert all(after[k][2] == before[k][2] and after[k][0] != before[k][0] for k in before)
    # --overwrite with other settings replaces the export
    res = export_dataset(ds, out, samples_per_shard=2, overwrite=True, progress=False)
    assert sorted(p.name for p in out.glob("shard-*.tar")) == ["shard-000000.tar", "shard-000001.tar"]
    assert read_manifest(out)["complete"] and res.samples_written == 3
    with pytest.raises(ExportError, match="not both"):
        export_dataset(ds, out, resume=True, overwrite=True)


# ---------------------------------------------------------------------------------------------- interruptions
def test_exception_mid_shard_leaves_no_partial_shard(data, tmp_path):
    ds = six_samples(data)
    clean = tmp_path / "clean"
    export_dataset(ds, clean, samples_per_shard=3, progress=False)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="interrupted at sample 4"):
        export_dataset(InterruptedDataset(ds, at=4), out, samples_per_shard=3, progress=False)
    assert sorted(p.name for p in out.glob("shard-*")) == ["shard-000000.tar"]
    assert not hidden_files(out)  # the half-written shard's temporary file is gone
    assert sha256_of(out / "shard-000000.tar") == sha256_of(clean / "shard-000000.tar")
    res = export_dataset(ds, out, samples_per_shard=3, resume=True, progress=False)
    assert res.shards_resumed == ["shard-000000.tar"] and res.shards_written == ["shard-000001.tar"]
    assert shard_shas(out) == shard_shas(clean) and read_manifest(out)["complete"]


def test_killed_mid_shard_leaves_no_partial_shard(data, tmp_path):
    out = tmp_path / "out"
    code = f"""
import sys
sys.path.insert(0, {str(REPO)!r}); sys.path.insert(0, {str(Path(__file__).parent)!r})
from pathlib import Path
from helpers import InterruptedDataset, six_samples
from rgbt.export import export_dataset
export_dataset(InterruptedDataset(six_samples(Path({str(data)!r})), at=4, kill=True), {str(out)!r}, samples_per_shard=3,
               progress=False)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr
    assert sorted(p.name for p in out.glob("shard-*")) == ["shard-000000.tar"]
    (tmp,) = [p for p in out.iterdir() if p.name.startswith(".shard-000001.tar.")]
    assert tmp.stat().st_size > 0  # it died while writing shard 1
    ds = six_samples(data)
    assert [p.name for p in out.glob(".export-*.lock")] == [".export-0-of-1.lock"]  # the killed run's lock
    res = export_dataset(ds, out, samples_per_shard=3, resume=True, progress=False)
    assert res.shards_written == ["shard-000001.tar"] and not hidden_files(out)
    assert len(res.notes) == 1 and "took over the stale lock .export-0-of-1.lock" in res.notes[0]
    assert [b["meta"]["index"] for b in iter_shards(out)] == list(range(6))
    with tarfile.open(out / "shard-000001.tar") as tar:
        assert len(tar.getnames()) == 3 * 4  # rgb.npy, thermal.npy, valid.png, json per sample (v1: image.pth)

