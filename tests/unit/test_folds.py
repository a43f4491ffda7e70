"""The fold self-check: a target shape turning its skin over where the source does not warns."""

from __future__ import annotations

import numpy as np

from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer.folds import fold_checks, folded


def _grid(n=12):
    y, x = np.mgrid[0:n, 0:n].astype(float)
    pts = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    quads = [[i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j]
             for i in range(n - 1) for j in range(n - 1)]
    return FaceMesh(pts, np.full(len(quads), 4), np.asarray(quads).ravel())


def _lift(mesh, rows):
    """Offsets (1, n, 3): a smooth bump, and the vertices of grid rows ``rows`` pushed past the
    next row along y (a fold) when given."""
    p = mesh.points
    off = np.zeros((1, len(p), 3))
    off[0, :, 2] = np.exp(-((p[:, 0] - 5.5) ** 2 + (p[:, 1] - 5.5) ** 2) / 8.0)
    for r in rows:
        off[0, p[:, 1] == r, 1] += 2.5
    return off


def test_a_shape_that_turns_its_triangles_over_is_counted():
    m = _grid()
    flips, share = folded(m.points, m.triangles, _lift(m, [5]))
    assert 0 < share[0] < 1 and flips[0] >= 2 * 11 - 2
    flips, _ = folded(m.points, m.triangles, _lift(m, []))
    assert flips[0] == 0


def test_the_target_warns_only_where_it_folds_beyond_the_source():
    m = _grid()
    smooth, fold = _lift(m, []), _lift(m, [4, 5])
    (ok,) = fold_checks(m, m, smooth, smooth)
    assert ok["warning"] is None and ok["target"] == 0
    (bad,) = fold_checks(m, m, smooth, fold)
    assert bad["warning"] and "folds" in bad["warning"] and bad["target"] > 10
    # the source folds as much: a rig's own pressed lips are not the transfer's doing
    (same,) = fold_checks(m, m, fold, fold)
    assert same["warning"] is None and same["source"] == same["target"]
