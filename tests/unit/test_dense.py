"""Dense targets: the skin solved on a decimated copy and carried back (transfer/dense.py)."""

import numpy as np
import pytest

from facedt_usd.config import CorrespondenceConfig, TransferConfig
from facedt_usd.errors import UsageError
from facedt_usd.mesh import FaceMesh
from facedt_usd.transfer import transfer_shapes
from facedt_usd.transfer.dense import coarse_target
from tests.unit.test_pieces import face, kabsch, markers, rot_y, source_shapes

DENSE = dict(dense_from=8.0, dense_to=2.0, dense_min_vertices=0, sparse_tolerance=1e-7)


def _pair():
    src, ss = face((12,), 2, name="src")  # 144 skin vertices
    tgt, ts = face((49,), 2, name="tgt")  # 2401: 16.7x the source's skin
    return src, ss, tgt, ts


def test_a_dense_target_is_solved_on_a_copy_and_carried_back():
    src, ss, tgt, ts = _pair()
    offs = source_shapes(src, ss)
    sm, tm = markers(src, ss[1]), markers(tgt, ts[1])
    dense = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                            TransferConfig(**DENSE))
    full = transfer_shapes(src, tgt, sm, tm, offs, CorrespondenceConfig(),
                           TransferConfig(**dict(DENSE, dense_from=0.0)))
    skin = dense.pieces[0]
    assert skin["piece"] == "skin" and skin["target_vertices"] == ts[1]
    info = skin["coarse_solve"]
    assert info["fine_vertices"] == ts[1] and info["coarse_vertices"] < ts[1] // 2
    assert dense.stats["coarse_solve"] == info and "coarse_solve" not in full.stats
    assert dense.target_offsets.shape == full.target_offsets.shape == (3, tgt.n_points, 3)
    # the pieces keep their own vertices and names in the target's numbering
    names = {p["piece"]: p for p in dense.pieces}
    assert names[f"component@{ts[1]}"]["rule"] == "rigid"
    eye = np.arange(ts[1], ts[2])
    r, t, res = kabsch(tgt.points[eye], tgt.points[eye] + dense.target_offsets[0, eye])
    np.testing.assert_allclose(r, rot_y(20), atol=1e-9)
    # the skin bump (both grids lie on one surface: the truth is the source's bump function
    # at the target's vertices): about as near it as the full-resolution solve (0.36 / 0.27 of
    # the truth's norm: most of either is the 12 x 12 source's own coarse bump; on ICT onto
    # a 16x-subdivided ICT identity both solves are 0.10 median relative error, docs/transfer.md)
    p = tgt.points[:ts[1]]
    truth = np.zeros((ts[1], 3))
    truth[:, 2] = 0.1 * np.clip(1 - ((p[:, 0] + 0.2) ** 2 + p[:, 1] ** 2) / 0.25, 0, None) ** 2
    err_d = np.linalg.norm(dense.target_offsets[1, :ts[1]] - truth)
    err_f = np.linalg.norm(full.target_offsets[1, :ts[1]] - truth)
    assert err_d < 0.45 * np.linalg.norm(truth) and err_d < 1.5 * err_f, (err_d, err_f)
    # a shape that leaves the skin still leaves every fine skin vertex exactly still
    assert np.abs(dense.target_offsets[0, :ts[1]]).max() == 0.0
    # every fine skin vertex has a closest source vertex, the pieces none
    assert (dense.closest_source_vertex[:ts[1]] >= 0).all()
    assert (dense.closest_source_vertex[ts[1]:] == -1).all()


def test_a_target_of_the_source_density_is_solved_as_it_is():
    src, ss, _, _ = _pair()
    tgt, ts = face((20,), 2, name="tgt")  # 400 skin vertices: 2.8x
    assert coarse_target(tgt, markers(tgt, ts[1]), ss[1], TransferConfig(**DENSE)) is None
    big, bs = face((49,), 2, name="big")
    assert coarse_target(big, markers(big, bs[1]), ss[1],
                         TransferConfig(**dict(DENSE, dense_min_vertices=5000))) is None
    assert coarse_target(big, markers(big, bs[1]), ss[1],
                         TransferConfig(**dict(DENSE, dense_from=0.0))) is None


