"""scripts/mutation_check.py (not run in CI: one pytest run per mutant) lists its modules and their tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mutation_check_lists_modules_and_existing_tests():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "mutation_check.py"), "--list"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    rows = [line.split() for line in out.splitlines() if line.strip()]
    assert len(rows) >= 10
    for row in rows:
        module, n, tests = row[0], int(row[1]), row[row.index("tests:") + 1:]
        assert (ROOT / module).is_file(), module
        assert n > 0, module  # the mutator found mutation sites
        assert tests and all((ROOT / t.split("::")[0]).is_file() for t in tests), (module, tests)
    assert {"rgbt/pixels.py", "rgbt/rig/paper.py", "rgbt/rig/extrinsics.py", "rgbt/export/writer.py",
            "rgbt/export/shard.py", "rgbt/warp.py", "rgbt/intrinsics/fit.py", "rgbt/detect/refine.py"} <= \
        {r[0] for r in rows}


def test_equivalent_mutants_name_existing_mutants():
    # the list of mutants shown equivalent must not rot: each key still names a mutant the script generates
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import mutation_check as mc
    finally:
        sys.path.pop(0)
    modules = {k.split("::")[0] for k in mc.EQUIVALENT}
    keys = {m.key for mod in modules for m in mc.mutants_of(mod)[0]}
    assert set(mc.EQUIVALENT) <= keys, sorted(set(mc.EQUIVALENT) - keys)
    assert all(reason for reason in mc.EQUIVALENT.values())
