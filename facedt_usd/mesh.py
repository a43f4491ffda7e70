"""FaceMesh: polygon mesh, its fan triangulation and derived topology.

Pure numpy/scipy. Every array is validated on construction so later stages can index without
checks. Derived quantities (components, boundary loops, normals) are computed on first use and
cached.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from facedt_usd.errors import MeshError
from facedt_usd.geometry import row_norms, take_rows, triangle_normals, vertex_normals  # noqa: F401

# triangle_normals and vertex_normals live in facedt_usd.geometry (re-exported here for the
# callers that build meshes)
__all__ = ["FaceMesh", "triangulate", "triangle_normals", "vertex_normals", "loops_of_edges",
           "unique_rows", "sorted_unique", "take_rows",
           "put_rows", "row_norms"]


def triangulate(counts: np.ndarray, indices: np.ndarray, n_points: int, name: str = "mesh"):
    """Fan-triangulate USD-style polygons.

    Parameters
    ----------
    counts : (f,) int
        ``faceVertexCounts``.
    indices : (sum(counts),) int
        ``faceVertexIndices``.
    n_points : int
        Number of points, for the range check.

    Returns
    -------
    triangles : (t, 3) int64
    tri_to_face : (t,) int64
        Polygon index of every triangle.

    Raises
    ------
    MeshError
        On counts/indices mismatch, an index outside ``[0, n_points)``, or no triangle at all.
    """
    counts = np.asarray(counts, dtype=np.int64).ravel()
    indices = np.asarray(indices, dtype=np.int64).ravel()
    if counts.size == 0:
        raise MeshError("mesh has no faces (faceVertexCounts is empty); re-export the mesh "
                        "with its polygons", prim=name)
    if (counts < 0).any():
        raise MeshError("faceVertexCounts holds negative counts; re-export the mesh", prim=name)
    if int(counts.sum()) != indices.size:
        raise MeshError(
            f"faceVertexCounts sums to {int(counts.sum())} but faceVertexIndices has "
            f"{indices.size} entries; re-export the mesh",
            prim=name,
        )
    if indices.size and (indices.min() < 0 or indices.max() >= n_points):
        bad = int(indices[(indices < 0) | (indices >= n_points)][0])
        raise MeshError(
            f"faceVertexIndices refers to point {bad} but the mesh has {n_points} points "
            f"({int(((indices < 0) | (indices >= n_points)).sum())} indices out of range); "
            "re-export the mesh",
            prim=name,
        )
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    if ntri.sum() == 0:
        raise MeshError("mesh has no polygon with 3 or more vertices (points or curves only?); "
                        "give a polygon mesh", prim=name)
    face_of_tri = np.repeat(np.arange(counts.size), ntri)
    # k-th triangle of a polygon: (v0, v_{k+1}, v_{k+2})
    first_tri = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    k = np.arange(ntri.sum()) - first_tri[face_of_tri]
    s = starts[face_of_tri]
    tris = np.stack([indices[s], indices[s + k + 1], indices[s + k + 2]], axis=1)
    return tris.astype(np.int64), face_of_tri.astype(np.int64)


#: FaceMesh cached properties that depend on the triangles alone (kept by ``with_points``)
TOPOLOGY_CACHE = ("used_vertices", "adjacency", "components", "triangle_components",
                  "edge_ids", "boundary_edges", "boundary_loops")


@dataclass(frozen=True, eq=False)
class FaceMesh:
    """A polygon mesh with its triangulation.

    Attributes
    ----------
    points : (n, 3) float64
    face_vertex_counts : (f,) int64
    face_vertex_indices : (sum(counts),) int64
    name : str
        Prim path or label, used in error messages.
    triangles : (t, 3) int64
        Fan triangulation of the polygons, degenerate (zero-area) triangles kept.
    tri_to_face : (t,) int64
        Polygon of each triangle.
    """

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    name: str = "mesh"
    triangles: np.ndarray = field(init=False, repr=False)
    tri_to_face: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise MeshError(f"points must have shape (n, 3), got {pts.shape}", prim=self.name)
        if pts.shape[0] < 3:
            raise MeshError(f"mesh has only {pts.shape[0]} points", prim=self.name)
        if not np.isfinite(pts).all():
            raise MeshError("points hold NaN or infinite values", prim=self.name)
        tris, t2f = triangulate(
            self.face_vertex_counts, self.face_vertex_indices, pts.shape[0], self.name
        )
        area2 = np.linalg.norm(triangle_normals(pts, tris, normalize=False), axis=1)
        if not (area2 > 0).any():
            raise MeshError("every triangle of the mesh has zero area", prim=self.name)
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(
            self, "face_vertex_counts", np.asarray(self.face_vertex_counts, dtype=np.int64)
        )
        object.__setattr__(
            self, "face_vertex_indices", np.asarray(self.face_vertex_indices, dtype=np.int64)
        )
        object.__setattr__(self, "triangles", tris)
        object.__setattr__(self, "tri_to_face", t2f)

    @classmethod
    def from_triangles(cls, points: np.ndarray, triangles: np.ndarray, name: str = "mesh"):
        """Build from a (t, 3) triangle array."""
        tri = np.asarray(triangles, dtype=np.int64)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise MeshError(f"triangles must have shape (t, 3), got {tri.shape}", prim=name)
        return cls(points, np.full(len(tri), 3), tri.ravel(), name)

    def with_points(self, points: np.ndarray) -> "FaceMesh":
        """Same topology, new points (n, 3).

        The triangulation and the figures that depend on the topology alone (pieces, boundary
        edges and loops, used vertices: :data:`TOPOLOGY_CACHE`) are carried over, not computed
        again: a source aligned onto each of several targets, or a face moved into its
        canonical frame, keeps them.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.shape != self.points.shape:
            raise MeshError(
                f"expected points of shape {self.points.shape}, got {p.shape}", prim=self.name
            )
        if not np.isfinite(p).all():
            raise MeshError("points hold NaN or infinite values", prim=self.name)
        area2 = np.linalg.norm(triangle_normals(p, self.triangles, normalize=False), axis=1)
        if not (area2 > 0).any():
            raise MeshError("every triangle of the mesh has zero area", prim=self.name)
        p.setflags(write=False)
        new = object.__new__(FaceMesh)
        for f in ("face_vertex_counts", "face_vertex_indices", "name", "triangles",
                  "tri_to_face"):
            object.__setattr__(new, f, getattr(self, f))
        object.__setattr__(new, "points", p)
        for key in TOPOLOGY_CACHE:
            if key in self.__dict__:
                new.__dict__[key] = self.__dict__[key]
        return new

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @cached_property
    def used_vertices(self) -> np.ndarray:
        """(n,) bool: vertex is referenced by at least one triangle."""
        m = np.zeros(self.n_points, dtype=bool)
        m[self.triangles.ravel()] = True
        return m

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """(n, n) symmetric vertex adjacency over triangle edges (0/1 entries)."""
        t = self.triangles
        i = np.concatenate([t[:, 0], t[:, 1], t[:, 2], t[:, 1], t[:, 2], t[:, 0]])
        j = np.concatenate([t[:, 1], t[:, 2], t[:, 0], t[:, 0], t[:, 1], t[:, 2]])
        a = sp.csr_matrix((np.ones(i.size), (i, j)), shape=(self.n_points, self.n_points))
        a.data[:] = 1.0
        return a

    @cached_property
    def components(self) -> np.ndarray:
        """(n,) int64 connected-component label of every vertex (isolated points get their own)."""
        # two edges per triangle connect its corners: the same pieces (and labels, numbered
        # by their first vertex) as the full adjacency, ~9x faster to build on a dense mesh
        t, n = self.triangles, self.n_points
        graph = sp.csr_matrix((np.ones(2 * len(t), np.int8),
                               (np.concatenate([t[:, 0], t[:, 1]]),
                                np.concatenate([t[:, 1], t[:, 2]]))), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        return labels.astype(np.int64)

    @cached_property
    def triangle_components(self) -> np.ndarray:
        """(t,) int64 component label of every triangle."""
        return self.components[self.triangles[:, 0]]

    @cached_property
    def face_size(self) -> float:
        """Bounding-box diagonal of the used vertices: the length tolerances are relative to."""
        p = self.points[self.used_vertices]
        return float(np.linalg.norm(p.max(0) - p.min(0)))

    @cached_property
    def edge_ids(self) -> np.ndarray:
        """(3 t,) int64 undirected edge id of every directed triangle edge, in the order edges
        (0, 1) of all triangles, then (1, 2), then (2, 0); ids number the distinct edges."""
        t = self.triangles
        a = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
        b = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
        # one int64 key per undirected edge (a row-wise np.unique sorts ~15x slower)
        key = np.minimum(a, b) * self.n_points + np.maximum(a, b)
        # np.unique(key, return_inverse=True)[1], spelled out (the same ids)
        perm = np.argsort(key)
        ordered = key[perm]
        new = np.empty(len(key), dtype=np.int64)
        new[:1] = 0
        np.not_equal(ordered[1:], ordered[:-1], out=new[1:], casting="unsafe")
        ids = np.empty(len(key), dtype=np.int64)
        ids[perm] = np.cumsum(new)
        return ids

    @cached_property
    def boundary_edges(self) -> np.ndarray:
        """(e, 2) int64 directed boundary edges (edges used by exactly one triangle)."""
        return self.subset_boundary_edges(None)

    def subset_boundary_edges(self, triangle_mask: np.ndarray | None) -> np.ndarray:
        """(e, 2) int64 directed boundary edges of the triangles ``triangle_mask`` (t,) bool
        (None: all): the same edges, in the same order, as the ``boundary_edges`` of a mesh
        made of those triangles alone, without building it."""
        t = self.triangles
        eid = self.edge_ids
        pos = (np.arange(len(eid)) if triangle_mask is None
               else np.flatnonzero(np.tile(np.asarray(triangle_mask, dtype=bool), 3)))
        cnt = np.bincount(eid[pos], minlength=int(eid.max(initial=-1)) + 1)
        pos = pos[cnt[eid[pos]] == 1]  # the half-edges whose edge the subset uses once
        tri, corner = pos % len(t), pos // len(t)  # half-edge (corner, corner + 1) of tri
        return np.stack([t[tri, corner], t[tri, (corner + 1) % 3]], axis=1)

    @cached_property
    def boundary_loops(self) -> tuple[np.ndarray, ...]:
        """Closed boundary loops as ordered vertex-id arrays, longest first.

        Non-manifold boundary vertices (more than one outgoing boundary edge) are walked greedily;
        open chains that do not close are dropped.
        """
        return loops_of_edges(self.boundary_edges)

    def vertex_normals(self, points: np.ndarray | None = None) -> np.ndarray:
        """(n, 3) float64 area-weighted unit vertex normals of ``points`` (default: own)."""
        return vertex_normals(self.points if points is None else points, self.triangles)


def loops_of_edges(edges: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed loops of directed boundary edges (e, 2), as ordered vertex-id arrays, longest
    first (:attr:`FaceMesh.boundary_loops`). Non-manifold vertices (more than one outgoing
    edge) are walked greedily; open chains that do not close are dropped."""
    if len(edges) == 0:
        return ()
    nxt: dict[int, list[int]] = {}
    for a, b in edges.tolist():
        nxt.setdefault(a, []).append(b)
    used: set[tuple[int, int]] = set()
    loops = []
    for a0, b0 in edges.tolist():
        if (a0, b0) in used:
            continue
        loop = [a0]
        used.add((a0, b0))
        cur = b0
        closed = False
        for _ in range(len(edges) + 1):
            if cur == a0:
                closed = True
                break
            loop.append(cur)
            cands = [c for c in nxt.get(cur, []) if (cur, c) not in used]
            if not cands:
                break
            used.add((cur, cands[0]))
            cur = cands[0]
        if closed and len(loop) >= 3:
            loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=lambda x: (-len(x), int(x.min())))
    return tuple(loops)


def inconsistent_edges(triangles: np.ndarray) -> np.ndarray:
    """Directed edges (k, 2) int64 that two triangles traverse the same way: where neighbouring
    triangles are wound opposite ways (or the edge is non-manifold). Consistently wound
    manifold meshes have none.

    triangles : (t, 3) int
    """
    t = _proper(triangles)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    uniq, cnt = unique_rows(e, return_counts=True)
    return uniq[cnt > 1]


def put_rows(target: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """``target[rows] = values`` for an (n, ...) array, each row moved as one block of bytes
    (:func:`take_rows`); the same bytes. ``values`` : (len(rows), ...) of target's dtype."""
    v = np.asarray(values)
    if (target.ndim < 2 or not target.flags.c_contiguous or target.size == 0 or v.size == 0
            or v.dtype != target.dtype or v.shape[1:] != target.shape[1:]):
        target[rows] = values
        return
    item = np.dtype((np.void, target.dtype.itemsize * int(np.prod(target.shape[1:]))))
    v = np.ascontiguousarray(v)
    target.reshape(len(target), -1).view(item).reshape(len(target))[np.asarray(rows)] = (
        v.reshape(len(v), -1).view(item).reshape(len(v)))


def sorted_unique(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` (flattened, sorted) by one sort and a neighbour test.

    numpy >= 2.3 answers a plain ``np.unique`` from a hash table, then sorts: ~1.5 s for the
    3.2M edge keys of a 542k-vertex head where the sort alone takes 0.04 s. The same values.
    """
    a = np.sort(np.asarray(values).ravel())
    if len(a) < 2:
        return a
    keep = np.empty(len(a), dtype=bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    return a[keep]


def unique_rows(rows: np.ndarray, return_index: bool = False, return_inverse: bool = False,
                return_counts: bool = False):
    """``np.unique(rows, axis=0, ...)`` of (m, k) integer rows, by one int64 key per row.

    The key is the row in mixed radix (each column shifted by its minimum, its range the
    radix), so the keys sort as the rows do lexicographically: the same unique rows in the
    same order, the same first indices (a stable sort), inverse and counts, ~10x faster than
    the row-wise sort on a dense mesh. Rows whose ranges do not fit in one int64 key go to
    ``np.unique(axis=0)``. Returns what ``np.unique`` returns for the same flags; the rows
    as (u, k) int64.
    """
    a = np.asarray(rows).astype(np.int64, copy=False)
    flags = dict(return_index=return_index, return_inverse=return_inverse,
                 return_counts=return_counts)
    if len(a) == 0 or a.shape[1] == 0:
        return np.unique(a, axis=0, **flags)
    lo = a.min(axis=0)
    span = [int(x) for x in a.max(axis=0) - lo + 1]
    if float(np.prod(np.asarray(span, dtype=np.float64))) >= 2.0 ** 62:
        return np.unique(a, axis=0, **flags)
    key = a[:, 0] - lo[0]
    for j in range(1, a.shape[1]):
        key = key * span[j] + (a[:, j] - lo[j])
    out = np.unique(key, **flags) if any(flags.values()) else (sorted_unique(key),)
    key = out[0]
    cols = np.empty((len(key), a.shape[1]), np.int64)
    for j in range(a.shape[1] - 1, 0, -1):
        key, cols[:, j] = np.divmod(key, span[j])
    cols[:, 0] = key
    cols += lo
    extra = list(out[1:])
    if return_inverse:  # np.unique(axis=0) gives the inverse flat
        i = 1 if return_index else 0
        extra[i] = extra[i].reshape(-1)
    return (cols, *extra) if extra else cols


def _proper(triangles) -> np.ndarray:
    """(t', 3) the triangles with three distinct vertex ids."""
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    return t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]


def shared_edge_count(triangles: np.ndarray) -> int:
    """Number of undirected edges used by two or more triangles. triangles : (t, 3) int."""
    t = _proper(triangles)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, cnt = unique_rows(e, return_counts=True)
    return int((cnt > 1).sum())


def seam_pairs(points: np.ndarray, triangles: np.ndarray, tol: float,
               offsets: np.ndarray | None = None) -> np.ndarray:
    """Coincident, unwelded boundary vertices along open seams (two halves of a face not
    welded): pairs of boundary vertices closer than ``tol`` whose boundary neighbours are
    paired too (a chain of coincident boundary edges, not a lone touching point).

    points : (n, 3) float ; triangles : (t, 3) int ; tol : distance, in the points' units
    offsets : (s, n, 3) float, optional: blend-shape offsets; pairs that any shape moves apart
        (by more than ``tol``) are lips or lids meant to open, not a seam, and are left out.

    Returns (k, 2) int64 vertex pairs (i < j), sorted.
    """
    from scipy.spatial import cKDTree

    t = np.asarray(triangles, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    uniq, cnt = unique_rows(np.sort(e, axis=1), return_counts=True)
    bedges = uniq[cnt == 1]
    if len(bedges) == 0:
        return np.zeros((0, 2), np.int64)
    bverts = sorted_unique(bedges)
    pairs = cKDTree(p[bverts]).query_pairs(r=tol, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64)
    pairs = np.sort(bverts[pairs], axis=1)
    if offsets is not None and len(offsets):
        off = np.asarray(offsets, dtype=np.float64)
        apart = np.linalg.norm(off[:, pairs[:, 0]] - off[:, pairs[:, 1]], axis=2).max(axis=0)
        pairs = pairs[apart <= tol]
    paired = {}
    for a, b in pairs.tolist():
        paired.setdefault(a, set()).add(b)
        paired.setdefault(b, set()).add(a)
    nbr: dict = {}
    for a, b in bedges.tolist():
        nbr.setdefault(a, []).append(b)
        nbr.setdefault(b, []).append(a)
    keep = [any(pb in paired.get(na, ()) for na in nbr.get(a, ()) for pb in nbr.get(b, ()))
            for a, b in pairs.tolist()]
    out = pairs[np.asarray(keep, dtype=bool)] if len(pairs) else pairs
    return out[np.lexsort((out[:, 1], out[:, 0]))] if len(out) else out.reshape(0, 2)


def weld_map(n: int, pairs: np.ndarray) -> np.ndarray:
    """(n,) int64: the vertex each vertex is welded onto (the lowest index of its group of
    ``pairs`` (k, 2); itself when unpaired)."""
    rep = np.arange(n, dtype=np.int64)

    def find(i):
        while rep[i] != i:
            rep[i] = rep[rep[i]]
            i = rep[i]
        return i

    for a, b in np.asarray(pairs, dtype=np.int64).reshape(-1, 2).tolist():
        ra, rb = find(a), find(b)
        if ra != rb:
            rep[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(n)], dtype=np.int64)


def zero_area(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) bool: triangles of zero area (twice the area <= 1e-12 × the squared extent of the
    points). points : (n, 3) float ; triangles : (t, 3) int."""
    p = np.asarray(points, dtype=np.float64)
    area2 = np.linalg.norm(triangle_normals(p, triangles, normalize=False), axis=1)
    size = max(float(np.ptp(p, axis=0).max()), 1e-300) if len(p) else 1.0
    return area2 <= 1e-12 * size ** 2


def collapsed_edges(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(k, 2) int64 vertex pairs joined by an edge of zero length (a collapsed edge): they are
    one point in space and may be welded without changing the surface."""
    t = np.asarray(triangles, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    e = unique_rows(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]),
                             axis=1))
    e = e[e[:, 0] != e[:, 1]]
    size = max(float(np.ptp(p, axis=0).max()), 1e-300) if len(p) else 1.0
    return e[np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1) <= 1e-9 * size]
