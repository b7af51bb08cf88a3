"""``rgbt export --geometry ... --score / --min-score``: each sample's plane and registration score in its json
and manifest row, badly registered samples left out (exit code 3), ``scores.png``; ``rgbt report EXPORT``."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import struct

import numpy as np
import pytest
from helpers import geometry_rig, write_drone_flight
from PIL import Image

import rgbt.export.encode as encode
from rgbt.calibration import save_calibration
from rgbt.cli import main
from rgbt.dataset import RGBTDataset
from rgbt.errors import ExportError
from rgbt.export import export_dataset, iter_shards, read_manifest
from rgbt.synthetic_ground import two_plane_scene, write_two_plane_scene

POSES = [(9.0, -40.0, 2.0), (12.0, -55.0, -3.0), (14.0, -65.0, 1.0)]
MIN_SCORE = 0.85


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """One torch thread (kind to the shared test machine)."""


def _shifted(img: np.ndarray, dx: int) -> np.ndarray:
    """``img`` with its content moved ``dx`` px right (the first columns repeated)."""
    out = np.empty_like(img)
    out[:, dx:] = img[:, :-dx]
    out[:, :dx] = img[:, :1]
    return out


@pytest.fixture(scope="module")
def drone(tmp_path_factory):
    """Three DJI ground pairs with XMP, one pair without metadata, a thermal file 2 px off; a CSV (rgb, thermal,
    distance_m, plane_normal) with each pair's true plane, one pair at half its distance, the 2 px pair."""
    rig = geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))
    root = tmp_path_factory.mktemp("export_geometry")
    cal, scenes = write_drone_flight(rig, root, POSES, 15.0)
    (root / "bad").mkdir()
    Image.fromarray(_shifted(scenes[2].thermal, 2)).save(root / "bad" / "DJI_0002_T_shift2.png")
    rows = []
    for i, sc in enumerate(scenes):
        p = sc.planes[0]
        rows.append((f"rgb/DJI_000{i}_W.JPG", f"thermal/DJI_000{i}_T.png", p.distance_m, p.normal))
    p0, p2 = scenes[0].planes[0], scenes[2].planes[0]
    rows.append(("rgb/DJI_0000_W.JPG", "thermal/DJI_0000_T.png", p0.distance_m / 2, p0.normal))  # wrong distance
    rows.append(("rgb/DJI_0002_W.JPG", "bad/DJI_0002_T_shift2.png", p2.distance_m, p2.normal))  # 2 px off
    with open(root / "pairs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["rgb", "thermal", "distance_m", "plane_normal"])
        for r, t, d, n in rows:
            w.writerow([r, t, f"{d:.4f}", " ".join(f"{v:.6f}" for v in n)])
    return root, cal


@pytest.fixture(scope="module")
def scored(drone, tmp_path_factory):
    """``rgbt export --geometry manifest --min-score 0.85`` of the CSV: (rc, stdout, stderr, out folder)."""
    root, cal = drone
    out = tmp_path_factory.mktemp("scored") / "out"
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main(["export", "--manifest", str(root / "pairs.csv"), "--calibration", str(cal), "--geometry",
                   "manifest", "--min-score", str(MIN_SCORE), "--out", str(out), "--samples-per-shard", "3",
                   "--quiet"])
    return rc, o.getvalue(), e.getvalue(), out


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_min_score_leaves_out_the_wrong_distance_and_the_2px_shift(scored):
    rc, stdout, stderr, out = scored
    assert rc == 3  # something was skipped
    m = read_manifest(out)
    kept = {s["index"]: s for s in m["samples"]}
    bad = {s["index"]: s for s in m["skipped"]}
    assert sorted(kept) == [0, 1, 2] and sorted(bad) == [3, 4]
    for s in kept.values():  # the true plane: measured 0.931-0.964 on these 320x256 scenes, shifts < 0.006 px
        assert s["score"] > 0.9 and max(abs(v) for v in s["shift_px"]) < 0.3
        assert s["plane_source"] == "manifest" and s["geometry"] == "plane" and len(s["plane_normal"]) == 3
    for s in bad.values():  # half the distance: measured 0.64; 2 px shift: 0.53
        assert s["stage"] == "score" and s["score"] < MIN_SCORE - 0.1
        assert s["reason"] == f"score {s['score']:.2f} < {MIN_SCORE:.2f}"
        assert s["reason"] in stderr and s["rgb"].endswith(("DJI_0000_W.JPG", "DJI_0002_W.JPG"))
    assert max(s["score"] for s in bad.values()) < min(s["score"] for s in kept.values())
    assert bad[3]["distance_m"] == pytest.approx(kept[0]["distance_m"] / 2, rel=1e-3)
    # the thermal content moved 2 px right: the RGB sits 2 px left of it (measured -2.14 px)
    assert bad[4]["shift_px"][0] == pytest.approx(-2.0, abs=0.3) and abs(bad[4]["shift_px"][1]) < 0.3
    reg = m["registration"]
    assert (reg["scored"], reg["kept"], reg["left_out"], reg["min_score"]) == (5, 3, 2, MIN_SCORE)
    assert reg["min"] == pytest.approx(min(s["score"] for s in bad.values())) and reg["plot"] == "scores.png"
    assert m["settings"]["min_score"] == MIN_SCORE and m["settings"]["geometry"] == "manifest"
    assert "scores: 5 sample(s)" in stdout and "2 below 0.85 left out" in stdout and "scores.png" in stdout


def test_the_shards_carry_each_samples_plane_and_score(scored):
    _, _, _, out = scored
    m = read_manifest(out)
    rows = {s["key"]: s for s in m["samples"]}
    got = list(iter_shards(out))
    assert [s["meta"]["key"] for s in got] == list(rows)
    for s in got:
        meta, row = s["meta"], rows[s["meta"]["key"]]
        assert meta["registration"]["score"] == row["score"] and meta["registration"]["shift_px"] == row["shift_px"]
        assert meta["plane"]["distance_m"] == row["distance_m"] == meta["distance_m"]
        assert meta["plane"]["normal"] == row["plane_normal"]


def test_the_score_plot_is_a_png_of_sensible_size(scored, tmp_path, capsys):
    _, _, _, out = scored
    w, h = _png_size(out / "scores.png")
    assert (w, h) == (800, 420)  # figsize (8, 4.2) at 100 dpi
    img = np.asarray(Image.open(out / "scores.png").convert("RGB"), dtype=np.int32)
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)  # the left-out samples
    blue = (img[..., 2] > 150) & (img[..., 0] < 80)  # the kept ones
    assert red.sum() > 50 and blue.sum() > 50
    # rgbt report draws the same plot from the export folder
    assert main(["report", str(out), "--out", str(tmp_path / "rep")]) == 0
    assert _png_size(tmp_path / "rep" / "scores.png") == (800, 420)
    assert "5 scored sample(s)" in capsys.readouterr().out


