"""The public surface, held by an inventory (as kornia's tests/test_api_surface.py): a refactor that drops a
public name fails here instead of in a user's import.

tests/api_surface.json lists ``rgbt._EXPORTS`` and every public module's ``__all__``. Adding names is free
(add them to the JSON too); removing one is a breaking change and needs a deliberate edit of the JSON.
"""

from __future__ import annotations

import importlib
import json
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