def test_the_copy_carries_an_affine_motion_exactly_and_is_the_same_every_run():
    _, ss, tgt, ts = _pair()
    one = coarse_target(tgt, markers(tgt, ts[1]), ss[1], TransferConfig(**DENSE))
    two = coarse_target(tgt, markers(tgt, ts[1]), ss[1], TransferConfig(**DENSE))
    np.testing.assert_array_equal(one.mesh.points, two.mesh.points)
    np.testing.assert_array_equal(one.mesh.triangles, two.mesh.triangles)
    assert (one.carry != two.carry).nnz == 0
    # the copy's relaxed vertices lie on the fine skin (the grid's height field, to its facets)
    cpts = one.mesh.points[:one.skin_vertices]
    h = 0.3 * np.exp(-1.5 * (cpts[:, 0] ** 2 + cpts[:, 1] ** 2))
    assert np.abs(cpts[:, 2] - h).max() < 2e-3
    a = np.array([[0.1, 0.02, -0.03], [0.0, 0.05, 0.01], [0.02, 0.0, 0.04]])
    coarse = (one.mesh.points @ a + [0.01, -0.02, 0.03])[None]
    fine = one.fine_offsets(coarse)[0]
    skin = one.skin_rows
    # the fine skin lies within the carry distance of the copy: the affine field at its
    # closest point is the field at the vertex to that distance times the map's size
    want = tgt.points[skin] @ a + [0.01, -0.02, 0.03]
    assert np.abs(fine[skin] - want).max() <= 1.01 * np.abs(a).sum(0).max() * one.carry_distance
    np.testing.assert_array_equal(fine[one.piece_fine], coarse[0][one.piece_coarse])
    # the landmark ids follow the vertex each fine vertex was collapsed into
    ids = one.ids(np.array([-1, 0, ts[1] - 1, ts[1]]))
    assert ids[0] == -1 and ids[3] == one.piece_coarse[0]
    assert 0 <= ids[1] < one.skin_vertices and 0 <= ids[2] < one.skin_vertices


def _sheet(n, z, y0):
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(0, 0.5, n // 2))
    p = np.c_[x.ravel(), y0 + (y.ravel() if y0 >= 0 else -y.ravel()), np.full(x.size, z)]
    w = n
    t = []
    for i in range(n // 2 - 1):
        for j in range(n - 1):
            a = i * w + j
            t += [[a, a + 1, a + w + 1], [a, a + w + 1, a + w]] if y0 >= 0 else \
                [[a, a + w + 1, a + 1], [a, a + w, a + w + 1]]
    return p, np.array(t)


def test_lips_that_touch_keep_their_own_motion():
    # two sheets meeting along y = 0 (1e-4 apart there), each its own surface: a vertex of the
    # lower lip takes the lower lip's motion even where the upper lip's copy lies as near
    up, tu = _sheet(60, 0.0, 1e-4)
    lo, tl = _sheet(60, 0.0, -1e-4)
    mesh = FaceMesh.from_triangles(np.vstack([up, lo]), np.vstack([tu, tl + len(up)]), "lips")
    mk = np.array([0, 30, 59, len(up), len(up) + 30, len(up) + 59])
    ct = coarse_target(mesh, mk, 100, TransferConfig(**DENSE))
    assert ct is not None and ct.skin_vertices < mesh.n_points // 2
    coarse = np.zeros((1, ct.mesh.n_points, 3))
    upper_copy = ct.mesh.points[:ct.skin_vertices, 1] > 0
    coarse[0, :ct.skin_vertices][upper_copy] = [0.0, -0.2, 0.0]  # the upper lip comes down
    fine = ct.fine_offsets(coarse)[0]
    is_up = np.arange(mesh.n_points) < len(up)
    np.testing.assert_allclose(fine[is_up], np.tile([0.0, -0.2, 0.0], (is_up.sum(), 1)))
    assert np.abs(fine[~is_up]).max() == 0.0


def test_dense_settings_are_checked():
    with pytest.raises(UsageError, match="dense_to"):
        TransferConfig(dense_to=0.0)
    with pytest.raises(UsageError, match="dense_from"):
        TransferConfig(dense_from=-1.0)


def test_a_relaxation_move_that_would_turn_a_triangle_over_is_undone():
    from facedt_usd.transfer.dense import _keep_shape

    old = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    fine = old + [[0.05, 0.02, 0], [0, 0, 0], [0, 0, 0], [-0.05, 0, 0]]
    np.testing.assert_array_equal(_keep_shape(old, fine, tris), fine)
    flip = fine.copy()
    flip[3] = [0.2, 0.2, 0.0]  # past the shared edge: the second triangle turns over
    kept = _keep_shape(old, flip, tris)
    np.testing.assert_array_equal(kept[[1, 2, 3]], old[[1, 2, 3]])
    np.testing.assert_array_equal(kept[0], flip[0])  # the other triangle's own move stays


def test_a_skin_that_cannot_be_decimated_is_solved_at_its_own_resolution(monkeypatch, caplog):
    import facedt_usd.transfer.dense as dense

    def broken(*a, **k):
        raise RuntimeError("no collapse possible")

    monkeypatch.setattr(dense, "_decimate", broken)
    _, ss, tgt, ts = _pair()
    with caplog.at_level("WARNING"):
        assert coarse_target(tgt, markers(tgt, ts[1]), ss[1], TransferConfig(**DENSE)) is None
    assert "solved at its own resolution" in caplog.text