def test_metadata_geometry_in_export_gives_the_datasets_planes(drone, tmp_path, monkeypatch, capsys):
    root, cal = drone
    monkeypatch.setattr(encode, "registration_score", _refuse)  # not asked: never computed
    out = tmp_path / "out"
    with pytest.warns(UserWarning, match="fixed distance"):
        rc = main(["export", "--rgb", str(root / "rgb"), "--thermal", str(root / "thermal"), "--calibration",
                   str(cal), "--geometry", "metadata", "--out", str(out), "--quiet"])
    assert rc == 0 and "scores:" not in capsys.readouterr().out
    with pytest.warns(UserWarning, match="fixed distance"):
        ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, geometry="metadata")
        want = [ds[i]["meta"] for i in range(len(ds))]
    got = [s["meta"] for s in iter_shards(out)]
    assert [g["plane"] for g in got] == [json.loads(json.dumps(w["plane"])) for w in want]
    assert [g["plane"]["source"] for g in got] == ["metadata:ground"] * 3 + ["fixed-fallback"]
    assert all("registration" not in g for g in got)
    m = read_manifest(out)
    assert [s["plane_source"] for s in m["samples"]] == [g["plane"]["source"] for g in got]
    assert [s["distance_m"] for s in m["samples"]] == [g["plane"]["distance_m"] for g in got]
    assert "no DJI" in m["samples"][3]["plane_note"] or "fixed distance" in m["samples"][3]["plane_note"]
    assert m["settings"]["geometry"] == "metadata" and "registration" not in m
    assert not (out / "scores.png").exists()


def _refuse(*args, **kwargs):
    raise AssertionError("registration_score called")


