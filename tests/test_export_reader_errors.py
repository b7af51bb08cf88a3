"""Reading a broken shard: every error names the shard file and the member; a pickle payload is refused briefly."""

from __future__ import annotations

import io
import os

import cv2
import numpy as np
import pytest
import torch
from helpers import export_source, make_tar

from rgbt.errors import ExportError, ShardError
from rgbt.export import decode_sample, export_dataset, iter_shards, load_shard


def _tensor_bytes(t: torch.Tensor) -> bytes:
    buf = io.BytesIO()
    torch.save(t, buf)
    return buf.getvalue()


class _Payload:
    """Pickles as a call of ``os.getpid`` (harmless, but code: weights-only loading must refuse it)."""

    def __reduce__(self):
        return (os.getpid, ())


IMAGE = _tensor_bytes(torch.zeros(4, 2, 3))
PNG = cv2.imencode(".png", np.full((2, 3), 255, np.uint8))[1].tobytes()
BOMB = PNG[:16] + (60000).to_bytes(4, "big") * 2 + PNG[24:]


@pytest.mark.parametrize(("members", "member", "problem"), [
    ({"a.json": b"{}"}, "a.rgb.npy", r"missing \(sample 'a' has json\)"),
    ({"sub/a.image.pth": b"not a tensor", "sub/a.json": b"{}"}, "sub/a.image.pth", "not a tensor written by torch"),
    ({"a.image.pth": _tensor_bytes([1, 2]), "a.json": b"{}"}, "a.image.pth", "holds a list, not an image tensor"),
    ({"a.image.pth": _tensor_bytes(torch.zeros(2, 3)), "a.json": b"{}"}, "a.image.pth",
     r"holds a tensor of shape \(2, 3\), not a \(C, H, W\) image"),
    ({"a.image.pth": IMAGE, "a.valid.png": b"\x89PNG broken", "a.json": b"{}"}, "a.valid.png", "cannot decode"),
    ({"a.image.pth": IMAGE, "a.valid.png": PNG[:40], "a.json": b"{}"}, "a.valid.png", r"cannot decode .*\(corrupt"),
    ({"a.image.pth": IMAGE, "a.valid.png": PNG, "a.mask.png": b"", "a.json": b"{}"}, "a.mask.png", "cannot decode"),
    # a header claiming 60000x60000 pixels is refused before decoding (a decompression bomb)
    ({"a.image.pth": IMAGE, "a.mask.png": BOMB, "a.json": b"{}"}, "a.mask.png", "a 60000x60000 PNG for a 3x2 image"),
    ({"a.image.pth": IMAGE, "a.json": b"{not json"}, "a.json", "not valid JSON"),
    ({"a.image.pth": IMAGE, "a.json": b"[1, 2]"}, "a.json", r"not a JSON object \(a list\)"),
])
def test_malformed_member_is_named_with_its_shard(tmp_path, members, member, problem):
    tar = make_tar(tmp_path / "broken.tar", {"0.image.pth": IMAGE, "0.json": b'{"i": 0}', **members})
    with pytest.raises(ShardError, match=rf"^{tmp_path}/broken\.tar: member {member!r}: {problem}") as e:
        load_shard(tar)
    assert isinstance(e.value, ExportError)
    got = []
    with pytest.raises(ShardError):
        for s in iter_shards(tar):
            got.append(s["meta"])
    assert got == [{"i": 0}]  # the good sample before it was read
    assert len(load_shard(tar, decode=False)) == 2  # raw reading does not decode


def test_pickle_payload_is_refused_with_a_short_named_error(tmp_path):
    buf = io.BytesIO()
    torch.save({"image": _Payload()}, buf)
    tar = make_tar(tmp_path / "evil.tar", {"x.image.pth": buf.getvalue(), "x.json": b"{}"})
    with pytest.raises(ShardError, match=r"evil\.tar: member 'x\.image\.pth': refuses to unpickle code \(the payload "
                                         r"asks for posix\.getpid\)") as e:
        load_shard(tar)
    msg = str(e.value)
    assert len(msg) < 250 and "weights_only" not in msg and e.value.__cause__ is None and e.value.__suppress_context__


def test_broken_tar_files_are_named(data, tmp_path):
    out = tmp_path / "out"
    export_dataset(export_source(data), out, progress=False)
    good = (out / "shard-000000.tar").read_bytes()
    cut = tmp_path / "cut.tar"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(ShardError, match=r"cut\.tar: "):
        load_shard(cut)
    (tmp_path / "text.tar").write_text("hello, not a tar")
    with pytest.raises(ShardError, match=r"text\.tar: not a readable tar shard"):
        load_shard(tmp_path / "text.tar")
    with pytest.raises(ShardError, match=r"gone\.tar: no such shard file"):
        load_shard(tmp_path / "gone.tar")


def test_decode_sample_names_the_url_or_the_key():
    with pytest.raises(ShardError, match=r"^sample 'k': member 'k\.rgb\.npy': missing"):
        decode_sample({"__key__": "k", "json": b"{}"})
    with pytest.raises(ShardError, match=r"^s3://b/shard-7\.tar: member 'k\.json': not valid JSON"):
        decode_sample({"__key__": "k", "__url__": "s3://b/shard-7.tar", "image.pth": IMAGE, "json": b"{"})
    s = decode_sample({"__key__": "k", "image.pth": torch.ones(4, 2, 3), "json": {"a": 1}})
    assert s["meta"] == {"a": 1} and s["image"].dtype == torch.float32
