"""Degenerate hypotheses size nothing: quads recognised, windows, batches, profiles and enlargement bounded,
and the reported blow-ups run under an address-space limit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import DEGENERATE_QUADS, REALDATA
from helpers import TAG_BOARD as BOARD

import rgbt
from rgbt.detect import detector, edges, refine_corners, template
from rgbt.detect.geometry import sane_quads
from rgbt.detect.tags import n_cells


def test_degenerate_quads_are_recognised_and_size_nothing():
    size = (1024, 768)
    good = np.array([[[100, 100], [160, 102], [158, 161], [99, 158]]], float)
    bad = np.stack(list(DEGENERATE_QUADS.values()))
    assert sane_quads(good, size).all() and not sane_quads(bad, size).any()
    n = 10
    win = template.template_windows(np.concatenate([good, bad]), n, 1.0, size)
    assert (win[0] >= 0).all() and (win[1:] == -1).all()
    # the template fit's windows: one tag at most MAX_TAG_WINDOW_PX, one batch at most the budget
    big = np.array([[0, 0], [340, 0], [340, 340], [0, 340]], float) + 10
    many = np.repeat(big[None], 300, axis=0)
    w = template.template_windows(many, n, 0.5, size)
    area = (w[:, 2] - w[:, 0] + 1) * (w[:, 3] - w[:, 1] + 1)
    assert (w[:, 0] >= 0).all() and area.max() <= template.MAX_TAG_WINDOW_PX
    batches = template.template_batches(w)
    assert sorted(np.concatenate(batches).tolist()) == list(range(300))
    assert max(area[b].sum() for b in batches) <= template.MAX_TEMPLATE_BATCH_PX
    # edge profiles: however many tags, one pass samples at most MAX_PROFILE_SAMPLES intensities
    seen = []
    orig = edges._refine_edges_once

    def spy(gray, corners, *a):
        seen.append(len(corners))
        return orig(gray, corners, *a)

    mp = pytest.MonkeyPatch()
    mp.setattr(edges, "_refine_edges_once", spy)
    try:
        quads = np.repeat(np.array([[[50, 50], [110, 50], [110, 110], [50, 110]]], float), 1500, axis=0)
        refine_corners(np.full((300, 300), 128, np.uint8), quads, np.resize(BOARD.tag_ids, 1500), BOARD,
                       method="edges", sigma_px=20.0)
    finally:
        mp.undo()
    per_tag = 4 * n_cells(BOARD) * 5 * (2 * int(np.ceil(edges.MAX_PROFILE_HALF_PX / 0.25)) + 1)
    assert max(seen) * per_tag <= edges.MAX_PROFILE_SAMPLES and sum(seen) >= 1500
    # enlargement before decoding: at most 4x, and never beyond max_detect_px
    assert detector.detect_scale((160, 120), 2600, 10**9) == 4.0
    assert detector.detect_scale((2000, 1500), 2600, 10**9) == 1.0
    assert detector.detect_scale((160, 120), 2600, 1) == 1.0


_MEMORY_SCRIPT = """
import json, resource, sys
import cv2
import numpy as np
cv2.setNumThreads(1)
import rgbt.detect as D
from rgbt.board import Board, load_board
from rgbt.detect import backends, detector, tags, template
def status_kb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])
# The budget is on top of what this process holds once its libraries are loaded (their address-space
# reservations differ between builds and machines): limit = VmSize now + budget. The peak memory reported is
# VmHWM (peak RSS) growth over the RSS now.
base_rss_kb = status_kb("VmRSS")
limit = status_kb("VmSize") * 1024 + int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
import atexit
atexit.register(lambda: print("peak_growth_mb", (status_kb("VmHWM") - base_rss_kb) / 1024, file=sys.stderr))
which = sys.argv[2]
if which == "tiny_crop":  # detect(160x120 crop, min_detect_px=1) once tried 8.6 GB in GaussianBlur
    d = D.detect(np.load(sys.argv[3]), load_board(sys.argv[4]), camera="rgb", min_detect_px=1)
    print("ok", len(d))