def test_a_dataset_that_scores_already_is_not_scored_again(drone, tmp_path, monkeypatch):
    root, cal = drone
    ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal, geometry="metadata", score=True)
    monkeypatch.setattr(encode, "registration_score", _refuse)
    with pytest.warns(UserWarning, match="fixed distance"):
        res = export_dataset(ds, tmp_path / "out", min_score=0.5, progress=False)
    m = read_manifest(tmp_path / "out")
    assert res.registration == m["registration"] and res.score_plot == tmp_path / "out" / "scores.png"
    # the pair without metadata is warped at the fixed 30 m: measured 0.96 at nadir, 20 m; the rest 0.93-0.96
    assert m["registration"]["scored"] == 4 and all(s["score"] > 0.5 for s in m["samples"])


def test_min_score_is_checked(drone, tmp_path):
    root, cal = drone
    ds = RGBTDataset.from_folders(root / "rgb", root / "thermal", cal)
    for bad in (-0.1, 1.5):
        with pytest.raises(ExportError, match="min_score"):
            export_dataset(ds, tmp_path / "out", min_score=bad, progress=False)
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 2  # no manifest: one-line error
    assert main(["export", "--rgb", str(root / "rgb"), "--thermal", str(root / "thermal"), "--calibration", str(cal),
                 "--geometry", "manifest", "--out", str(tmp_path / "o2"), "--quiet"]) == 2  # needs --manifest


def test_depth_dir_in_export(tmp_path):
    rig = geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))
    for d in ("rgb", "thermal", "depth"):
        (tmp_path / d).mkdir()
    scene = two_plane_scene(rig, seed=1)
    write_two_plane_scene(scene, tmp_path / "rgb" / "p0.jpg", tmp_path / "thermal" / "p0.png",
                          tmp_path / "depth" / "p0.png")
    cal = save_calibration(rig.calibration(30.0), tmp_path / "calibration.json")
    out = tmp_path / "out"
    assert main(["export", "--rgb", str(tmp_path / "rgb"), "--thermal", str(tmp_path / "thermal"), "--calibration",
                 str(cal), "--depth-dir", str(tmp_path / "depth"), "--score", "--out", str(out), "--quiet"]) == 0
    (s,) = list(iter_shards(out))
    m = read_manifest(out)
    row = m["samples"][0]
    assert s["meta"]["geometry"] == row["geometry"] == "depth" and row["plane_source"] == "depth"
    assert row["depth_path"].endswith("p0.png") and m["settings"]["depth_dir"] == str(tmp_path / "depth")
    want = RGBTDataset.from_folders(tmp_path / "rgb", tmp_path / "thermal", cal, depth_dir=tmp_path / "depth")[0]
    assert np.array_equal(s["valid"].numpy(), want["valid"].numpy())  # occluded and depth-less pixels left out
    assert row["score"] > 0.9 and max(map(abs, row["shift_px"])) < 0.3  # measured 0.947, 0.006 px


def test_depth_scale_in_export_changes_the_geometry(tmp_path):
    """``--depth-scale`` says how many metres a depth count is: half the true scale puts every pixel at half its
    distance, so the registration score falls (right scale measured 0.947)."""
    rig = geometry_rig(rgb_size=(640, 480), thermal_size=(320, 256))
    for d in ("rgb", "thermal", "depth"):
        (tmp_path / d).mkdir()
    write_two_plane_scene(two_plane_scene(rig, seed=1), tmp_path / "rgb" / "p0.jpg", tmp_path / "thermal" / "p0.png",
                          tmp_path / "depth" / "p0.png")
    cal = save_calibration(rig.calibration(30.0), tmp_path / "calibration.json")
    scores = {}
    for scale in ("0.001", "0.0005"):
        out = tmp_path / f"out{scale}"
        assert main(["export", "--rgb", str(tmp_path / "rgb"), "--thermal", str(tmp_path / "thermal"),
                     "--calibration", str(cal), "--depth-dir", str(tmp_path / "depth"), "--depth-scale", scale,
                     "--score", "--out", str(out), "--quiet"]) == 0
        m = read_manifest(out)
        assert m["settings"]["depth_scale"] == float(scale)
        scores[scale] = m["samples"][0]["score"]
    assert scores["0.001"] > 0.9 and scores["0.0005"] < scores["0.001"] - 0.05, scores
