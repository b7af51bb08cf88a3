"""The export's resume, without rendering: what a folder (or an fsspec store) holds, which of a job's shards
are finished (record of this plan + tar of the recorded size), the sha256 re-check on ``resume``, refusing a
foreign folder and clearing this job's leftovers. Fast unit tests of rgbt/export/folder.py and of
``run._prepare_folder`` / ``remote._prepare_store``: the subset scripts/mutation_check.py runs for them."""

from __future__ import annotations

import hashlib
import json
import uuid

import pytest

from rgbt.errors import ExportError
from rgbt.export.folder import _existing, _finished, _mismatch, _read_json, _sha256_file
from rgbt.export.plan import SHARD_PATTERN
from rgbt.export.remote import _finished_in, _prepare_store
from rgbt.export.run import _prepare_folder
from rgbt.export.store import _Store

PLAN = {"plan_hash": "ph1", "total_shards": 4}


def _shard_bytes(k):
    return f"shard {k} ".encode() * (k + 3)


def _record(data, ph="ph1"):
    return {"plan_hash": ph, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _export(out, hashes, plan="ph1"):
    """A folder with shard k (record and tar) of plan ``hashes[k]`` and index/plan.json of ``plan`` (None: none)."""
    (out / "index").mkdir(parents=True, exist_ok=True)
    if plan is not None:
        (out / "index" / "plan.json").write_text(json.dumps({"plan_hash": plan}))
    recs = {}
    for k, ph in hashes.items():
        data = _shard_bytes(k)
        (out / SHARD_PATTERN.format(k)).write_bytes(data)
        recs[k] = _record(data, ph)
        (out / "index" / f"shard-{k:06d}.json").write_text(json.dumps(recs[k]))
    return recs


def _flip(path, at=3):
    b = bytearray(path.read_bytes())
    b[at] ^= 0xFF
    path.write_bytes(bytes(b))
    return hashlib.sha256(bytes(b)).hexdigest()


def test_read_json(tmp_path):
    (tmp_path / "a.json").write_text('{"x": [1, 2]}')
    (tmp_path / "bad.json").write_text('{"x": ')
    (tmp_path / "latin.json").write_bytes(b'{"x": "\xe9"}')
    assert _read_json(tmp_path / "a.json") == {"x": [1, 2]}
    assert _read_json(tmp_path / "bad.json") is None
    assert _read_json(tmp_path / "latin.json") is None
    assert _read_json(tmp_path / "missing.json") is None


def test_existing_lists_records_tars_and_leftovers(tmp_path):
    assert _existing(tmp_path / "nothing") == ({}, set(), [])
    recs = _export(tmp_path, {1: "ph1", 4: "ph0"})
    (tmp_path / "index" / "shard-000002.json").write_text("{broken")  # an unreadable record is no record
    (tmp_path / SHARD_PATTERN.format(7)).write_bytes(b"a tar without its record")
    (tmp_path / "index" / "shard-000009.tar").write_bytes(b"a tar in the index is not a shard")
    (tmp_path / "shard-000003.json").write_text("{}")  # nor is a record beside the tars
    for name in ("notes.txt", "shard-12.tar", "index/plan.json.bak"):
        (tmp_path / name).write_text("not the export's")
    temps = {tmp_path / ".shard-000005.tar.11-22.tmp", tmp_path / "index" / ".shard-000006.json.11-23.tmp"}
    for t in temps:
        t.write_bytes(b"left by a killed writer")
    records, tars, found = _existing(tmp_path)
    assert records == recs and tars == {1, 4, 7} and set(found) == temps and len(found) == 2
    (tmp_path / "index" / "plan.json").unlink()
    for f in (tmp_path / "index").iterdir():
        f.unlink()
    (tmp_path / "index").rmdir()  # no index folder: only the tars and the leftovers beside them
    records, tars, found = _existing(tmp_path)
    assert records == {} and tars == {1, 4, 7} and found == [tmp_path / ".shard-000005.tar.11-22.tmp"]


def test_finished_needs_this_plans_record_and_the_recorded_size(tmp_path):
    rec = _export(tmp_path, {0: "ph1"})[0]
    assert _finished(tmp_path, 0, rec, "ph1") is True
    assert _finished(tmp_path, 0, None, "ph1") is False
    assert _finished(tmp_path, 0, rec, "ph2") is False
    assert _finished(tmp_path, 0, {**rec, "bytes": rec["bytes"] + 1}, "ph1") is False
    assert _finished(tmp_path, 1, rec, "ph1") is False  # no tar
    assert _finished(tmp_path / SHARD_PATTERN.format(0), 0, rec, "ph1") is False  # not a folder: cannot stat


def test_sha256_file_reads_the_whole_file(tmp_path):
    data = bytes(range(256)) * 41
    (tmp_path / "f").write_bytes(data)
    want = hashlib.sha256(data).hexdigest()
    assert _sha256_file(tmp_path / "f") == want == _sha256_file(tmp_path / "f", chunk=7)
    (tmp_path / "empty").write_bytes(b"")
    assert _sha256_file(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()


def test_mismatch_says_why(tmp_path):
    data = _shard_bytes(2)
    path = tmp_path / "s.tar"
    path.write_bytes(data)
    sha = hashlib.sha256(data).hexdigest()
    assert _mismatch(path, len(data), sha) is None
    assert _mismatch(tmp_path / "gone.tar", len(data), sha) == "missing"
    assert _mismatch(path, len(data) + 5, sha) == f"{len(data)} bytes, the manifest says {len(data) + 5}"
    assert _mismatch(path, 9, sha, "its record") == f"{len(data)} bytes, its record says 9"
    bad = _flip(path)
    assert _mismatch(path, len(data), sha, "its record") == (f"sha256 {bad[:16]}... differs from its record's "
                                                             f"{sha[:16]}...")
    assert _mismatch(path / "x", 1, sha) == "cannot read it (Not a directory)"  # stat fails, not as missing
    d = tmp_path / "dir"
    d.mkdir()
    assert _mismatch(d, d.stat().st_size, sha) == "cannot read it (Is a directory)"  # the size fits, reading fails


def test_prepare_folder_fresh(tmp_path):
    out = tmp_path / "new" / "deep"
    notes = []
    assert _prepare_folder(out, PLAN, [0, 1, 2, 3], 1, 0, False, False, notes) == ({}, [])
    assert (out / "index").is_dir() and notes == []
    assert _prepare_folder(out, PLAN, [0, 1, 2, 3], 1, 0, False, False, notes) == ({}, [])  # again: still fine


def test_prepare_folder_resume_rechecks_the_sha256(tmp_path):
    recs = _export(tmp_path, {0: "ph1", 1: "ph1", 2: "ph1"})
    bad = _flip(tmp_path / SHARD_PATTERN.format(1))  # same size, other content: finished by size alone
    (tmp_path / SHARD_PATTERN.format(2)).write_bytes(_shard_bytes(2)[:-1])  # truncated: not finished
    with pytest.raises(ExportError, match=r"already holds 2 finished shard\(s\) .*shard-000000\.tar, shard-000001"):
        _prepare_folder(tmp_path, PLAN, [0, 1, 2, 3], 1, 0, False, False, [])
    notes = []
    records, done = _prepare_folder(tmp_path, PLAN, [0, 1, 2, 3], 1, 0, True, False, notes)
    assert records == recs and done == [0]
    assert notes == [f"{tmp_path / SHARD_PATTERN.format(1)}: sha256 {bad[:16]}... differs from its record's "
                     f"{recs[1]['sha256'][:16]}...; written again"]
    notes = []
    assert _prepare_folder(tmp_path, PLAN, [1, 3], 2, 1, True, False, notes) == (recs, [])  # job 1 of 2
    assert len(notes) == 1 and "shard-000001.tar: sha256" in notes[0]
    # --overwrite: the finished shards are found (to be written again), nothing is re-hashed
    notes = []
    assert _prepare_folder(tmp_path, PLAN, [0, 1, 2, 3], 1, 0, False, True, notes) == (recs, [0, 1])
    assert notes == []


@pytest.mark.parametrize("what", ["tar", "record", "manifest"])
def test_prepare_folder_refuses_files_it_did_not_write(tmp_path, what):
    if what == "tar":
        (tmp_path / SHARD_PATTERN.format(0)).write_bytes(b"x")
    elif what == "record":
        (tmp_path / "index").mkdir()
        (tmp_path / "index" / "shard-000000.json").write_text(json.dumps(_record(b"x")))
    else:
        (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(ExportError, match=r"holds shards or a manifest not written by this export; choose another"):
        _prepare_folder(tmp_path, PLAN, [0, 1, 2, 3], 1, 0, True, False, [])


def test_prepare_folder_other_plan_refused_or_replaced(tmp_path):
    _export(tmp_path, {0: "ph0", 1: "ph0", 2: "ph1", 4: "ph1"}, plan="ph0")
    (tmp_path / SHARD_PATTERN.format(6)).write_bytes(b"a tar without its record")
    (tmp_path / "index" / "shard-000008.json").write_text(json.dumps(_record(b"a record without its tar", "ph0")))
    with pytest.raises(ExportError, match=r"holds an export of other inputs or settings \(plan ph0\)"):
        _prepare_folder(tmp_path, PLAN, [0, 2], 2, 0, True, False, [])
    (tmp_path / ".shard-000002.tar.5-6.tmp").write_bytes(b"x")
    (tmp_path / "index" / ".shard-000004.json.5-7.tmp").write_bytes(b"x")
    (tmp_path / ".shard-000003.tar.5-8.tmp").write_bytes(b"x")  # job 1's: not this job's to clear
    # --overwrite, job 0 of 2: its shards of the other plan (0) or past this plan's 4 shards (4, and the lone tar 6
    # and record 8) go; its shard of this plan (2) and job 1's shard (1) stay
    records, done = _prepare_folder(tmp_path, PLAN, [0, 2], 2, 0, False, True, [])
    assert sorted(records) == [1, 2] and done == [2]
    left = sorted(f.name for f in tmp_path.iterdir() if f.is_file())
    assert left == [".shard-000003.tar.5-8.tmp", "shard-000001.tar", "shard-000002.tar"]
    assert sorted(f.name for f in (tmp_path / "index").iterdir()) == ["plan.json", "shard-000001.json",
                                                                      "shard-000002.json"]


def test_prepare_folder_same_plan_keeps_other_jobs_leftovers(tmp_path):
    _export(tmp_path, {1: "ph1"})
    temps = [tmp_path / ".shard-000000.tar.1-2.tmp", tmp_path / "index" / ".shard-000002.json.1-3.tmp",
             tmp_path / ".shard-000001.tar.1-4.tmp", tmp_path / "index" / ".shard-000003.json.1-5.tmp"]
    for t in temps:
        t.write_bytes(b"x")
    records, done = _prepare_folder(tmp_path, PLAN, [0, 2], 2, 0, True, False, [])
    assert sorted(records) == [1] and done == []
    assert [t.exists() for t in temps] == [False, False, True, True]
    assert (tmp_path / SHARD_PATTERN.format(1)).exists()  # the same plan: nothing of it is removed
    # --overwrite of the same export removes nothing up front, not even a shard past its count (only a foreign
    # export's shards are cleared; this job's own are written again in place)
    _export(tmp_path, {6: "ph1"})  # job 0's (6 % 2 == 0)
    records, done = _prepare_folder(tmp_path, PLAN, [0, 2], 2, 0, False, True, [])
    assert sorted(records) == [1, 6] and (tmp_path / SHARD_PATTERN.format(6)).exists()


def _store_export(hashes, plan="ph1"):
    store = _Store(f"memory://rgbt-resume-{uuid.uuid4().hex}/out")
    if plan is not None:
        store.write("index/plan.json", json.dumps({"plan_hash": plan}).encode())
    recs = {}
    for k, ph in hashes.items():
        data = _shard_bytes(k)
        store.write(SHARD_PATTERN.format(k), data)
        recs[k] = _record(data, ph)
        store.write(f"index/shard-{k:06d}.json", json.dumps(recs[k]).encode())
    return store, recs


def test_finished_in():
    recs = {0: _record(b"abc"), 1: _record(b"abcd"), 2: _record(b"ab", "ph0"), 3: _record(b"a")}
    assert _finished_in(recs, {0: 3, 1: 5, 2: 2}, "ph1") == {0: recs[0]}


def test_prepare_store_resume_and_refusals():
    store, recs = _store_export({0: "ph1", 1: "ph1", 2: "ph1"})
    data = bytearray(_shard_bytes(1))
    data[3] ^= 0xFF
    store.write(SHARD_PATTERN.format(1), bytes(data))  # same size, other content
    store.write(SHARD_PATTERN.format(2), _shard_bytes(2)[:-1])  # truncated
    with pytest.raises(ExportError, match=r"already holds 2 finished shard\(s\)"):
        _prepare_store(store, PLAN, [0, 1, 2, 3], 1, 0, False, False, [])
    notes = []
    assert _prepare_store(store, PLAN, [0, 1, 2, 3], 1, 0, True, False, notes) == (recs, [0])
    bad = hashlib.sha256(bytes(data)).hexdigest()
    assert notes == [f"{store.url}/shard-000001.tar: sha256 {bad[:16]}... differs from its record's; written again"]
    notes = []
    assert _prepare_store(store, PLAN, [0, 1, 2, 3], 1, 0, False, True, notes) == (recs, [0, 1]) and notes == []
    for what in ("tar", "record", "manifest"):
        other, _ = _store_export({}, plan=None)
        other.write({"tar": SHARD_PATTERN.format(0), "record": "index/shard-000000.json",
                     "manifest": "manifest.json"}[what], json.dumps(_record(b"x")).encode())
        with pytest.raises(ExportError, match=r"holds shards or a manifest not written by this export"):
            _prepare_store(other, PLAN, [0], 1, 0, True, False, [])
    empty, _ = _store_export({}, plan=None)
    assert _prepare_store(empty, PLAN, [0], 1, 0, False, False, []) == ({}, [])


def test_prepare_store_other_plan_refused_or_replaced():
    store, _ = _store_export({0: "ph0", 1: "ph0", 2: "ph1", 4: "ph1"}, plan="ph0")
    store.write(SHARD_PATTERN.format(6), b"a tar without its record")
    store.write("index/shard-000008.json", json.dumps(_record(b"a record without its tar", "ph0")).encode())
    with pytest.raises(ExportError, match=r"holds an export of other inputs or settings \(plan ph0\)"):
        _prepare_store(store, PLAN, [0, 2], 2, 0, True, False, [])
    records, done = _prepare_store(store, PLAN, [0, 2], 2, 0, False, True, [])
    assert sorted(records) == [1, 2] and done == [2]
    assert sorted(store.tars()) == [1, 2] and sorted(store.records()) == [1, 2]
    same, _ = _store_export({0: "ph1", 5: "ph1"})
    assert sorted(_prepare_store(same, PLAN, [0], 1, 0, True, False, [])[0]) == [0, 5]  # same plan: kept
    assert sorted(_prepare_store(same, PLAN, [0], 1, 0, False, True, [])[0]) == [0, 5]  # also with --overwrite
    assert sorted(same.tars()) == [0, 5]
