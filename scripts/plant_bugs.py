#!/usr/bin/env python
"""Plant small bugs in a copy of the repository and check that the tests catch each one (issue 13).

For every bug in ``BUGS``: the repository (without ``.git``) is copied to a temporary folder, the bug's
patches are applied there (each a plain string replacement that must match exactly once), and the bug's
fast tests run with ``PYTHONPATH`` at the copy. A bug is *caught* when at least one of its tests fails.
First a control run: the same tests on an unpatched copy must all pass, or "caught" would mean nothing.

    python scripts/plant_bugs.py                 # every bug, a table at the end; exit 1 if one is not caught
    python scripts/plant_bugs.py --only rig-rotation-0.025deg --no-control
    python scripts/plant_bugs.py --list

Slow (a few minutes on 2 cores), so not part of the test suite; ``tests/test_plant_bugs.py`` checks that
every patch still applies to the current code, so the list cannot rot.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Patch:
    """Replace ``old`` by ``new`` in ``file`` (relative to the repository root); ``old`` occurs exactly once."""

    file: str
    old: str
    new: str


@dataclass(frozen=True)
class Bug:
    name: str
    what: str
    patches: tuple[Patch, ...]
    tests: tuple[str, ...]
    slow_tests: tuple[str, ...] = ()  # run too with --slow (end to end on rendered flights: minutes each)


_E2E = "tests/test_cmd_calibrate.py::test_end_to_end_synthetic_rig"
_EXTR_FINAL = 'Rf, tf = avail[chosen]["R"], avail[chosen]["t_m"]'

BUGS: tuple[Bug, ...] = (
    Bug("extrinsics-rotation-0.015deg", "solve_extrinsics returns R turned by 0.015 deg about y",
        (Patch("rgbt/rig/extrinsics.py", _EXTR_FINAL,
               'Rf, tf = cv2.Rodrigues(np.radians([0.0, 0.015, 0.0]))[0] @ avail[chosen]["R"], avail[chosen]["t_m"]'),),
        ("tests/test_rig_extrinsics.py::test_extrinsics_exact_projections",
         "tests/test_rig_calibrate.py::test_calibrate_rig_second_rig"), (_E2E,)),
    Bug("rig-rotation-0.025deg", "calibrate_rig turns the solved R by 0.025 deg about y before using it",
        (Patch("rgbt/rig/calibrate.py", "    inl = set(ext.inliers)\n",
               '    ext.R = __import__("cv2").Rodrigues(np.radians([0.0, 0.025, 0.0]))[0] @ ext.R\n'
               "    inl = set(ext.inliers)\n"),),
        ("tests/test_rig_calibrate.py",), (_E2E,)),
    Bug("rig-translation-0.8mm", "solve_extrinsics returns t moved by 0.8 mm along x",
        (Patch("rgbt/rig/extrinsics.py", _EXTR_FINAL,
               'Rf, tf = avail[chosen]["R"], avail[chosen]["t_m"] + np.array([0.0008, 0.0, 0.0])'),),
        ("tests/test_rig_extrinsics.py::test_extrinsics_exact_projections",
         "tests/test_rig_calibrate.py::test_calibrate_rig_second_rig"), (_E2E,)),
    Bug("board-render-+0.5px", "AprilTag boards rendered half a pixel to the right of where the points say",
        (Patch("rgbt/board/render.py", "        x0 = margin_m + c * board.pitch_m\n        y0 = margin_m + r",
               "        x0 = margin_m + c * board.pitch_m + 0.5 / px_per_m\n        y0 = margin_m + r"),),
        ("tests/test_board_render.py::test_render_places_tags_where_points_say",)),
    Bug("report-overlay-no-half-pixel", "the report's overlay map to a reduced RGB decode drops the +0.5/-0.5 terms",
        (Patch("rgbt/report.py", "mx = ((src[:, 0] + 0.5) * sx - 0.5)", "mx = (src[:, 0] * sx)"),
         Patch("rgbt/report.py", "my = ((src[:, 1] + 0.5) * sy - 0.5)", "my = (src[:, 1] * sy)")),
        ("tests/test_report.py::test_warp_accepts_reduced_decode",)),
    Bug("warp-grid-no-half-pixel", "the warp's pixel map -> grid_sample grid for a reduced input drops the "
        "half-pixel terms", (Patch("rgbt/pixels.py", "    uv_in = (pts + 0.5) * s - 0.5\n", "    uv_in = pts * s\n"),),
        ("tests/test_warp.py::test_reduced_scale_rgb_matches_full",)),
    Bug("shard-sha256-zeros", "the shard writer records 64 zeros as each shard's sha256",
        (Patch("rgbt/export/writer.py", "return self._hash.size, self._hash.sha.hexdigest()",
               'return self._hash.size, "0" * 64'),),
        ("tests/test_export_verify.py::test_manifest_records_each_shards_real_size_and_sha256",)),
    Bug("resume-trusts-existence", "--resume keeps any shard whose tar exists (no size or sha256 check)",
        (Patch("rgbt/export/folder.py", 'return tar.stat().st_size == rec.get("bytes")', "return tar.exists()"),
         Patch("rgbt/export/run.py",
               'why = _mismatch(out / name, records[k]["bytes"], records[k].get("sha256"), "its record")',
               'why = None if (out / name).exists() else "missing"')),
        ("tests/test_export_verify.py::test_same_size_corruption_is_caught_on_read_by_verify_and_redone_on_resume",
         "tests/test_export_verify.py::test_shard_of_another_size_is_not_finished_and_redone")),
)


def patch_problems(root: Path = REPO, bugs: tuple[Bug, ...] = BUGS) -> list[str]:
    """Every patch whose target string does not occur exactly once in its file under ``root`` (empty = all apply)."""
    out = []
    for bug in bugs:
        for p in bug.patches:
            path = root / p.file
            if not path.is_file():
                out.append(f"{bug.name}: {p.file} does not exist")
                continue
            n = path.read_text().count(p.old)
            if n != 1:
                out.append(f"{bug.name}: {p.file}: the target occurs {n} times, expected once: {p.old!r}")
        for t in bug.tests + bug.slow_tests:
            if not (root / t.split("::")[0]).is_file():
                out.append(f"{bug.name}: test file {t.split('::')[0]} does not exist")
    return out


def apply_bug(root: Path, bug: Bug) -> None:
    """Apply the bug's patches to the copy at ``root`` (each target must occur exactly once)."""
    for p in bug.patches:
        path = root / p.file
        text = path.read_text()
        if text.count(p.old) != 1:
            raise SystemExit(f"{bug.name}: {p.file}: target occurs {text.count(p.old)} times, expected once")
        path.write_text(text.replace(p.old, p.new))


