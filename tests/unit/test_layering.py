"""The layering of DESIGN.md: pxr only in facedt_usd/usd/, OpenImageIO only in
facedt_usd/review/, pyblish (an optional extra) only in facedt_usd/publish/, threadpoolctl
only in the upper layer (api.py: one BLAS thread per run), fast-simplification only in
transfer/dense.py, the core (everything else) on
numpy/scipy/OpenCV and the standard library."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "facedt_usd"
CORE_ALLOWED = {"numpy", "scipy", "cv2", "facedt_usd", "cholespy"}
UPPER = {"api.py", "cli.py", "__main__.py", "batch.py", "farm.py"}  # may import every layer
FARM = {"outline", "opencue"}  # OpenCue's libraries (the [farm] extra): only in farm.py
RUN = {"threadpoolctl"}  # the run's one BLAS thread (api._run): the upper layer only
# the quadric decimation of a dense target's skin (arrays in, arrays out): its one module
DECIMATE = {"fast_simplification": "transfer/dense.py"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


def test_third_party_imports_respect_the_layers():
    import sys
    stdlib = set(sys.stdlib_module_names)
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        layer = rel.parts[0] if len(rel.parts) > 1 else ""
        for mod, line in _imports(path):
            if mod in stdlib or mod == "__future__":
                continue
            if mod == "pxr" and layer == "usd":
                continue
            if mod == "OpenImageIO" and layer == "review":
                continue
            if mod == "pyblish" and layer == "publish":
                continue
            if mod in FARM and str(rel) == "farm.py":
                continue
            if mod in RUN and str(rel) in UPPER:
                continue
            if DECIMATE.get(mod) == rel.as_posix():
                continue
            if mod in CORE_ALLOWED:
                continue
            bad.append(f"{rel}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_core_does_not_import_the_outer_layers():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        if rel.parts[0] in ("usd", "review") or str(rel) in UPPER:
            continue
        src = path.read_text()
        for outer in ("facedt_usd.usd", "facedt_usd.review", "facedt_usd.api", "facedt_usd.cli"):
            if f"import {outer}" in src or f"from {outer}" in src:
                bad.append(f"{rel} imports {outer}")
    assert not bad, "\n".join(bad)
