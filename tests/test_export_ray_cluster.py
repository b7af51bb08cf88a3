"""The Ray engine on a real local cluster: a head node and a second worker node, each started with ``ray start``.

``rgbt export --engine ray --ray-address ADDR`` (paths as file:// URLs) writes the local engine's bytes, with a
progress bar in the driver; a driver killed mid-export leaves its finished shards, and ``--resume`` keeps them
and redoes the rest. The nodes run in their own sessions and are stopped (SIGTERM, then SIGKILL, to those
sessions' processes only) after the module; deselect with ``-m "not ray_cluster"``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import REPO, hidden_files, shard_shas, six_samples

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'rgbt[ray]')")

from rgbt.cli import main  # noqa: E402
from rgbt.export import export_dataset, read_export_manifest  # noqa: E402

pytestmark = pytest.mark.ray_cluster
TESTS = Path(__file__).resolve().parent
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session_pids(sid: int) -> list[int]:
    """Processes of the session we started (``ray start`` leads it): raylet, GCS, workers."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = (d / "stat").read_text()
                if int(stat[stat.rfind(")") + 2:].split()[3]) == sid:
                    pids.append(int(d.name))
    return pids


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM each node's session, wait up to 3 s, then SIGKILL what is left of those sessions (only ours).

    Some of a node's processes outlive SIGTERM (a 20 s wait always ran out): the wait is kept short."""
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and any(_session_pids(p.pid) for p in procs):
        time.sleep(0.5)
    for p in procs:
        for pid in _session_pids(p.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``ray start --head`` and ``ray start --address`` (1 CPU each) on this machine; yields the address."""
    logs = tmp_path_factory.mktemp("ray_logs")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(TESTS), os.environ.get("PYTHONPATH", "")]),
           "RAY_USAGE_STATS_ENABLED": "0"}
    address = f"127.0.0.1:{_free_port()}"
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--block", "--disable-usage-stats"]
    procs = [subprocess.Popen([RAY, "start", "--head", f"--port={address.split(':')[1]}", "--include-dashboard=false",
                               *common], env=env, start_new_session=True, stdout=open(logs / "head.log", "w"),  # noqa: SIM115
                              stderr=subprocess.STDOUT)]
    try:
        deadline = time.monotonic() + 120
        while subprocess.run([RAY, "status", f"--address={address}"], capture_output=True, env=env).returncode:
            if procs[0].poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"the Ray head did not start: {(logs / 'head.log').read_text()[-2000:]}")
            time.sleep(1)
        procs.append(subprocess.Popen([RAY, "start", f"--address={address}", *common], env=env, start_new_session=True,
                                      stdout=open(logs / "worker.log", "w"), stderr=subprocess.STDOUT))  # noqa: SIM115
        ray.init(address=address, configure_logging=False)
        try:
            while len([n for n in ray.nodes() if n["Alive"]]) < 2:
                if procs[1].poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"the worker node did not join: {(logs / 'worker.log').read_text()[-2000:]}")
                time.sleep(0.5)
        finally:
            ray.shutdown()
        yield address
    finally:
        _stop(procs)


@pytest.fixture
def helpers_on_path(monkeypatch):
    """The driver's Ray job gives its workers this PYTHONPATH (rgbt.export.distributed): the tests' helpers too."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), str(TESTS), os.environ.get("PYTHONPATH", "")]))


def test_cli_export_on_the_cluster_matches_the_local_engine(data, cluster, helpers_on_path, tmp_path, capsys):
    args = ["export", "--rgb", (data / "clean/rgb").as_uri(), "--thermal", (data / "clean/thermal").as_uri(),
            "--calibration", (data / "calibration.json").as_uri(), "--distance-m", "30", "--samples-per-shard", "1"]
    assert main([*args, "--out", str(tmp_path / "local"), "--quiet"]) == 0
    capsys.readouterr()
    assert main([*args, "--out", (tmp_path / "ray").as_uri(), "--engine", "ray", "--ray-address", cluster]) == 0
    out, err = capsys.readouterr()
    assert "wrote 3 sample(s) in 3 shard(s)" in out and "3/3" in err  # the driver's progress bar
    assert shard_shas(tmp_path / "ray") == shard_shas(tmp_path / "local") and len(shard_shas(tmp_path / "local")) == 3
    assert read_export_manifest(tmp_path / "ray")["complete"] and not ray.is_initialized()


def test_killed_driver_keeps_finished_shards_and_resume_redoes_the_rest(data, cluster, helpers_on_path, tmp_path):
    ref = tmp_path / "local"
    export_dataset(six_samples(data), ref, samples_per_shard=2, progress=False)
    out, ready, go = tmp_path / "out", tmp_path / "ready", tmp_path / "go"
    code = f"""
import sys
sys.path[:0] = [{str(REPO)!r}, {str(TESTS)!r}]
from pathlib import Path
from helpers import PausingDataset, six_samples
from rgbt.export import export_dataset
ds = PausingDataset(six_samples(Path({str(data)!r})), at=2, ready=Path({str(ready)!r}), go=Path({str(go)!r}))
export_dataset(ds, {str(out)!r}, samples_per_shard=2, progress=False, engine="ray", ray_address={cluster!r})
"""
    driver = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              env={**os.environ, "PYTHONPATH": os.environ["PYTHONPATH"]})
    try:
        deadline = time.monotonic() + 240
        done = [out / "index" / f"shard-{k:06d}.json" for k in (0, 2)]
        while not (ready.exists() and all(f.exists() for f in done)):  # shard 1 paused, shards 0 and 2 finished
            if driver.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"the driver did not get there: {driver.communicate()[0][-3000:]}")
            time.sleep(0.2)
        before = shard_shas(out)
        driver.kill()
        driver.wait(30)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert set(before) == {"shard-000000.tar", "shard-000002.tar"} and not read_manifest_exists(out)
    res = export_dataset(six_samples(data), out, samples_per_shard=2, resume=True, progress=False, engine="ray",
                         ray_address=cluster)
    assert res.shards_resumed == ["shard-000000.tar", "shard-000002.tar"] and res.shards_written == ["shard-000001.tar"]
    assert any("stale lock" in n for n in res.notes)  # the killed driver's job lock, taken over
    assert shard_shas(out) == shard_shas(ref) and {k: shard_shas(out)[k] for k in before} == before
    m = read_export_manifest(out)
    assert m["complete"] and m["num_samples"] == 6 and len({s["key"] for s in m["samples"]}) == 6
    assert not hidden_files(out)


def read_manifest_exists(out: Path) -> bool:
    """The manifest is written once, by the driver, at the end: a killed driver left none."""
    return (out / "manifest.json").exists()
