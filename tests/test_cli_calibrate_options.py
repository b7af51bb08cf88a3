"""``rgbt calibrate``'s options through the command line, each by an effect it has on the file (issue 13).

One small rendered flight (8 board pairs, RGB 640x480) for the whole module. Detection is the costly step and
does not depend on these options, so the module reuses each image's real detection (``cached_detect_files``,
keyed by the file's bytes, camera and backend) across the runs: the calibration itself runs in full each time.
"""

from __future__ import annotations

import copy
import hashlib
import json
import shutil
import sys

import pytest

import rgbt.pipeline
from rgbt.cli import main
from rgbt.detect import backends, detect_files
from rgbt.intrinsics import save_camera
from rgbt.synthetic import generate_dataset, load_ground_truth

pytestmark = pytest.mark.usefixtures("shared_detections")  # the same flights, calibrated many ways

N_PAIRS = 8


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A rendered flight (8 board pairs, 1 facade, RGB 640x480) and its true cameras as one-camera files."""
    root = tmp_path_factory.mktemp("cli_calibrate")
    fl = generate_dataset(root / "flight", n_board=N_PAIRS, n_facade=1, seed=0, rgb_size=(640, 480), progress=False)
    truth = load_ground_truth(fl)["rig"]
    save_camera(truth.rgb, root / "rgb_cam.json")
    save_camera(truth.thermal, root / "thermal_cam.json")
    return root, fl


@pytest.fixture(scope="module", autouse=True)
def cached_detect_files():
    """``rgbt.pipeline.detect_files`` that detects each (file bytes, camera, backend) once per module."""
    cache: dict[tuple, object] = {}

    def key(path, camera, backend):
        return hashlib.sha256(open(path, "rb").read()).hexdigest(), camera, backend

    def cached(paths, board, camera="auto", backend="opencv", **kw):
        todo = [p for p in paths if key(p, camera, backend) not in cache]
        if todo:
            dets, failures = detect_files(todo, board, camera=camera, backend=backend, **kw)
            for d in dets:
                cache[key(d.path, camera, backend)] = d
            for p, msg in failures:
                cache[key(p, camera, backend)] = msg
        got = [copy.deepcopy(cache[key(p, camera, backend)]) for p in paths]
        for p, d in zip(paths, got, strict=True):
            if not isinstance(d, str):
                d.path = type(d.path)(p)  # a copy of a file detected before: its own path
        return ([d for d in got if not isinstance(d, str)],
                [(str(p), d) for p, d in zip(paths, got, strict=True) if isinstance(d, str)])

    mp = pytest.MonkeyPatch()
    mp.setattr(rgbt.pipeline, "detect_files", cached)
    yield
    mp.undo()


def _calibrate(tiny, out, *extra, cameras=True, images=True):
    root, fl = tiny
    argv = ["calibrate", "--board", str(fl / "board.yaml"), "--out", str(out), "--no-progress"]
    if images:
        argv += ["--rgb", str(fl / "board/rgb"), "--thermal", str(fl / "board/thermal")]
    if cameras:
        argv += ["--rgb-camera", str(root / "rgb_cam.json"), "--thermal-camera", str(root / "thermal_cam.json")]
    return main([*argv, *map(str, extra)])


def _load(path):
    return json.loads(path.read_text())


def _points_per_pair(cal):
    return {p["pair"]: p["n_points"] for p in cal["errors"]["registration"]["homography"]["per_pair"]}


def test_calibrate_seed_and_holdout_decide_the_held_out_pairs(tiny, tmp_path):
    """--seed: the same seed gives the same file twice, another seed other held-out pairs; --holdout: how many."""
    a, b, c, d = (tmp_path / f"{n}.json" for n in "abcd")
    assert _calibrate(tiny, a, "--seed", "1", "--holdout", "0.5") == 0
    assert _calibrate(tiny, b, "--seed", "1", "--holdout", "0.5") == 0
    one, two = _load(a), _load(b)
    # each file names its own sidecar (a.errors.json, b.errors.json); everything else, and the sidecars, equal
    assert one["errors"].pop("details") == "a.errors.json" and two["errors"].pop("details") == "b.errors.json"
    side_a, side_b = _load(tmp_path / "a.errors.json"), _load(tmp_path / "b.errors.json")
    assert side_a.pop("calibration") == "a.json" and side_b.pop("calibration") == "b.json"  # and back
    assert one == two and side_a == side_b
    assert _calibrate(tiny, c, "--seed", "2", "--holdout", "0.5") == 0
    held = {k: _load(p)["errors"]["holdout"] for k, p in (("a", a), ("c", c))}
    assert held["a"]["seed"] == 1 and held["c"]["seed"] == 2
    assert len(held["a"]["heldout_pairs"]) == len(held["c"]["heldout_pairs"]) == N_PAIRS // 2
    assert set(held["a"]["heldout_pairs"]) != set(held["c"]["heldout_pairs"])
    assert _calibrate(tiny, d, "--seed", "1", "--holdout", "0.25") == 0
    quarter = _load(d)["errors"]["holdout"]
    assert quarter["fraction"] == 0.25 and len(quarter["heldout_pairs"]) == N_PAIRS // 4
    assert len(quarter["fit_pairs"]) == N_PAIRS - N_PAIRS // 4


def test_calibrate_lens_models_solver_centres_and_report(tiny, tmp_path, capsys):
    """--model-rgb/--model-thermal: the fitted models; --extrinsics: the solver kept; --no-centres: 4 points per
    tag instead of 5; --report: the plots beside the file; --backend opencv (the default decoder)."""
    with_centres, out, rep = tmp_path / "centres.json", tmp_path / "cal.json", tmp_path / "report"
    assert _calibrate(tiny, with_centres, "--seed", "3", "--holdout", "0.5") == 0
    rc = _calibrate(tiny, out, "--seed", "3", "--holdout", "0.5", "--model-rgb", "pinhole-rational",
                    "--model-thermal", "pinhole-rational", "--extrinsics", "stereo", "--no-centres",
                    "--backend", "opencv", "--report", rep, cameras=False)
    text = capsys.readouterr().out
    assert rc == 0, text
    cal = _load(out)
    assert cal["rgb"]["model"] == cal["thermal"]["model"] == "pinhole-rational"
    assert len(cal["rgb"]["dist_coeffs"]) == len(cal["thermal"]["dist_coeffs"]) == 8  # k1 k2 p1 p2 k3 k4 k5 k6
    assert cal["extrinsics"]["method"] == "stereo" and "(stereo)" in text
    # the same held-out pairs (same seed and fraction): a tag's 4 corners without its centre, 4/5 of the points
    five, four = _points_per_pair(_load(with_centres)), _points_per_pair(cal)
    assert set(five) == set(four) and len(four) == N_PAIRS // 2
    for pair in five:
        assert four[pair] * 5 == five[pair] * 4, (pair, four[pair], five[pair])  # measured: exactly 4/5
    names = {p.name for p in rep.iterdir()}
    assert {"report.txt", "errors_scatter.png", "overlay.png", "per_view_rms.png"} <= names
    assert f"wrote {rep / 'report.txt'}" in text
    # the stereo solver cannot mix a pinhole and a fisheye camera: named, nothing written
    bad = tmp_path / "mixed.json"
    assert _calibrate(tiny, bad, "--model-thermal", "fisheye", "--extrinsics", "stereo", cameras=False) == 2
    assert "cannot mix pinhole-radtan and fisheye" in capsys.readouterr().err and not bad.exists()


def test_calibrate_manifest_and_outlier_px(tiny, tmp_path, capsys):
    """--manifest: the pairs the CSV lists (a wrong one among them); --outlier-px: the rejection floor that
    decides whether the wrong pair is kept."""
    root, fl = tiny
    rows = [f"board/rgb/view_{i:03d}.jpg,board/thermal/view_{i:03d}.png,pair{i}" for i in range(6)]
    rows.append("board/rgb/view_006.jpg,board/thermal/view_007.png,wrong")  # RGB of view 6, thermal of view 7
    csv = fl / "pairs.csv"
    csv.write_text("rgb,thermal,name\n" + "\n".join(rows) + "\n")
    out, loose = tmp_path / "cal.json", tmp_path / "loose.json"
    assert _calibrate(tiny, out, "--manifest", csv, "--holdout", "0", "--extrinsics", "stereo", images=False) == 0
    assert "pairing (manifest" in capsys.readouterr().out
    cal = _load(out)
    assert cal["inputs"]["manifest"] == str(csv) and cal["inputs"]["pairs"] == 7
    ext = cal["extrinsics"]
    assert "wrong" in cal["errors"]["extrinsics"]["rejected_pairs"], cal["errors"]["extrinsics"]
    assert sorted(cal["errors"]["extrinsics"]["inlier_pairs"]) == [f"pair{i}" for i in range(6)]
    # a floor of 1000 px keeps the wrong pair: the pose it gives fails the quality check (exit 4 and nothing
    # written without --force, as tests/test_cmd_calibrate_refusal.py shows); --force writes it, marked failed
    argv = ["--manifest", csv, "--holdout", "0", "--extrinsics", "stereo", "--outlier-px", "1000"]
    assert _calibrate(tiny, loose, *argv, "--force", images=False) == 0
    assert "failed its quality check; written anyway (--force)" in capsys.readouterr().out
    kept = _load(loose)
    solved = kept["errors"]["extrinsics"]
    assert "wrong" in solved["inlier_pairs"] and not solved["rejected_pairs"]
    assert kept["quality"]["status"] == "failed" and kept["quality"]["forced"] is True
    assert kept["extrinsics"]["t_m"] != ext["t_m"]


def test_calibrate_check_scenes_and_strict(tiny, tmp_path, capsys):
    """--check-rgb/--check-thermal/--check-board: errors measured on the far scenes; --strict: an unpaired image
    stops the run (without it: listed and ignored)."""
    root, fl = tiny
    out = tmp_path / "cal.json"
    assert _calibrate(tiny, out, "--check-rgb", fl / "facade/rgb", "--check-thermal", fl / "facade/thermal",
                      "--check-board", fl / "facade_board.yaml", "--distance-m", "30") == 0
    checks = _load(out)["errors"]["checks"]
    assert checks["homography"]["overall"]["n_points"] == 200  # 40 tags x 5 points of the one facade
    assert checks["homography"]["overall"]["rms"] < 0.43  # measured 0.285 px: the true cameras, H(30 m)
    rgb = tmp_path / "rgb"
    shutil.copytree(fl / "board/rgb", rgb)
    shutil.copy(rgb / "view_000.jpg", rgb / "view_099.jpg")
    capsys.readouterr()
    argv = ["--rgb", rgb, "--thermal", fl / "board/thermal"]
    assert _calibrate(tiny, tmp_path / "strict.json", *argv, "--strict", images=False) == 2
    assert "view_099.jpg" in capsys.readouterr().err and not (tmp_path / "strict.json").exists()
    assert _calibrate(tiny, tmp_path / "lax.json", *argv, images=False) == 0
    assert "view_099.jpg" in capsys.readouterr().err


def test_calibrate_sweep(tiny, tmp_path, capsys):
    """--sweep: the paper's resize sweep, 17 scales from 90 % to 10 %, in the file and printed."""
    root, fl = tiny
    csv = fl / "three.csv"
    csv.write_text("rgb,thermal\n" + "".join(f"board/rgb/view_{i:03d}.jpg,board/thermal/view_{i:03d}.png\n"
                                             for i in range(3)))
    out = tmp_path / "cal.json"
    assert _calibrate(tiny, out, "--manifest", csv, "--holdout", "0", "--sweep", images=False) == 0
    text = capsys.readouterr().out
    sweep = _load(out)["errors"]["sweep"]
    assert [round(r["scale"], 2) for r in sweep] == [round(0.9 - 0.05 * i, 2) for i in range(17)]
    assert sweep[0]["rgb_size"] == [576, 432] and sweep[0]["points"] > sweep[-1]["points"]
    assert "0.90" in text or "90%" in text or "90 %" in text


def test_calibrate_backend_pupil_without_the_package(tiny, tmp_path, monkeypatch, capsys):
    """--backend pupil reaches the decoder: without pupil-apriltags, a one-line error naming it (exit 2)."""
    backends.pupil_detector.cache_clear()
    monkeypatch.setitem(sys.modules, "pupil_apriltags", None)  # "import pupil_apriltags" now fails
    out = tmp_path / "cal.json"
    try:
        rc = _calibrate(tiny, out, "--backend", "pupil", "--holdout", "0")
    finally:
        backends.pupil_detector.cache_clear()
    err = capsys.readouterr().err
    assert rc == 2 and "pupil-apriltags" in err and "Traceback" not in err and not out.exists()