elif which == "many_big_tags":  # template fit on 40 tags of ~400 px windows: ~2 GB if not batched
    template.MAX_TEMPLATE_BATCH_PX = 500_000  # (a quarter of the default, so that this runs in seconds)
    gray = np.full((1024, 1024), 200, np.uint8)
    gray[300:620, 300:620] = 30
    q = np.array([[300, 300], [620, 300], [620, 620], [300, 620]], float) - 0.5
    Q = q[None] + np.random.default_rng(0).normal(0, 1, (40, 4, 2))
    cells = np.stack([tags.tag_cells("tag36h11", 2, i) for i in range(40)])
    out = template.refine_template(gray, Q, cells, 3.0, 1e9, iterations=0)
    print("ok", int(out[2].sum()))
elif which == "real_fisheye":  # detect_file(top.png) once used 23 GB; with degenerate decoder output too
    board = load_board(sys.argv[4])
    print("ok", len(D.detect_file(sys.argv[3], board)))
    orig = detector.decode
    bad = np.array(json.loads(sys.argv[5]), float)
    def glitchy(img_u8, b, backend, refine):
        raw = orig(img_u8, b, backend, refine)
        ids = np.resize(raw.ids[:3], len(bad))
        return backends.Raw(np.concatenate([raw.ids, ids]), np.concatenate([raw.corners, bad]),
                      np.concatenate([raw.rejected, bad]), raw.size)
    detector.decode = glitchy
    print("ok", len(D.detect_file(sys.argv[3], board)))
"""


@pytest.fixture(scope="module")
def tiny_crop(tmp_path_factory):
    """The reported case: view_002 of generate_dataset(seed=0, rgb_size=(1600, 1200)) resized to 160x120."""
    from rgbt.synthetic import generate_dataset

    out = generate_dataset(tmp_path_factory.mktemp("tiny"), n_board=3, n_facade=0, seed=0, rgb_size=(1600, 1200),
                           progress=False)
    img = cv2.imread(str(out / "board" / "rgb" / "view_002.jpg"))[..., ::-1]
    np.save(out / "small.npy", cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA))
    return out / "small.npy", out / "board.yaml"


def _peak_growth_mb(res: subprocess.CompletedProcess) -> float:
    return float(res.stderr.rsplit("peak_growth_mb", 1)[1].split()[0])


def _run_limited(tmp_path: Path, *args: str, limit_gb: float = 1.5) -> subprocess.CompletedProcess:
    """Run one case of ``_MEMORY_SCRIPT`` with ``limit_gb`` of address space beyond what the process holds after
    its imports."""
    script = tmp_path / "limited.py"
    script.write_text(_MEMORY_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(Path(rgbt.__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MALLOC_ARENA_MAX": "2"}
    return subprocess.run([sys.executable, str(script), str(int(limit_gb * 2**30)), *args], capture_output=True,
                          text=True, env=env, timeout=300)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS is a Linux address-space limit")
def test_memory_stays_bounded_under_an_address_space_limit(tmp_path, tiny_crop):
    """The reported blow-ups, each in a process allowed 1.5 GB of address space beyond what it holds after its
    imports (what libraries reserve differs between machines, so the limit is relative to that baseline), with
    the peak RSS growth (VmHWM over the RSS after the imports) bounded at 1.5x its measured value: 6.7 MB for the
    crop (it once tried 8.6 GB), 50 MB for top.png (once 23 GB); 40 big tags in one template fit 172 MB batched
    under a 1 GB budget (in one piece they die there: 787 MB reached, 412 MB more asked for)."""
    res = _run_limited(tmp_path, "tiny_crop", str(tiny_crop[0]), str(tiny_crop[1]))
    assert res.returncode == 0 and res.stdout.startswith("ok"), res.stderr[-800:]
    assert _peak_growth_mb(res) < 10, res.stderr[-300:]
    res = _run_limited(tmp_path, "many_big_tags", limit_gb=1.0)
    assert res.returncode == 0 and res.stdout.strip() == "ok 40", res.stderr[-800:]
    assert _peak_growth_mb(res) < 260, res.stderr[-300:]
    top = REALDATA / "aprilgrid_rs_tag36h11" / "top.png"
    if top.is_file():
        bad = [q.tolist() for q in DEGENERATE_QUADS.values()]
        res = _run_limited(tmp_path, "real_fisheye", str(top), str(top.parent / "aprilgrid_6x6.json"),
                           json.dumps(bad))
        assert res.returncode == 0, res.stderr[-800:]
        assert [line.split()[0] for line in res.stdout.split("\n") if line] == ["ok", "ok"], res.stdout
        assert _peak_growth_mb(res) < 75, res.stderr[-300:]
