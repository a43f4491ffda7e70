"""The package's layering, checked on its source: no import circle, no function over 120 lines,
no module-level on/off switches, pxr only in usd/, OpenImageIO only in review/, no private names
imported across modules, and nothing of the training package in the runtime one."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "facedt_usd"
MAX_LINES = 120


def _modules() -> dict[str, tuple[Path, ast.Module]]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        out[name] = (p, ast.parse(p.read_text(), str(p)))
    return out


MODULES = _modules()


def _imports(name: str, path: Path, tree: ast.Module):
    """(imported module, imported names, node) for every import in the module."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = name.split(".")
                if path.name != "__init__.py":
                    parts = parts[:-1]
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            yield base, [a.name for a in node.names], node


def _graph() -> dict[str, set[str]]:
    g = {}
    for name, (path, tree) in MODULES.items():
        deps = set()
        for mod, names, node in _imports(name, path, tree):
            if getattr(node, "_type_checking", False):
                continue
            for cand in [mod] + [f"{mod}.{n}" for n in names]:
                if cand in MODULES and cand != name:
                    deps.add(cand)
        g[name] = deps
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return comps


def test_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_no_import_circle():
    g = {}
    for name, deps in _graph().items():
        # a package's __init__ re-exporting its submodules is not a circle through the package
        g[name] = {d for d in deps if not name.startswith(d + ".")}
    assert _cycles(g) == []


def test_no_function_over_the_limit():
    long = []
    for name, (_, tree) in MODULES.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_LINES:
                    long.append(f"{name}.{node.name}: {n} lines")
    assert long == []


def test_no_module_level_switches():
    """An on/off knob is a config key; an experiment that lost is removed."""
    found = []
    for name, (_, tree) in MODULES.items():
        for node in tree.body:
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant) \
                    and isinstance(node.value.value, bool) \
                    and any(isinstance(t, ast.Name) and t.id.isupper() and not t.id.startswith("_")
                            for t in node.targets):
                found.append(f"{name}: {ast.unparse(node)}")
    assert found == []


@pytest.mark.parametrize("lib, home", [("pxr", "facedt_usd.usd"),
                                       ("OpenImageIO", "facedt_usd.review")])
def test_layering(lib, home):
    bad = [name for name, (path, tree) in MODULES.items()
           for mod, _, _ in _imports(name, path, tree)
           if (mod == lib or mod.startswith(lib + "."))
           and not (name == home or name.startswith(home + "."))]
    assert bad == []


def test_no_private_names_across_modules_and_no_training_code():
    bad = []
    for name, (path, tree) in MODULES.items():
        for mod, names, _ in _imports(name, path, tree):
            if mod.split(".")[0] == "facedt_train":
                bad.append(f"{name} imports {mod}")
            if mod.startswith("facedt_usd") and mod != name:
                bad += [f"{name} imports {mod}.{n}" for n in names
                        if n.startswith("_") and n != "__version__"]
    assert bad == []
