"""scripts/plant_bugs.py cannot rot: every planted bug's patch still applies to the current code (its target occurs
exactly once) and every test it names exists. The script itself (slow: it runs the tests per bug) is not run here."""

from __future__ import annotations

import importlib.util
import re
import shutil
import sys

from helpers import REPO


def _script():
    spec = importlib.util.spec_from_file_location("plant_bugs", REPO / "scripts" / "plant_bugs.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["plant_bugs"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_every_patch_applies_once_and_every_named_test_exists(tmp_path):
    pb = _script()
    assert pb.patch_problems() == []
    names = [b.name for b in pb.BUGS]
    assert len(names) == len(set(names)) >= 7
    for bug in pb.BUGS:
        assert bug.patches and bug.tests, bug.name
        for t in bug.tests + bug.slow_tests:
            path, _, func = t.partition("::")
            if func:
                assert re.search(rf"^def {re.escape(func)}\(", (REPO / path).read_text(), re.M), t
        # Applied to a copy of the files it touches, each patch changes its file.
        root = tmp_path / bug.name
        for p in bug.patches:
            (root / p.file).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(REPO / p.file, root / p.file)
        pb.apply_bug(root, bug)
        for p in bug.patches:
            text = (root / p.file).read_text()
            assert p.new in text and text != (REPO / p.file).read_text(), (bug.name, p.file)


def test_a_target_that_no_longer_matches_is_reported(tmp_path):
    pb = _script()
    bug = pb.Bug("x", "", (pb.Patch("a.py", "twice", "once"),), ("tests/test_nothing.py",))
    (tmp_path / "a.py").write_text("twice twice\n")
    problems = pb.patch_problems(tmp_path, (bug,))
    assert any("occurs 2 times" in p for p in problems) and any("test_nothing.py" in p for p in problems)
