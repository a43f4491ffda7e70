import numpy as np
import pytest

from facedt_usd.errors import MeshError
from facedt_usd.mesh import FaceMesh, sorted_unique, triangulate, unique_rows
from tests.conftest import grid


def test_fan_triangulation_of_mixed_polygons():
    counts = np.array([3, 4, 5])
    idx = np.arange(12)
    tris, t2f = triangulate(counts, idx, 12)
    assert tris.tolist() == [[0, 1, 2], [3, 4, 5], [3, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    assert t2f.tolist() == [0, 1, 1, 2, 2, 2]


@pytest.mark.parametrize("counts, idx, n, msg", [
    ([3], [0, 1], 3, "sums to 3"),
    ([3], [0, 1, 5], 3, "refers to point 5"),
    ([3], [0, -1, 2], 3, "refers to point -1"),
    ([2, 2], [0, 1, 1, 2], 3, "no polygon with 3"),
    ([], [], 3, "no faces"),
])
def test_bad_topology_is_a_mesh_error(counts, idx, n, msg):
    with pytest.raises(MeshError, match=msg):
        triangulate(np.array(counts, dtype=int), np.array(idx, dtype=int), n, "/A/Mesh")


def test_error_names_the_prim():
    with pytest.raises(MeshError) as e:
        FaceMesh(np.zeros((3, 3)), [3], [0, 1, 2], name="/Chars/Girl/Face")
    assert str(e.value).startswith("/Chars/Girl/Face:")
    assert e.value.exit_code == 5


def test_non_finite_points_refused():
    p = np.eye(3)
    p[1, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        FaceMesh(p, [3], [0, 1, 2], name="m")


def test_components_and_boundary_loops():
    pts, quads = grid(5, 4)
    pts2 = pts + [5, 0, 0]
    allp = np.vstack([pts, pts2])
    q = np.vstack([quads, quads + len(pts)])
    m = FaceMesh(allp, np.full(len(q), 4), q.ravel(), "two")
    assert len(np.unique(m.components)) == 2
    loops = m.boundary_loops
    assert len(loops) == 2
    # boundary of a 5x4 grid has 2*(4+3) = 14 vertices
    assert [len(x) for x in loops] == [14, 14]
    # loop is closed and consecutive vertices are adjacent
    a = m.adjacency
    for loop in loops:
        for u, v in zip(loop, np.roll(loop, -1)):
            assert a[u, v] == 1


def test_hole_gives_an_inner_loop():
    pts, quads = grid(7, 7)
    keep = [k for k, q in enumerate(quads) if not set(q) & {24}]  # remove quads around centre
    m = FaceMesh(pts, np.full(len(keep), 4), quads[keep].ravel(), "holed")
    lens = sorted(len(x) for x in m.boundary_loops)
    assert lens == [8, 24]


def test_with_points_checks_shape_and_face_size():
    pts, quads = grid(3, 3, size=2.0)
    m = FaceMesh(pts, np.full(len(quads), 4), quads.ravel(), "g")
    assert m.face_size == pytest.approx(np.sqrt(32))
    with pytest.raises(MeshError, match="expected points"):
        m.with_points(pts[:4])
    n = m.vertex_normals()
    assert np.allclose(n, [0, 0, 1])


def test_seed_ids_follow_the_weld_of_an_unwelded_seam():
    from facedt_usd.job import FaceInput
    from facedt_usd.weld import weld_face

    pts, quads = grid(5, 3)  # columns 0..4; split along column 2
    n = len(pts)
    copy = {j * 5 + 2: n + j for j in range(3)}  # a second copy of column 2's vertices
    split = np.array([[copy.get(v, v) if q.min() % 5 >= 2 else v for v in q] for q in quads])
    pts2 = np.concatenate([pts, pts[[j * 5 + 2 for j in range(3)]]])
    face = FaceInput("/F", pts2, np.full(len(split), 4), split.ravel(),
                     seeds=np.array([0, n + 1, 7, -1, 14]))
    welded, weld = weld_face(face, seams=True)
    assert weld is not None and len(welded.points) == n
    np.testing.assert_array_equal(welded.points[welded.seeds[1]], pts[7])  # the copy -> 7
    assert welded.seeds[1] == welded.seeds[2] and welded.seeds[3] == -1
    np.testing.assert_array_equal(welded.points[welded.seeds[[0, 4]]], pts[[0, 14]])


@pytest.mark.parametrize("flags", [(False, False, False), (True, False, False),
                                   (False, True, False), (False, False, True),
                                   (True, True, True)])
def test_unique_rows_and_values_as_numpy(flags):
    rng = np.random.default_rng(7)
    for cols, lo, hi in ((2, 0, 40), (3, -30, 30), (4, -5, 900), (2, -2 ** 40, 2 ** 40)):
        rows = rng.integers(lo, hi, (300, cols))
        want = np.unique(rows, axis=0, return_index=flags[0], return_inverse=flags[1],
                         return_counts=flags[2])
        got = unique_rows(rows, *flags)
        want, got = (want, got) if isinstance(want, tuple) else ((want,), (got,))
        assert len(got) == len(want)
        for w, g in zip(want, got):
            assert g.shape == w.shape and np.array_equal(g, w)
        assert np.array_equal(sorted_unique(rows), np.unique(rows))
    assert unique_rows(np.zeros((0, 2), np.int64)).shape == (0, 2)
    assert sorted_unique(np.zeros(0, np.int64)).shape == (0,)


def test_turn_rows_is_einsum():
    from facedt_usd.geometry import turn_rows

    rng = np.random.default_rng(3)
    mats = rng.normal(size=(5, 3, 3))
    per_shape = rng.normal(size=(5, 40, 3)) * 1e3
    shared = rng.normal(size=(40, 3))
    # the same products added in the same order as einsum: equal, not only close
    assert np.array_equal(turn_rows(per_shape, mats), np.einsum("spi,sij->spj", per_shape, mats))
    assert np.array_equal(turn_rows(shared, mats), np.einsum("pi,sij->spj", shared, mats))
    assert turn_rows(np.zeros((0, 3)), mats).shape == (5, 0, 3)
