"""The public surface, held by an inventory (as kornia's tests/test_api_surface.py): a refactor that drops a
public name fails here instead of in a user's import.

tests/api_surface.json lists ``rgbt._EXPORTS`` and every public module's ``__all__``. Adding names is free
(add them to the JSON too); removing one is a breaking change and needs a deliberate edit of the JSON.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import rgbt

SURFACE = json.loads((Path(__file__).with_name("api_surface.json")).read_text())


def test_top_level_lazy_exports_resolve():
    missing = sorted(set(SURFACE["rgbt"]) - set(rgbt._EXPORTS))
    assert not missing, f"names gone from rgbt._EXPORTS: {missing}"
    for name in SURFACE["rgbt"]:
        obj = getattr(rgbt, name)  # the lazy module __getattr__ path users take (rgbt.RGBTDataset)
        assert obj is getattr(importlib.import_module(f"rgbt.{rgbt._EXPORTS[name]}"), name)
    assert set(SURFACE["rgbt"]) <= set(dir(rgbt))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        rgbt.not_a_name  # noqa: B018


@pytest.mark.parametrize("module", sorted(SURFACE["modules"]))
def test_module_keeps_its_public_names(module):
    mod = importlib.import_module(module)
    names = SURFACE["modules"][module]
    gone_from_all = sorted(set(names) - set(getattr(mod, "__all__", ())))
    assert not gone_from_all, f"{module}.__all__ lost {gone_from_all}"
    unresolved = sorted(n for n in names if not hasattr(mod, n))
    assert not unresolved, f"{module} lost {unresolved}"


def test_inventory_lists_every_public_module():
    """Every top-level module and subpackage (``rgbt.X``) with an ``__all__`` is in the inventory, so new public
    names get recorded too (the files inside a subpackage are reached through its ``__init__``)."""
    import pkgutil

    unlisted = []
    for m in pkgutil.walk_packages(rgbt.__path__, "rgbt."):
        if m.name.count(".") != 1 or m.name.rsplit(".", 1)[-1].startswith("_") or m.name == "rgbt.commands":
            continue
        mod = importlib.import_module(m.name)
        if hasattr(mod, "__all__") and m.name not in SURFACE["modules"]:
            unlisted.append(m.name)
        elif hasattr(mod, "__all__"):
            new = sorted(set(mod.__all__) - set(SURFACE["modules"][m.name]))
            if new:
                unlisted.append(f"{m.name}: {new}")
    assert not unlisted, f"public modules/names missing from tests/api_surface.json: {unlisted}"


_FRESH = r"""
import importlib, json, sys
import rgbt
lazy = [n for n in rgbt._EXPORTS if n not in vars(rgbt)]  # not bound yet: rgbt.X goes through __getattr__
heavy = sorted(m for m in ("rgbt.dataset", "rgbt.export", "rgbt.detect", "torch") if m in sys.modules)
bad = [n for n, mod in rgbt._EXPORTS.items()
       if getattr(rgbt, n) is not getattr(importlib.import_module(f"rgbt.{mod}"), n)]
print(json.dumps({"names": len(rgbt._EXPORTS), "lazy": len(lazy), "heavy_at_import": heavy, "bad": bad}))
"""


def test_every_lazy_export_resolves_in_a_fresh_interpreter():
    """``import rgbt; rgbt.X`` for every name of ``rgbt._EXPORTS`` (not only those in api_surface.json), in a
    process where nothing else imported the submodules first: each is the object its module defines, reached
    through the module ``__getattr__``, and ``import rgbt`` alone loads neither torch nor the dataset."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(rgbt.__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", _FRESH], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout)
    assert res["bad"] == [] and res["names"] == len(rgbt._EXPORTS) >= 40
    assert res["lazy"] == res["names"], "a name is bound at import time, so the lazy path is not what users take"
    assert res["heavy_at_import"] == []
