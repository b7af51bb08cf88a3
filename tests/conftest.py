"""Shared fixtures: synthetic rigs and flights rendered once per test session."""

from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import pytest

# --- speed (issue 13): bytecode written and reused, as Python does by default, even where the environment says
# PYTHONDONTWRITEBYTECODE (this machine does): otherwise every xdist worker, the forkserver and each of the tests'
# ~90 Python subprocesses (the CLI, scripts, the README's blocks) compile rgbt/ again from source (0.2-0.5 s of
# CPU each). Set before the imports below, so the controller writes the first .pyc files before the workers start;
# the files go to __pycache__/ folders of the checkout (git-ignored); site-packages has its own (pip compiles them).
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

from rgbt.calibration import load_calibration  # noqa: E402
from rgbt.synthetic import generate_dataset, load_ground_truth, make_rig  # noqa: E402

# --- speed (issue 13): the environment of the xdist workers and of the tests' subprocesses (they inherit the
# controller's, set here before they start)
WORKER_ENV = {
    # glibc returns every freed block over its mmap threshold (at most 32 MB) to the kernel, so the suite's many
    # 2400x1800 float64 images (35 MB each) were fresh zeroed pages on every allocation: ~25 % of the suite's CPU
    # went to page faults. Other C libraries ignore these names. What the memory tests measure (RSS slopes, peaks
    # under address-space limits) does not depend on where glibc takes a block from.
    "MALLOC_MMAP_THRESHOLD_": str(1 << 30), "MALLOC_TRIM_THRESHOLD_": str(1 << 30),
    # numpy asks the kernel for transparent huge pages (madvise) for every array of 4 MB or more; where the kernel
    # zeroes, and first compacts memory for, each 2 MB page at its first touch (this VM: transparent_hugepage
    # enabled=madvise, defrag=madvise), that cost half the time of a 2400x1800 render, more the fuller the page
    # cache: 4 renders 4.8-6.4 s with huge pages, 2.3-2.4 s without (system time 6.9-8.3 s -> 0.9 s). numpy's
    # documented switch; the values computed do not depend on it.
    "NUMPY_MADVISE_HUGEPAGE": "0",
}
# With xdist workers on every core, one thread per worker: torch's and OpenBLAS's OpenMP pools and OpenCV's
# pthreads pool of each worker otherwise spin against the other worker's (measured on 2 cores: 32 % less wall time
# and 29 % less CPU for the same tests).
WORKER_THREADS = {"OMP_NUM_THREADS": "1", "OPENCV_FOR_THREADS_NUM": "1"}


def pytest_configure(config):
    # the DataLoader tests' forkserver (helpers.WORKER_START) imports these once, before its first worker
    import multiprocessing

    multiprocessing.set_forkserver_preload(["torch", "kornia", "cv2", "rgbt.dataset", "rgbt.transforms",
                                            "rgbt.export", "helpers"])
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return  # a worker: the controller set its environment before starting it
    env = dict(WORKER_ENV)
    if (config.getoption("numprocesses", default=None) or 0) > 1:
        env.update(WORKER_THREADS)
    for name, value in env.items():
        os.environ.setdefault(name, value)


