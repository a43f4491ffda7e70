"""Training lives outside the runtime package and uses only public names of facedt_usd."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _import_froms(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno


def test_runtime_never_imports_training():
    bad = [f"{p.relative_to(ROOT)}:{line}"
           for p in sorted((ROOT / "facedt_usd").rglob("*.py"))
           for mod, _, line in _import_froms(p) if mod.split(".")[0] == "facedt_train"]
    assert not bad, bad


def test_no_module_imports_another_modules_private_names():
    bad = []
    for p in sorted((ROOT / "facedt_train").rglob("*.py")) + sorted(
            (ROOT / "facedt_usd" / "landmarks").rglob("*.py")):
        for mod, names, line in _import_froms(p):
            if mod.split(".")[0] in ("facedt_usd", "facedt_train"):
                bad += [f"{p.relative_to(ROOT)}:{line} {mod}.{n}" for n in names
                        if n.startswith("_")]
    assert not bad, bad


def test_wheel_packages_leave_training_out():
    text = (ROOT / "pyproject.toml").read_text()
    assert "facedt_train" not in text
    assert not (ROOT / "facedt_usd" / "landmarks" / "train.py").exists()
