"""Shared test helpers: where the shared data lives, tiny meshes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    env = os.environ.get("FACEDT_SHARED_DATA")
    return Path(env) if env else (REPO.parent / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared():
    """Path of ../shared/data; skips the test when it is absent."""
    p = shared_data()
    if not (p / "ict-facekit" / "ict_facekit.npz").exists():
        pytest.skip(f"shared data not found at {p}")
    return p


def grid(nx: int = 8, ny: int = 6, size: float = 1.0):
    """A flat (nx*ny) grid in the XY plane facing +Z: points (n, 3), quads (f, 4)."""
    xs, ys = np.meshgrid(np.linspace(-size, size, nx), np.linspace(-size, size, ny))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(nx * ny)])
    quads = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            quads.append((a, a + 1, a + nx + 1, a + nx))
    return pts, np.asarray(quads)


def grid_triangles(n: int, m: int) -> np.ndarray:
    """(2 (n-1)(m-1), 3) triangles of an n-wide, m-tall row-major vertex grid."""
    idx = np.arange(n * m).reshape(m, n)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)


def subdivided_sphere(points, triangles, level: int):
    """Unit sphere from a polyhedron: every level splits each triangle in four at its edge
    midpoints, pushed onto the sphere. points (v, 3), triangles (t, 3) -> (points, triangles)."""
    v = [np.asarray(x, dtype=float) / np.linalg.norm(x) for x in np.asarray(points, float)]
    f = [tuple(int(i) for i in t) for t in triangles]
    for _ in range(level):
        cache, nf = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                q = v[a] + v[b]
                v.append(q / np.linalg.norm(q))
                cache[key] = len(v) - 1
            return cache[key]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    return np.array(v), np.array(f)


def validate_report(doc: dict) -> None:
    """Fail unless ``doc`` (a report.json document) validates against the shipped schema."""
    import jsonschema

    from facedt_usd.report import schema

    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.path))
    if errors:
        pytest.fail("report does not match report.schema.json:\n" + "\n".join(
            f"  {e.json_path}: {e.message[:300]}" for e in errors[:10]))


@pytest.fixture(autouse=True)
def _reports_match_the_schema(request):
    """Every report.json a test leaves under its tmp_path validates against the schema."""
    yield
    tmp = request.node.funcargs.get("tmp_path") if hasattr(request.node, "funcargs") else None
    if tmp is None:
        return
    for path in Path(tmp).rglob("report.json"):
        if path.is_file():
            validate_report(json.loads(path.read_text(encoding="utf-8")))
