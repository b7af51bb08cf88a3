"""Shard checksums: recorded in the manifest, checked on --resume, on read (verify=True) and by ``rgbt verify``."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import export_source, sha256_of, shard_shas

from rgbt.cli import main
from rgbt.errors import ExportError, ShardChecksumError, ShardError
from rgbt.export import export_dataset, iter_shards, load_shard, read_manifest, verify_export, write_manifest

N = 3  # shards, one sample each


@pytest.fixture
def exported(data, tmp_path) -> tuple[Path, dict[str, str]]:
    out = tmp_path / "out"
    export_dataset(export_source(data), out, samples_per_shard=1, progress=False)
    return out, shard_shas(out)


def _flip_byte(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0xFF
    path.write_bytes(bytes(raw))


def test_manifest_records_each_shards_real_size_and_sha256(exported, capsys):
    out, shas = exported
    m = read_manifest(out)
    assert len(m["shards"]) == N
    for s in m["shards"]:
        assert s["sha256"] == shas[s["name"]] == sha256_of(out / s["name"])
        assert s["bytes"] == (out / s["name"]).stat().st_size
    res = verify_export(out)
    assert res.ok and res.exit_code == 0 and res.checked == [s["name"] for s in m["shards"]] and not res.bad
    assert main(["verify", str(out)]) == 0
    assert f"{N} of {N} shard(s) match" in capsys.readouterr().out
    assert len(list(iter_shards(out, verify=True))) == N
    assert len(load_shard(out / "shard-000002.tar", verify=True)) == 1


def test_same_size_corruption_is_caught_on_read_by_verify_and_redone_on_resume(data, exported, capsys):
    out, clean = exported
    bad = out / "shard-000001.tar"
    size = bad.stat().st_size
    _flip_byte(bad, size // 2)  # inside the image tensor: the tar still reads
    assert bad.stat().st_size == size and sha256_of(bad) != clean[bad.name]
    assert len(load_shard(bad)) == 1  # without verify, nothing notices
    # on read, when asked: named, before any sample of the bad shard
    with pytest.raises(ShardChecksumError, match=r"shard-000001\.tar: does not match the export manifest .*sha256"):
        load_shard(bad, verify=True)
    got = []
    with pytest.raises(ShardChecksumError, match="shard-000001.tar") as e:
        for sample in iter_shards(out, verify=True):
            got.append(sample["__key__"])
    assert len(got) == 1 and isinstance(e.value, ShardError) and isinstance(e.value, ExportError)
    # rgbt verify: non-zero, names the bad shard only
    res = verify_export(out)
    assert list(res.bad) == ["shard-000001.tar"] and "sha256" in res.bad["shard-000001.tar"]
    assert not res.ok and res.exit_code == 4
    assert main(["verify", str(out)]) == 4
    captured = capsys.readouterr()
    assert f"{bad}: sha256" in captured.err and "shard-000000.tar" not in captured.err
    assert "2 of 3 shard(s) match" in captured.out and "1 do not" in captured.out
    # --resume: the corrupted shard is written again, the others are kept
    res = export_dataset(export_source(data), out, samples_per_shard=1, resume=True, progress=False)
    assert res.shards_written == ["shard-000001.tar"]
    assert res.shards_resumed == ["shard-000000.tar", "shard-000002.tar"]
    assert len(res.notes) == 1 and str(bad) in res.notes[0] and "sha256" in res.notes[0]
    assert shard_shas(out) == clean
    entry = next(s for s in read_manifest(out)["shards"] if s["name"] == bad.name)
    assert entry["sha256"] == sha256_of(bad) == clean[bad.name]
    assert verify_export(out).ok and main(["verify", str(out)]) == 0


def test_shard_of_another_size_is_not_finished_and_redone(data, exported, capsys):
    out, clean = exported
    bad = out / "shard-000002.tar"
    bad.write_bytes(bad.read_bytes()[:1000])
    # the manifest (not rebuilt yet) still lists it: verify names its size
    res = verify_export(out)
    assert list(res.bad) == ["shard-000002.tar"] and "1000 bytes, the manifest says" in res.bad["shard-000002.tar"]
    with pytest.raises(ShardChecksumError, match=r"shard-000002\.tar: .*1000 bytes"):
        load_shard(bad, verify=True)
    # a rebuilt manifest no longer counts it as finished
    m = write_manifest(out)
    assert not m["complete"] and m["missing_shards"] == ["shard-000002.tar"] and len(m["shards"]) == N - 1
    res = verify_export(out)
    assert res.not_written == ["shard-000002.tar"] and not res.bad and res.exit_code == 4
    assert main(["verify", str(out)]) == 4
    assert "1 shard(s) not written yet (shard-000002.tar)" in capsys.readouterr().err
    with pytest.raises(ExportError, match="already holds 2 finished shard"):
        export_dataset(export_source(data), out, samples_per_shard=1, progress=False)
    res = export_dataset(export_source(data), out, samples_per_shard=1, resume=True, progress=False)
    assert res.shards_written == ["shard-000002.tar"] and res.complete and not res.notes
    assert shard_shas(out) == clean and verify_export(out).ok


def test_verify_errors_name_the_file(exported, tmp_path, capsys):
    out, _ = exported
    (out / "shard-000000.tar").unlink()
    res = verify_export(out / "manifest.json")
    assert res.bad == {"shard-000000.tar": "missing"}
    assert main(["verify", str(tmp_path / "nothing")]) == 2
    assert "nothing/manifest.json: cannot read export manifest" in capsys.readouterr().err
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "shard-000000.tar").write_bytes((out / "shard-000001.tar").read_bytes())
    with pytest.raises(ShardChecksumError, match="lone/shard-000000.tar: cannot verify it: no export manifest"):
        list(iter_shards(lone, verify=True))
    assert len(list(iter_shards(lone))) == 1