@pytest.fixture
def one_torch_thread():
    """One torch thread, as in a DataLoader worker (and kind to the shared 2-core test machine)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def rig():
    """The default synthetic rig (seed 0): RGB 2400x1800, thermal 640x512."""
    return make_rig(seed=0)


@pytest.fixture(scope="session")
def flight_dir(tmp_path_factory) -> Path:
    """A rendered synthetic flight: 24 board pairs (1.2-2.6 m) and 4 facade scenes (20-40 m); built once per run."""
    from helpers import built_once

    return built_once(tmp_path_factory, "flight",
                      lambda out: generate_dataset(out, n_board=24, n_facade=4, seed=0, progress=False))


@pytest.fixture(scope="session")
def flight_truth(flight_dir):
    return load_ground_truth(flight_dir)


# --- intrinsics: exact synthetic views of the default rig's board, and one thermal calibration of them
@pytest.fixture(scope="session")
def views_by_camera(rig):
    """24 views (seed 1, 0.25 px noise) of the board by each camera: {"rgb": [...], "thermal": [...]}."""
    from helpers import views_by_camera_of

    return views_by_camera_of(rig)


@pytest.fixture(scope="session")
def thermal_radtan(rig, views_by_camera):
    """``calibrate_camera`` of the thermal views (pinhole-radtan)."""
    from rgbt.intrinsics import calibrate_camera

    return calibrate_camera(views_by_camera["thermal"], rig.board, image_size=rig.thermal.image_size,
                            name="thermal")


# --- export: the small rendered flight every export test file reads (clean/ and dirty/ copies)
@pytest.fixture(scope="session")
def data(tmp_path_factory) -> Path:
    from helpers import export_data

    return export_data(tmp_path_factory)


# --- rig/pairing/pipeline
@pytest.fixture(scope="session")
def exact0(rig):
    """Exact projections (+ noise) of the default rig: 20 board pairs and 5 facade scenes."""
    from helpers import board_pairs, facade_pairs

    return board_pairs(rig, 20, seed=3), facade_pairs(rig, 5, seed=4)


# Two rendered flights, each calibrated once by ``rgbt calibrate``: A = the default synthetic rig (seed 0) with
# a smaller RGB sensor to keep the tests quick; B = another seed, RGB size, 3 cm baseline and the paper's 5x7
# board with two holes.
@pytest.fixture(scope="session")
def flight_a(tmp_path_factory, detections_store):
    from helpers import built_once, calibrate_flight, detections_shared

    def build(out):
        generate_dataset(out, n_board=14, n_facade=3, seed=0, rgb_size=(1600, 1200), progress=False)
        with detections_shared(detections_store):  # the tests that calibrate it again find these
            calibrate_flight(out)

    out = built_once(tmp_path_factory, "rig_a", build)
    return out, load_calibration(out / "calibration.json"), load_ground_truth(out)


@pytest.fixture(scope="session")
def flight_b(tmp_path_factory, detections_store):
    from helpers import PAPER_BOARD, built_once, calibrate_flight, detections_shared

    def build(out):
        generate_dataset(out, n_board=12, n_facade=3, seed=5, rgb_size=(2000, 1500), baseline_m=0.03,
                         board=PAPER_BOARD, progress=False)
        with detections_shared(detections_store):
            calibrate_flight(out)

    out = built_once(tmp_path_factory, "rig_b", build)
    return out, load_calibration(out / "calibration.json"), load_ground_truth(out)


# --- speed (issue 13): tests that calibrate the same rendered flights with different options share detections
@pytest.fixture(scope="session")
def detections_store(tmp_path_factory) -> Path:
    """A folder of this test run common to its xdist workers (``helpers.run_root``): pickled detections."""
    from helpers import run_root

    store = run_root(tmp_path_factory) / "shared-detections"
    store.mkdir(exist_ok=True)
    return store


@pytest.fixture
def shared_detections(detections_store):
    """``rgbt.detect.files.detect`` (what every file detection goes through) remembered across this run's tests,
    in every worker (``helpers.memo_detect`` through ``helpers.detections_shared``); opt-in per module with
    ``pytestmark = pytest.mark.usefixtures("shared_detections")``."""
    from helpers import detections_shared

    with detections_shared(detections_store):
        yield


# --- cli/flaky (issue 13): every test starts from the same global random state
@pytest.fixture(autouse=True)
def _seeded_global_random():
    """``random``, numpy's legacy global generator and torch's default generator seeded before every test: a test
    that draws from them without a generator of its own (``torch.rand(...)``) draws the same numbers on every run,
    whatever ran before it."""
    import random

    import numpy as np
    import torch

    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    yield


# --- property-based tests (hypothesis): one profile for every tests/test_properties_*.py, fast and repeatable
try:
    import os

    from hypothesis import HealthCheck, Phase, settings
except ImportError:  # hypothesis is in the dev extra; without it only the property tests fail (at import)
    pass
else:
    settings.register_profile("rgbt", max_examples=40, deadline=None, derandomize=True, print_blob=True,
                              suppress_health_check=[HealthCheck.too_slow])
    # scripts/mutation_check.py runs the property tests once per mutant: fewer examples there
    # (and no shrinking: a mutant only needs a failing example, not the smallest one)
    settings.register_profile("mutation", max_examples=12, deadline=None, derandomize=True, database=None,
                              phases=[Phase.explicit, Phase.generate], suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile(os.environ.get("RGBT_HYPOTHESIS_PROFILE", "rgbt"))


# --- speed/coverage (issue 13): the slowest modules first, so that with two xdist workers (--dist loadscope,
# --no-loadscope-reorder: modules are handed out in this order) the long ones do not start last. CPU seconds
# measured on the 2-core machine (whole module, fixtures included); every other module keeps its place after them.
SLOW_MODULES = ("test_readme.py",                  # 56-64 s CPU (xdist worker, with coverage; session 7; 92 before)
                "test_cmd_calibrate_refusal.py",   # 40 s (builds flight_dir and flight_a for both workers)
                "test_realdata.py",                # 60 s, with the two grouped with it (SCOPE_GROUPS) 90 s;
                "test_realdata_chessboard_sb.py",  # 26 s   skipped without ../shared/realdata
                "test_realdata_verdict.py",        # 4 s
                "test_cmd_calibrate.py",           # 19 s (builds flight_b)
                "test_export_ray_cluster.py",      # 3 s CPU here, but ~18 s of wall for the Ray nodes
                "test_cli_command_options.py",     # 14 s
                "test_detect_points_saddle.py",    # 16 s
                "test_cli_calibrate_options.py",   # 15-17 s
                "test_dataset.py")                 # 8 s


# Modules that run on one worker, one after the other (xdist's loadscope hands out these groups as one unit): the
# real-data modules detect the same photographs, and benchmarks.realdata._detect remembers them per process.
SCOPE_GROUPS = {"test_realdata.py": "real photographs", "test_realdata_verdict.py": "real photographs",
                "test_realdata_chessboard_sb.py": "real photographs"}


@pytest.hookimpl(optionalhook=True)  # xdist's hook: unknown where xdist is off (-p no:xdist)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadscope`` with SCOPE_GROUPS: a grouped module's scope is its group's name."""
    if config.getvalue("dist") != "loadscope":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class _Grouped(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return SCOPE_GROUPS.get(Path(nodeid.split("::", 1)[0]).name) or super()._split_scope(nodeid)

    return _Grouped(config, log)


def pytest_collection_modifyitems(config, items):
    """Move the tests of SLOW_MODULES to the front (stable: each module's own order is kept)."""
    rank = {name: k for k, name in enumerate(SLOW_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


# --- speed/coverage (issue 13): the coverage total in one line at the end of the run (pyproject.toml's addopts)
def pytest_terminal_summary(terminalreporter, config):
    """pytest-cov's combined data (``--cov=rgbt --cov-branch``, all xdist workers): covered statements and
    branches over all of them, as coverage.py's total."""
    plugin = config.pluginmanager.getplugin("_cov")
    cov = getattr(getattr(plugin, "cov_controller", None), "cov", None)
    if cov is None:
        return
    try:
        total = cov.report(ignore_errors=True, output_format="total", file=io.StringIO())
    except Exception as e:  # coverage's NoDataError and the like: say so, do not fail the run
        terminalreporter.write_line(f"coverage of rgbt/: not available ({e})")
        return
    terminalreporter.write_line(f"coverage of rgbt/ (statements and branches, pytest-cov): {total:.1f}%")