def copy_repo(dst: Path) -> Path:
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache",
                                    "build", "dist")
    shutil.copytree(REPO, dst, ignore=ignore)
    return dst


def run_tests(root: Path, tests: tuple[str, ...], timeout: float) -> tuple[int, int, str]:
    """Run ``tests`` in the copy at ``root``: (failed, passed, last lines of the output)."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", *tests]
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
    text = proc.stdout + proc.stderr
    failed = sum(int(m) for m in re.findall(r"(\d+) (?:failed|errors?)\b", text.splitlines()[-1] if text else ""))
    passed = sum(int(m) for m in re.findall(r"(\d+) passed", text.splitlines()[-1] if text else ""))
    if proc.returncode not in (0, 1) and failed == 0:
        failed = -1  # pytest itself broke (collection error, crash): not "caught" by a test
    return failed, passed, "\n".join(text.splitlines()[-15:])


def check_copy_imports(root: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(root)}
    got = subprocess.run([sys.executable, "-c", "import rgbt; print(rgbt.__file__)"], cwd=root, env=env,
                         capture_output=True, text=True, check=True).stdout.strip()
    if not Path(got).resolve().is_relative_to(root.resolve()):
        raise SystemExit(f"the copy imports rgbt from {got}, not from {root}")


def _tests_of(bug: Bug, slow: bool) -> tuple[str, ...]:
    return bug.tests + (bug.slow_tests if slow else ())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", default=[], help="run only the bug of this name (repeatable)")
    ap.add_argument("--no-control", action="store_true", help="skip the control run on an unpatched copy")
    ap.add_argument("--list", action="store_true", help="list the bugs and their tests, then exit")
    ap.add_argument("--slow", action="store_true", help="also run each bug's end-to-end tests (minutes per bug)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run (default 900)")
    ap.add_argument("--verbose", action="store_true", help="print each run's pytest output")
    args = ap.parse_args(argv)
    bugs = [b for b in BUGS if not args.only or b.name in args.only]
    if args.only and len(bugs) != len(set(args.only)):
        raise SystemExit(f"unknown bug name(s); known: {', '.join(b.name for b in BUGS)}")
    if args.list:
        for b in bugs:
            print(f"{b.name}: {b.what}\n  tests: {' '.join(b.tests)}"
                  + (f"\n  with --slow: {' '.join(b.slow_tests)}" if b.slow_tests else ""))
        return 0
    problems = patch_problems()
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="rgbt-plant-") as tmp:
        if not args.no_control:
            root = copy_repo(Path(tmp) / "control")
            check_copy_imports(root)
            tests = tuple(dict.fromkeys(t for b in bugs for t in _tests_of(b, args.slow)))
            t0 = time.time()
            failed, passed, tail = run_tests(root, tests, args.timeout)
            print(f"control (no bug): {passed} passed, {failed} failed in {time.time() - t0:.0f} s", flush=True)
            if failed:
                print(tail, file=sys.stderr)
                print("the control run fails: fix the tests first", file=sys.stderr)
                return 2
        for i, bug in enumerate(bugs):
            root = copy_repo(Path(tmp) / f"bug{i}")
            apply_bug(root, bug)
            t0 = time.time()
            failed, passed, tail = run_tests(root, _tests_of(bug, args.slow), args.timeout)
            dt = time.time() - t0
            rows.append((bug, failed, passed, dt))
            print(f"{bug.name}: {failed} failed, {passed} passed ({dt:.0f} s)", flush=True)
            if args.verbose or failed <= 0:
                print(tail, flush=True)
            shutil.rmtree(root, ignore_errors=True)
    w = max(len(b.name) for b, *_ in rows)
    print(f"\n{'bug':<{w}}  {'tests run':>9}  {'failed':>6}  caught  time")
    for bug, failed, passed, dt in rows:
        n = failed + passed if failed >= 0 else passed
        print(f"{bug.name:<{w}}  {n:>9}  {failed:>6}  {'yes' if failed > 0 else 'NO':<6}  {dt:4.0f} s")
    missed = [b.name for b, failed, *_ in rows if failed <= 0]
    if missed:
        print(f"\nnot caught: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
