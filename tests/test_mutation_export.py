"""Fast unit tests of the export's plan, shard writer and shard records (no rendering): written to kill the
mutants scripts/mutation_check.py plants in rgbt/export/plan.py, writer.py and shard.py, and run by it as
those modules' targeted subset. A tiny in-memory dataset (a list of sample dicts) goes through the real encoder.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from types import SimpleNamespace

import pytest
import torch

from rgbt.errors import ExportError
from rgbt.export.plan import (
    _SHARD_RE,
    _TMP_RE,
    EXPORT_SCHEMA,
    SHARD_PATTERN,
    _dumps,
    _plan_of,
    _shard_range,
    refuse_finished,
    shards_of_job,
)
from rgbt.export.shard import _clear_temps, _NoBar, _save_record, _write_shard, write_one_shard
from rgbt.export.store import _Store
from rgbt.export.writer import _MTIME, _atomic_write, _HashingWriter, _locked, _ShardWriter, _tmp_name


def test_shards_of_job_partition_the_shards():
    for total in (0, 1, 7, 12):
        for n in (1, 2, 3, 5):
            jobs = [shards_of_job(total, n, j) for j in range(n)]
            assert sorted(k for j in jobs for k in j) == list(range(total))  # every shard once
            assert all(k % n == j for j, ks in enumerate(jobs) for k in ks)
    assert shards_of_job(5) == [0, 1, 2, 3, 4]
    assert shards_of_job(10, 4, 3) == [3, 7]
    for bad, what in (((5, 0, 0), "num_shards must be >= 1"), ((5, 2, 2), r"shard_index must be in 0\.\.1"),
                      ((5, 2, -1), "shard_index"), ((5, -1, 0), "num_shards")):
        with pytest.raises(ExportError, match=what):
            shards_of_job(*bad)


def test_shard_range_and_names():
    assert _shard_range(0, 10, 4) == range(0, 4)
    assert _shard_range(2, 10, 4) == range(8, 10)
    assert _shard_range(3, 12, 4) == range(12, 12)
    assert list(_shard_range(1, 5, 1)) == [1]
    assert SHARD_PATTERN.format(12) == "shard-000012.tar"
    assert _SHARD_RE.match("shard-000012.tar") and _SHARD_RE.match("shard-1234567.json")
    assert not _SHARD_RE.match("shard-12.tar") and not _SHARD_RE.match(".shard-000012.tar")
    tmp = _tmp_name(__import__("pathlib").Path("/x/shard-000012.tar"))
    m = _TMP_RE.match(tmp.name)
    assert m and int(m.group(1)) == 12 and tmp.parent.as_posix() == "/x" and tmp.name.startswith(".shard-000012.tar.")
    assert not _TMP_RE.match("shard-000012.tar")


def test_dumps_is_compact_sorted_and_jsonable():
    assert _dumps({"b": 1, "a": [1.5, None]}) == b'{"a":[1.5,null],"b":1}'
    assert _dumps({"x": float("inf")}) == b'{"x":null}'
    assert json.loads(_dumps({"t": torch.tensor([1, 2])})) == {"t": [1, 2]}


def _dataset(**kw):
    cal = SimpleNamespace(geometry_hash=lambda: "abc123")
    return SimpleNamespace(calibration=cal, distance_m=12.0, thermal_range=(0, 1), mask_frame="rgb",
                           ignore_index=255, reduced_decode=True, **kw)


def test_plan_of_settings_hash_and_shards():
    inputs = [{"key": f"s{i}", "rgb": f"r{i}"} for i in range(10)]
    skipped = [{"rgb": "bad", "reason": "x"}, {"rgb": "bad2", "reason": "y", "stage": "read"}]
    p = _plan_of(_dataset(), inputs, 4, "compact", skipped, {"extra_setting": 1})
    assert p["schema"] == EXPORT_SCHEMA and p["num_inputs"] == 10 and p["total_shards"] == 3
    s = p["settings"]
    assert s == {"samples_per_shard": 4, "image_dtype": "compact", "format_version": 2, "distance_m": 12.0,
                 "thermal_range": (0, 1), "mask_frame": "rgb", "ignore_index": 255, "reduced_decode": True,
                 "calibration_hash": "abc123", "extra_setting": 1}
    want = hashlib.sha256(_dumps({"schema": EXPORT_SCHEMA, "settings": s, "inputs": inputs})).hexdigest()[:16]
    assert p["plan_hash"] == want and len(p["plan_hash"]) == 16
    assert [x["stage"] for x in p["skipped_inputs"]] == ["pairing", "read"]
    assert "stage" not in skipped[0]  # the caller's dicts are not changed
    assert p["inputs"] is inputs
    assert _plan_of(_dataset(), inputs[:8], 4, "compact", [], {})["total_shards"] == 2
    assert _plan_of(_dataset(), inputs[:1], 4, "compact", [], {})["total_shards"] == 1
    assert _plan_of(_dataset(), [], 4, "compact", [], {})["total_shards"] == 0
    # any setting or input changes the hash; no calibration: hash None
    assert _plan_of(_dataset(), inputs, 5, "compact", [], {})["plan_hash"] != p["plan_hash"]
    assert _plan_of(_dataset(), inputs[1:], 4, "compact", [], {})["plan_hash"] != p["plan_hash"]
    bare = SimpleNamespace()
    assert _plan_of(bare, inputs, 4, "float32", [], {})["settings"]["calibration_hash"] is None


def test_refuse_finished():
    refuse_finished("OUT", [], False, False)
    refuse_finished("OUT", [1], True, False)
    refuse_finished("OUT", [1], False, True)
    with pytest.raises(ExportError, match=r"OUT: already holds 1 finished shard\(s\) .*\(shard-000001.tar\)"):
        refuse_finished("OUT", [1], False, False)
    with pytest.raises(ExportError, match=r"4 finished .*shard-000000.tar, shard-000001.tar, shard-000002.tar, \.\.\."):
        refuse_finished("OUT", [0, 1, 2, 3], False, False)
    with pytest.raises(ExportError) as e:
        refuse_finished("OUT", [0, 1, 2], False, False)
    assert "..." not in str(e.value)


def _members(path):
    with tarfile.open(path) as t:
        return [(m.name, m.size, m.mtime, m.mode, m.uid, m.gid, m.uname, t.extractfile(m).read()) for m in t]


def test_shard_writer_commit_hash_size_and_fixed_members(tmp_path):
    final = tmp_path / "shard-000000.tar"
    w = _ShardWriter(final)
    assert w.tmp.exists() and not final.exists() and _TMP_RE.match(w.tmp.name)
    w.add("a.x", b"hello")
    w.add("b.y", b"")
    size, sha = w.commit()
    data = final.read_bytes()
    assert size == len(data) == final.stat().st_size and sha == hashlib.sha256(data).hexdigest()
    assert not w.tmp.exists()
    assert _members(final) == [("a.x", 5, _MTIME, 0o644, 0, 0, "", b"hello"), ("b.y", 0, _MTIME, 0o644, 0, 0, "", b"")]
    # byte-identical for the same inputs
    w2 = _ShardWriter(tmp_path / "again.tar")
    w2.add("a.x", b"hello")
    w2.add("b.y", b"")
    assert w2.commit() == (size, sha) and (tmp_path / "again.tar").read_bytes() == data


def test_shard_writer_abort_leaves_nothing(tmp_path):
    w = _ShardWriter(tmp_path / "shard-000003.tar")
    w.add("a", b"123")
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_hashing_writer_counts_and_hashes():
    buf = io.BytesIO()
    h = _HashingWriter(buf)
    assert h.writable() and h.tell() == 0
    assert h.write(b"abc") == 3 and h.write(bytearray(b"de")) == 2
    assert h.tell() == h.size == 5 and buf.getvalue() == b"abcde"
    assert h.sha.hexdigest() == hashlib.sha256(b"abcde").hexdigest()


def test_atomic_write_and_lock(tmp_path):
    p = tmp_path / "index" / "shard-000001.json"
    _atomic_write(p, b"{}")
    assert p.read_bytes() == b"{}" and [f.name for f in p.parent.iterdir()] == ["shard-000001.json"]
    lock = tmp_path / "a" / "b" / ".lock"
    with _locked(lock):  # makes its folders
        assert lock.exists()
        fd = os.open(lock, os.O_RDONLY)
        import fcntl

        with pytest.raises(BlockingIOError):  # held: a second, non-blocking lock is refused
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
    fd = os.open(lock, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released after the block
    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)
    with _locked(lock):  # again: the folders are there already
        pass


def _samples(n, bad=()):
    g = torch.Generator().manual_seed(0)
    return [OSError(f"cannot read r{i}.jpg") if i in bad else {"image": torch.rand(4, 3, 5, generator=g)}
            for i in range(n)]


class _ListDataset:
    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        if isinstance(self.items[i], Exception):
            raise self.items[i]
        return self.items[i]


def _inputs(n):
    return [{"key": f"s{i:03d}", "rgb": f"r{i}.jpg", "thermal": f"t{i}.tiff"} for i in range(n)]


class _Bar:
    def __init__(self):
        self.n = 0

    def update(self, n=1):
        self.n += n


def test_write_shard_record_and_skips(tmp_path):
    from rgbt.export.encode import _Encoder

    inputs = _inputs(6)
    enc = _Encoder(_ListDataset(_samples(6, bad={4})), [r["key"] for r in inputs], "float32")
    idx = _shard_range(1, 6, 3)
    bar = _Bar()
    rec = _write_shard(tmp_path, 1, idx, (enc[i] for i in idx), inputs, "hash1", bar)
    assert bar.n == 3
    tar = tmp_path / "shard-000001.tar"
    data = tar.read_bytes()
    assert rec["schema"] == EXPORT_SCHEMA and rec["plan_hash"] == "hash1" and rec["shard"] == tar.name
    assert rec["index"] == 1 and rec["bytes"] == len(data) and rec["sha256"] == hashlib.sha256(data).hexdigest()
    assert rec["samples"] == [{"key": "s003", "index": 3}, {"key": "s005", "index": 5}]
    assert rec["skipped"] == [{"path": "r4.jpg", "rgb": "r4.jpg", "thermal": "t4.tiff", "index": 4,
                               "reason": "cannot read r4.jpg", "stage": "read", "shard": tar.name}]
    assert len(rec["encodings"]) == 1 and rec["encodings"][0]
    names = [m[0] for m in _members(tar)]
    assert names and all(n.startswith(("s003.", "s005.")) for n in names) and any(n.startswith("s005.") for n in names)
    _save_record(tmp_path, rec)
    assert json.loads((tmp_path / "index" / "shard-000001.json").read_bytes()) == json.loads(_dumps(rec))
    # a sample out of order is an error, and the unfinished tar is removed
    with pytest.raises(RuntimeError, match="got sample 1, expected 0"):
        _write_shard(tmp_path, 0, range(0, 2), (enc[i] for i in (1, 0)), inputs, "h", _NoBar())
    assert not (tmp_path / "shard-000000.tar").exists()
    assert not [f for f in tmp_path.iterdir() if f.name.endswith(".tmp")]


def test_clear_temps_removes_only_that_shards(tmp_path):
    (tmp_path / "index").mkdir()
    keep = [tmp_path / ".shard-000002.tar.1-2.tmp", tmp_path / "shard-000001.tar", tmp_path / "other.tmp"]
    gone = [tmp_path / ".shard-000001.tar.1-2.tmp", tmp_path / "index" / ".shard-000001.json.3-4.tmp"]
    for f in keep + gone:
        f.write_bytes(b"x")
    _clear_temps(tmp_path, 1)
    assert all(f.exists() for f in keep) and not any(f.exists() for f in gone)
    _clear_temps(tmp_path / "missing", 1)  # no folder: nothing to do


def test_write_one_shard_local_and_fsspec(tmp_path):
    inputs = _inputs(5)
    ds = _ListDataset(_samples(5))
    (tmp_path / ".shard-000001.tar.9-9.tmp").write_bytes(b"left by a killed worker")
    rec = write_one_shard(ds, tmp_path, 1, inputs, "ph", 2, "float32")
    assert rec["samples"] == [{"key": "s002", "index": 2}, {"key": "s003", "index": 3}]
    assert not (tmp_path / ".shard-000001.tar.9-9.tmp").exists()
    saved = json.loads((tmp_path / "index" / "shard-000001.json").read_text())
    assert saved == json.loads(_dumps(rec))
    data = (tmp_path / "shard-000001.tar").read_bytes()
    assert rec["sha256"] == hashlib.sha256(data).hexdigest()
    # the same shard through an fsspec folder (memory://): uploaded, then its record; nothing left locally
    store = _Store("memory://rgbt-mutation-test/out")
    rec2 = write_one_shard(ds, store, 1, inputs, "ph", 2, "float32")
    assert rec2 == rec
    assert store.fs.cat_file(store.path("shard-000001.tar")) == data
    assert json.loads(store.fs.cat_file(store.path("index/shard-000001.json"))) == saved
    last = write_one_shard(ds, tmp_path, 2, inputs, "ph", 2, "float32")
    assert last["samples"] == [{"key": "s004", "index": 4}]


def test_write_shard_keeps_each_samples_manifest_row(tmp_path):
    # a sample's row entries (its plane, its score) go into its record entry; a sample without a row gets none
    from rgbt.export.encode import _Encoded

    inputs = _inputs(3)
    row = {"distance_m": 12.5, "plane_source": "metadata", "score": 0.93}
    stream = iter([_Encoded(0, files={"rgb.png": b"abc"}, row=row), _Encoded(1, files={"rgb.png": b"de"}),
                   _Encoded(2, reason="score 0.41 < 0.85", stage="score", row={"score": 0.41})])
    rec = _write_shard(tmp_path, 0, range(3), stream, inputs, "h", _NoBar())
    assert rec["samples"] == [{"key": "s000", "index": 0, **row}, {"key": "s001", "index": 1}]
    assert [(s["index"], s["stage"], s["score"]) for s in rec["skipped"]] == [(2, "score", 0.41)]


def test_geometry_settings_only_when_not_the_default():
    from rgbt.export.plan import _geometry_settings

    assert _geometry_settings(SimpleNamespace(geometry="fixed")) == {}
    assert _geometry_settings(SimpleNamespace()) == {} and _geometry_settings(SimpleNamespace(geometry=None)) == {}
    assert _geometry_settings(SimpleNamespace(geometry="metadata")) == {"geometry": "metadata"}
    assert _geometry_settings(SimpleNamespace(geometry="manifest", depth_dir="/d", depth_scale=0.001)) == {
        "geometry": "manifest", "depth_dir": "/d", "depth_scale": 0.001}
