"""The layered house (docs/ARCHITECTURE.md): layers, no import circles, small modules and functions.

Walks the AST of every module in rgbt/ (function-level imports included), so a circle hidden inside a
function or a module that reaches up a layer fails here, not in a user's traceback.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "rgbt"

# rank of each layer: a module may import its own rank or lower (docs/ARCHITECTURE.md)
LAYERS: dict[str, int] = {
    "rgbt": 0, "rgbt.errors": 0, "rgbt.utils": 0,
    "rgbt.io": 1,
    "rgbt.board": 2,
    "rgbt.calibration": 3, "rgbt.planes": 3, "rgbt.pixels": 3, "rgbt.depth": 3,
    "rgbt.synthetic": 4, "rgbt.synthetic_ground": 4, "rgbt.synthetic_scenes": 4, "rgbt.synthetic_raster": 4,
    "rgbt.detect": 5, "rgbt.patterns": 5,
    "rgbt.intrinsics": 6,
    "rgbt.pairing": 7,
    "rgbt.rig": 8,
    "rgbt.warp": 9,
    "rgbt.dataset": 10, "rgbt.transforms": 10, "rgbt.stats": 10, "rgbt.score": 10, "rgbt.sample_geometry": 10,
    "rgbt.export": 11, "rgbt.report": 11, "rgbt.pipeline": 11,
    "rgbt.sidecar": 11, "rgbt.report_plots": 11, "rgbt.report_html": 11, "rgbt.preview": 11,
    "rgbt.commands": 12, "rgbt.cli": 12,
}
# optional dependencies may be imported inside functions (through rgbt.utils.optional_import preferably)
OPTIONAL = {"pupil_apriltags", "matplotlib", "webdataset", "ray", "fsspec", "playwright"}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 120


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _layer(mod: str) -> int:
    best = None
    for prefix, rank in LAYERS.items():
        if (mod == prefix or mod.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[0])):
            best = (prefix, rank)
    if best is None:
        raise AssertionError(f"{mod} is in no layer: add it to docs/ARCHITECTURE.md and LAYERS")
    return best[1]


def _resolve(mod: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    is_pkg = MODULES[mod].name == "__init__.py"
    base = mod.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(mod: str) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) for every import statement of ``mod``."""
    tree = ast.parse(MODULES[mod].read_text())
    out: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_func) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                target = _resolve(mod, child)
                for a in child.names:
                    sub = f"{target}.{a.name}"
                    out.append((sub if sub in MODULES else target, child.lineno, in_func))
            visit(child, f)

    visit(tree, False)
    return out


def _rgbt_graph() -> dict[str, set[str]]:
    return {m: {t for t, _, _ in _imports(m) if t in MODULES and t != m} for m in MODULES}


def test_every_module_is_in_a_layer():
    for mod in MODULES:
        _layer(mod)


def test_modules_import_only_their_layer_or_lower():
    bad = []
    for mod in MODULES:
        for target, line, _ in _imports(mod):
            if target in MODULES and target != "rgbt" and _layer(target) > _layer(mod):
                bad.append(f"{MODULES[mod].relative_to(PKG.parent)}:{line}: {mod} (layer {_layer(mod)}) imports "
                           f"{target} (layer {_layer(target)})")
    assert not bad, "imports reaching up a layer:\n" + "\n".join(bad)


def test_function_level_imports_only_for_optional_dependencies():
    bad = [f"{MODULES[mod].relative_to(PKG.parent)}:{line}: import {target} inside a function"
           for mod in MODULES for target, line, in_func in _imports(mod)
           if in_func and target.split(".")[0] not in OPTIONAL]
    assert not bad, "function-level imports of required modules:\n" + "\n".join(bad)


def test_no_import_circles():
    graph = _rgbt_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in graph:
        if v not in index:
            strongconnect(v)
    assert not circles, f"import circles: {circles}"


def test_the_cycle_detector_sees_a_planted_circle(tmp_path, monkeypatch):
    """The AST walk finds a circle hidden in function-level imports (so the test above can fail)."""
    pkg = tmp_path / "rgbt"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from rgbt.sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from .. import a\n")
    mods = {_module_name_in(pkg, p): p for p in sorted(pkg.rglob("*.py"))}
    monkeypatch.setattr(__import__(__name__), "MODULES", mods)
    assert ("rgbt.sub.b", 2, True) in _imports("rgbt.a")
    assert ("rgbt.a", 1, False) in _imports("rgbt.sub.b")
    with pytest.raises(AssertionError, match="import circles"):
        test_no_import_circles()


def _module_name_in(pkg: Path, path: Path) -> str:
    parts = list(path.relative_to(pkg.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def test_modules_are_small():
    big = {str(p.relative_to(PKG.parent)): n for p in MODULES.values()
           if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"


def test_functions_are_short():
    long = []
    for p in MODULES.values():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{p.relative_to(PKG.parent)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_every_named_error_derives_from_rgbt_error():
    import rgbt.errors as errors

    named = [getattr(errors, n) for n in errors.__all__]
    assert all(issubclass(c, errors.RgbtError) for c in named)
    # defined anywhere in the package: an exception class must be one of the family
    bad = []
    for mod, p in MODULES.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ClassDef) and node.name.endswith("Error") and mod != "rgbt.errors":
                bad.append(f"{mod}.{node.name}")
    assert not bad, f"error classes outside rgbt.errors (define them there, re-export where needed): {bad}"
