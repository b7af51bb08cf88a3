"""Every code block of README.md runs as written after ``rgbt demo`` (a small, fast variant of the demo).

The convention, by a block's fence info string:

- ``bash`` / ``python``: run, in README order, in one folder holding the demo's output ``demo_out/`` (with the
  repository's ``scripts/`` and ``configs/`` beside it). A bash block runs with ``bash -euo pipefail -c``; a
  python block is saved as a file and run with ``python FILE``, so code under ``if __name__ == "__main__":``
  runs (and DataLoader workers can start it again).
- ``bash no-run`` / ``python no-run``: shown, never run (installs, cluster jobs, the test suite itself).
- ``yaml``: board files: each ``---`` document must load as a board.
- ``text`` or no info string: output, shown as printed.

The README's ``rgbt demo`` (in the Quick start's install line, ``no-run``) is the full-size demo; here it runs
as ``rgbt demo --out demo_out`` with ``DEMO_ARGS`` (fewer views and scenes, a small RGB sensor). The training
script's blocks must print its loss falling.
"""

from __future__ import annotations

import os
import re
import runpy
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from rgbt.board import Board
from rgbt.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RUN = {"bash", "python"}
KNOWN = RUN | {"bash no-run", "python no-run", "yaml", "text", ""}
# 5 training scenes: the fewest that still make two shards of 4 + 1 (`--samples-per-shard 4`) for the README's
# webdataset DataLoader with num_workers=2 (a worker without a shard fails); 3 of them for `rgbt preview --index 0 1 2`.
DEMO_ARGS = ["--views", "10", "--facades", "2", "--scenes", "5", "--rgb-size", "640x480", "--no-progress"]
TIMEOUT_S = 1200


def readme_blocks(text: str) -> list[tuple[int, str, str]]:
    """(line, info string, code) of every fenced code block, in order."""
    blocks, info, start, buf = [], None, 0, []
    for n, line in enumerate(text.splitlines(), 1):
        if info is None:
            m = re.match(r"^```(.*)$", line)
            if m:
                info, start, buf = m.group(1).strip(), n, []
        elif line.startswith("```"):
            blocks.append((start, info, "\n".join(buf) + "\n"))
            info = None
        else:
            buf.append(line)
    assert info is None, f"README.md:{start}: unclosed code block"
    return blocks


def _commands(code: str) -> list[str]:
    """The shell commands of a bash block: continuation lines joined, comments dropped, spaces collapsed."""
    joined = re.sub(r"\\\n\s*", " ", code)
    out = []
    for line in joined.splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line and not line.startswith("#"):
            out.append(" ".join(shlex.split(line)))
    return out


def test_every_block_is_marked():
    blocks = readme_blocks(README.read_text())
    assert blocks
    bad = [(line, info) for line, info, _ in blocks if info not in KNOWN]
    assert not bad, f"README.md code blocks with an unknown fence info (known: {sorted(KNOWN)}): {bad}"


def test_yaml_blocks_are_boards():
    for line, info, code in readme_blocks(README.read_text()):
        if info == "yaml":
            for doc in yaml.safe_load_all(code):
                Board.from_dict(doc, source=f"README.md:{line}")


def test_default_outputs_are_git_ignored():
    """Where the commands write without --out (``rgbt demo``, and the README's commands after it, into demo_out/;
    scripts/train_segmentation.py into runs/) are folders .gitignore covers: nothing lands untracked in a checkout."""
    ignored = {line.strip() for line in (ROOT / ".gitignore").read_text().splitlines()
               if line.strip() and not line.startswith("#")}
    demo = build_parser().parse_args(["demo"]).out
    train = runpy.run_path(str(ROOT / "scripts" / "train_segmentation.py"))["parse_args"](["--shards", "x"]).out
    for default in (demo, train):
        assert not default.is_absolute() and f"/{default.parts[0]}/" in ignored, (default, sorted(ignored))
    runs = "".join(code for _, info, code in readme_blocks(README.read_text()) if info == "bash")
    outs = re.findall(r"--out (\S+)", runs)
    assert outs and {Path(m).parts[0] for m in outs} == {"demo_out"}, outs  # the README's runnable commands


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["MPLBACKEND"] = "Agg"
    return env


def _run(argv: list[str], cwd: Path, what: str) -> str:
    p = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{what} exited {p.returncode}:\n{out[-6000:]}"
    return out


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("readme")
    for name in ("scripts", "configs"):
        (root / name).symlink_to(ROOT / name, target_is_directory=True)
    out = _run([sys.executable, "-m", "rgbt.cli", "demo", "--out", "demo_out", *DEMO_ARGS], root, "rgbt demo")
    return root, out


def test_demo_prints_where_everything_is_and_the_readme_commands(demo):
    root, out = demo
    for path in ("demo_out/train/masks", "demo_out/calibration.json", "demo_out/calibration.errors.json"):
        assert path in out and (root / path).exists(), path
    assert (root / "demo_out/calibration.json").stat().st_size < 100_000
    printed = [line.strip() for line in out.split("\nnext:\n", 1)[1].splitlines() if line.strip().startswith(
        ("rgbt ", "python "))]
    assert len(printed) == 6
    readme = [c for _, info, code in readme_blocks(README.read_text()) if info == "bash" for c in _commands(code)]
    for cmd in printed:
        assert " ".join(shlex.split(cmd)) in readme, f"the demo prints a command the README lacks: {cmd}"


def test_every_block_runs_after_the_demo(demo):
    root, _ = demo
    ran: list[tuple[int, float]] = []
    for k, (line, info, code) in enumerate(readme_blocks(README.read_text())):
        if info not in RUN:
            continue
        what = f"README.md:{line} ({info} block)"
        t0 = time.perf_counter()
        if info == "bash":
            out = _run(["bash", "-euo", "pipefail", "-c", code], root, what)
        else:
            script = root / f"readme_block_{k:02d}_line{line}.py"
            script.write_text(code)
            out = _run([sys.executable, script.name], root, what)
        ran.append((line, time.perf_counter() - t0))
        if "scripts/train_segmentation.py" in code:
            fell = re.findall(r"loss fell: first step ([\d.]+) -> last epoch ([\d.]+)", out)
            assert fell and all(float(b) < float(a) for a, b in fell), f"{what}: the loss did not fall\n{out[-3000:]}"
    print("README blocks run (line: seconds):", ", ".join(f"{n}: {t:.0f}" for n, t in ran))
    assert len(ran) >= 8
