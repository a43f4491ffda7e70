"""Shared geometry kernels: normals, edge lengths, deformation-gradient frames, closest points.

Pure numpy/scipy, arrays in and out, one version of each kernel for the whole package (the mesh,
the rasterizer, the correspondence, the transfer and the contact rules use these). Row vectors
throughout: points are ``(n, 3)``, triangles ``(t, 3)`` int vertex ids.

Fourth-vertex frames (Sumner & Popović 2004): every triangle ``(v1, v2, v3)`` gets a fourth
vertex ``v4 = v1 + n / sqrt(|n|)`` (``n`` the unnormalized normal), so that its frame
``V = [v2 - v1, v3 - v1, v4 - v1]`` is invertible and the affine map of a deformed triangle is
``T = Ṽ V⁻¹``.
"""

from __future__ import annotations

import contextlib
import contextvars
import os

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "triangle_normals", "vertex_normals", "edge_lengths", "local_edge", "min_altitude",
    "triangle_frames", "inverse_frames", "fourth_vertices", "deformation_gradients",
    "barycentric", "closest_on_triangles", "closest_points_on_mesh", "first_unique_pairs",
    "spread_subset", "centroid_radii", "take_rows", "row_norms",
    "cross3", "dot3", "turn_rows", "search_threads", "knn", "usable_threads",
]

_DEGENERATE = 1e-14  # frame area below this × (longest edge)² = degenerate triangle
_CANDIDATES = 12  # nearest triangle centroids examined per closest-point query
_BLOCK = 32768  # queries per block of the closest-point search (bounds its temporaries)


# --------------------------------------------------------------------------- rows


_SEARCH_THREADS = contextvars.ContextVar("facedt_search_threads", default=1)


def usable_threads(n: int) -> int:
    """``n`` threads asked for, at least 1 and at most the machine's cores."""
    return max(1, min(int(n), os.cpu_count() or 1))


@contextlib.contextmanager
def search_threads(n: int):
    """Within the block, :func:`knn` (and every search of this module) queries its k-d tree
    on ``n`` threads, at most the machine's cores (scipy's ``workers``; the answers are the
    same whatever ``n``). Scoped to the calling thread's context: other threads keep 1."""
    token = _SEARCH_THREADS.set(usable_threads(n))
    try:
        yield
    finally:
        _SEARCH_THREADS.reset(token)


def knn(tree: cKDTree, query: np.ndarray, k: int = 1):
    """``tree.query(query, k=k)`` on the threads :func:`search_threads` allows: (distances,
    indices), shaped as scipy returns them ((m,) for k == 1, else (m, k))."""
    return tree.query(query, k=k, workers=_SEARCH_THREADS.get())


def take_rows(values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``values[rows]`` of an (n, ...) array, each row moved as one block of bytes.

    numpy gathers an (n, 3) float64 array element by element (~35 ms for 542k rows); viewed
    as one 24-byte item per row the same gather is ~7x faster. The same bytes; any other
    layout (not C-contiguous, no rows) goes to plain indexing.
    """
    a = np.asarray(values)
    if a.ndim < 2 or not a.flags.c_contiguous or a.size == 0 or np.size(rows) == 0:
        return a[rows]
    item = np.dtype((np.void, a.dtype.itemsize * int(np.prod(a.shape[1:]))))
    out = a.reshape(len(a), -1).view(item).reshape(len(a))[np.asarray(rows)]
    return out.view(a.dtype).reshape(out.shape + a.shape[1:])


def row_norms(values: np.ndarray) -> np.ndarray:
    """(n,) Euclidean length of every row of an (n, 3) float array: ``np.linalg.norm(values,
    axis=1)`` bit for bit (the squares summed left to right, as numpy's reduction over a
    3-long axis does), ~3x faster on a dense mesh."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        return np.linalg.norm(a, axis=-1)
    return _norms(a)


def _norms(v: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1, keepdims=...)`` of a (..., 3) float64 array bit for bit:
    the three squares summed left to right, as numpy's reduction over a 3-long last axis adds
    them (checked on (s, t, 3) and (t, 3) arrays over 26 orders of magnitude), ~2-3x faster."""
    sq = v * v
    out = np.sqrt(sq[..., 0] + sq[..., 1] + sq[..., 2])
    return out[..., None] if keepdims else out


# --------------------------------------------------------------------------- normals, edges


def triangle_normals(points: np.ndarray, triangles: np.ndarray, normalize: bool = True):
    """Triangle normals.

    points : (n, 3) float, triangles : (t, 3) int -> (t, 3) float64 (unit unless
    ``normalize=False``, then length = 2 × area).
    """
    p = np.asarray(points, dtype=np.float64)
    p0 = take_rows(p, triangles[:, 0])
    e1 = take_rows(p, triangles[:, 1]) - p0
    e2 = take_rows(p, triangles[:, 2]) - p0
    n = cross3(e1, e2)
    if normalize:
        ln = _norms(n, keepdims=True)
        n = n / np.where(ln > 0, ln, 1.0)
    return n


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, (n, 3) float64 unit (zero for isolated points).

    points : (n, 3) float, triangles : (t, 3) int.
    """
    fn = triangle_normals(points, triangles, normalize=False)
    n = len(points)
    # one bincount per axis over the corners in the order (all first corners, all second,
    # all third): the same additions in the same order as np.add.at per corner, ~3x faster
    corner = np.asarray(triangles).T.ravel()
    vn = np.empty((n, 3))
    for d in range(3):
        vn[:, d] = np.bincount(corner, weights=np.tile(fn[:, d], 3), minlength=n)
    ln = _norms(vn, keepdims=True)
    return vn / np.where(ln > 0, ln, 1.0)


def edge_lengths(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(3 t,) length of every triangle edge: edges (0, 1) of all triangles, then (1, 2), (2, 0).

    Shared edges appear once per triangle using them.
    """
    return np.concatenate([
        np.linalg.norm(points[triangles[:, i]] - points[triangles[:, (i + 1) % 3]], axis=1)
        for i in range(3)])


def local_edge(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(n,) mean length of the edges around every vertex (0 for unused ones).

    points : (n, 3) float, triangles : (t, 3) int.
    """
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    el = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    cnt = np.bincount(e.ravel(), minlength=len(points))
    return np.bincount(e.ravel(), np.repeat(el, 2), minlength=len(points)) / np.maximum(cnt, 1)


def min_altitude(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) smallest altitude of every triangle: 2 × area / longest edge."""
    p = points[triangles]
    edges = _norms(p[:, [1, 2, 0]] - p)
    area2 = _norms(cross3(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
    return area2 / np.maximum(edges.max(axis=1), 1e-300)


# --------------------------------------------------------------------------- frames


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) arrays bit for bit (the same products and differences,
    the result in numpy's type for the pair), without its axis juggling: ~4x faster on
    (t, 3) rows of a dense mesh."""
    a, b = np.asarray(a), np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def triangle_frames(points: np.ndarray, triangles: np.ndarray):
    """Fourth-vertex frames.

    points : (..., n, 3) float, triangles : (t, 3) int

    Returns
    -------
    frames : (..., t, 3, 3) float64
        Columns ``v2 - v1``, ``v3 - v1``, ``v4 - v1``.
    valid : (t,) bool or (..., t) bool
        Triangle has non-negligible area (its frame is invertible).
    """
    p = np.asarray(points, dtype=np.float64)
    a = p[..., triangles[:, 0], :]
    e1 = p[..., triangles[:, 1], :] - a
    e2 = p[..., triangles[:, 2], :] - a
    n = cross3(e1, e2)
    ln = _norms(n, keepdims=True)
    scale = np.maximum(_norms(e1), _norms(e2))[..., None]
    valid = (ln > _DEGENERATE * np.maximum(scale, 1e-300) ** 2)[..., 0]
    e4 = n / np.sqrt(np.where(ln > 0, ln, 1.0))
    return np.stack([e1, e2, e4], axis=-1), valid


def inverse_frames(points: np.ndarray, triangles: np.ndarray):
    """(t, 3, 3) inverse fourth-vertex frames (zero for degenerate triangles), (t,) valid."""
    frames, valid = triangle_frames(points, triangles)
    winv = np.zeros_like(frames)
    if valid.any():
        winv[valid] = np.linalg.inv(frames[valid])
    return winv, valid


def fourth_vertices(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t, 3) float64 fourth vertex of every triangle (``v1 + n / sqrt(|n|)``)."""
    frames, _ = triangle_frames(points, triangles)
    return np.asarray(points, dtype=np.float64)[triangles[:, 0]] + frames[:, :, 2]


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray,
                          rest_inverse=None):
    """Affine maps of every triangle from ``rest`` to each of ``deformed``.

    rest : (n, 3), deformed : (s, n, 3) or (n, 3), triangles : (t, 3)
    rest_inverse : optional ``inverse_frames(rest, triangles)`` computed once by the caller.

    Returns (s, t, 3, 3) or (t, 3, 3) float64 ``S = Ṽ V⁻¹`` (identity for degenerate triangles).
    """
    winv, valid = rest_inverse if rest_inverse is not None else inverse_frames(rest, triangles)
    dframes, _ = triangle_frames(deformed, triangles)
    s = dframes @ winv
    s[..., ~valid, :, :] = np.eye(3)
    return s


# --------------------------------------------------------------------------- closest points


def barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(k, 3) barycentric weights of points p (k, 3) in triangles (a, b, c), each (k, 3),
    clipped to [0, 1] and renormalized (a point off the triangle gets its nearest-corner-ish
    weights; degenerate triangles do not divide by zero)."""
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-300, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    out = np.clip(np.c_[1 - v - w, v, w], 0, 1)
    return out / np.maximum(out.sum(1, keepdims=True), 1e-300)


def dot3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(k,) ``(u * v).sum(1)`` of (k, 3) float64 rows bit for bit (the products added left to
    right, as numpy's reduction over a 3-long axis adds them)."""
    return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1] + u[:, 2] * v[:, 2]


def turn_rows(rows: np.ndarray, mats: np.ndarray) -> np.ndarray:
    """(s, p, 3) ``np.einsum("spi,sij->spj", rows, mats)`` (rows (s, p, 3)) or
    ``np.einsum("pi,sij->spj", rows, mats)`` (rows (p, 3), the same for every matrix) of
    float64 arrays bit for bit: each output row is ``x * m[0] + y * m[1] + z * m[2]``, added
    left to right as einsum adds them, one (p, 3) block per matrix. mats : (s, 3, 3). About 7x
    faster than einsum on the (57, 78k, 3) rotations of a dense jaw piece."""
    rows = np.asarray(rows, dtype=np.float64)
    mats = np.asarray(mats, dtype=np.float64)
    out = np.empty((len(mats), rows.shape[-2], 3))
    for k in range(len(mats)):
        a = rows[k] if rows.ndim == 3 else rows
        m = mats[k]
        out[k] = a[:, 0:1] * m[0] + a[:, 1:2] * m[1] + a[:, 2:3] * m[2]
    return out


def closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to p, all (k, 3) (Ericson, Real-Time Coll. Det.)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot3(ab, ap), dot3(ac, ap)
    bp = p - b
    d3, d4 = dot3(ab, bp), dot3(ac, bp)
    cp = p - c
    d5, d6 = dot3(ab, cp), dot3(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) > 1e-300, denom, 1e-300)
    v = vb / denom
    w = vc / denom
    out = a + ab * v[:, None] + ac * w[:, None]  # interior

    # each region's point computed on its own rows only (element-wise: the same numbers as
    # on every row); edges checked before vertices so vertex regions win
    with np.errstate(divide="ignore", invalid="ignore"):
        m = np.flatnonzero((vc <= 0) & (d1 >= 0) & (d3 <= 0))
        out[m] = a[m] + ab[m] * np.nan_to_num(d1[m] / (d1[m] - d3[m]))[:, None]
        m = np.flatnonzero((vb <= 0) & (d2 >= 0) & (d6 <= 0))
        out[m] = a[m] + ac[m] * np.nan_to_num(d2[m] / (d2[m] - d6[m]))[:, None]
        m = np.flatnonzero((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0))
        e43, e56 = d4[m] - d3[m], d5[m] - d6[m]
        out[m] = b[m] + (c[m] - b[m]) * np.nan_to_num(e43 / (e43 + e56))[:, None]
    out[(d1 <= 0) & (d2 <= 0)] = a[(d1 <= 0) & (d2 <= 0)]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


def closest_points_on_mesh(
    query: np.ndarray, query_normals: np.ndarray | None, points: np.ndarray,
    triangles: np.ndarray, tri_normals: np.ndarray, max_distance: float,
    min_cos: float = 0.0, tree: cKDTree | None = None, radii: np.ndarray | None = None,
):
    """Closest compatible surface point of every query point.

    query : (q, 3), query_normals : (q, 3) unit or None (no normal test), points : (n, 3),
    triangles : (t, 3), tri_normals : (t, 3) unit, tree : cKDTree of the triangle centroids,
    radii : (t,) :func:`centroid_radii` of the triangles (with ``tree``, when the caller keeps
    them for many searches on one surface).

    Returns
    -------
    closest : (q, 3) float64, triangle : (q,) int64 (-1 when none), distance : (q,) float64
    (inf when none). A candidate (one of the 12 triangles with the nearest centroids) is
    compatible when its normal makes an angle below ``arccos(min_cos)`` with the query normal
    and it lies within ``max_distance``.

    The exact point-triangle test runs on the nearest few candidates first and then only on
    the candidates whose distance bound (centroid distance minus the triangle's radius about
    its centroid) does not exceed the best distance found: the same result as testing all 12.
    """
    q = np.asarray(query, dtype=np.float64)
    if tree is None:
        tree = cKDTree(points[triangles].mean(axis=1))
    k = min(_CANDIDATES, len(triangles))
    if radii is None and len(q) * k >= len(triangles):  # cheap next to the tests saved
        radii = centroid_radii(points, triangles, tree.data)
    closest = np.empty((len(q), 3))
    triangle = np.empty(len(q), dtype=np.int64)
    distance = np.empty(len(q))
    # in blocks of queries: the (block · k, 3) temporaries stay a few tens of MB however
    # many points are queried (a million-vertex target), same results
    for lo in range(0, len(q), _BLOCK):
        hi = min(lo + _BLOCK, len(q))
        qn = None if query_normals is None else query_normals[lo:hi]
        closest[lo:hi], triangle[lo:hi], distance[lo:hi] = _closest_block(
            q[lo:hi], qn, points, triangles, tri_normals, max_distance, min_cos, tree, k, radii)
    return closest, triangle, distance


def centroid_radii(points: np.ndarray, triangles: np.ndarray, centroids: np.ndarray):
    """(t,) float64 distance from each triangle's centroid (t, 3) to its farthest corner."""
    c = np.asarray(centroids, dtype=np.float64)
    r = np.zeros(len(triangles))
    for i in range(3):
        r = np.maximum(r, np.linalg.norm(points[triangles[:, i]] - c, axis=1))
    return r


_FIRST = 3  # candidates every query tests exactly before the distance bounds prune the rest


def _closest_block(q, query_normals, points, triangles, tri_normals, max_distance, min_cos,
                   tree, k, radii=None):
    """:func:`closest_points_on_mesh` for one block of queries."""
    dc, cand = knn(tree, q, k)
    dc, cand = dc.reshape(len(q), k), cand.reshape(len(q), k)
    ok = np.zeros((len(q), k), dtype=bool)  # compatible normal; set where looked at
    dist = np.full((len(q), k), np.inf)
    cp = np.empty((len(q), k, 3))  # read only where tested

    def test(mask):
        """Exact distances of the compatible (query, candidate) pairs in ``mask`` (q, k)."""
        qi, ci = np.nonzero(mask)
        if query_normals is not None:
            cos = (query_normals[qi] * tri_normals[cand[qi, ci]]).sum(1)
            keep = cos > min_cos
            qi, ci = qi[keep], ci[keep]
        ok[qi, ci] = True
        tri = triangles[cand[qi, ci]]
        pq = take_rows(q, qi)
        c = closest_on_triangles(pq, take_rows(points, tri[:, 0]), take_rows(points, tri[:, 1]),
                                 take_rows(points, tri[:, 2]))
        cp[qi, ci] = c
        dist[qi, ci] = _norms(c - pq)

    if radii is None or k <= _FIRST:
        test(np.ones((len(q), k), dtype=bool))
    else:
        first = np.zeros((len(q), k), dtype=bool)
        first[:, :_FIRST] = True
        test(first)
        best = np.where(dist <= max_distance, dist, np.inf).min(axis=1)
        reach = np.minimum(best, max_distance)
        bound = dc - radii[cand]
        # a candidate whose bound exceeds the best distance cannot be nearer (nor tie: the
        # margin covers the rounding of the bound)
        margin = 1e-9 * (dc + radii[cand]) + 1e-300
        rest = ~first & (bound <= reach[:, None] + margin)
        test(rest)
    ok &= dist <= max_distance
    dist_ok = np.where(ok, dist, np.inf)
    best = np.argmin(dist_ok, axis=1)
    rows = np.arange(len(q))
    distance = dist_ok[rows, best]
    found = np.isfinite(distance)
    # a query with no compatible candidate gets the point on its nearest-centroid candidate
    # (as when every candidate was tested)
    none = np.flatnonzero(~found & ~np.isfinite(dist[:, 0]))
    if len(none):
        tri = triangles[cand[none, 0]]
        cp[none, 0] = closest_on_triangles(q[none], points[tri[:, 0]], points[tri[:, 1]],
                                           points[tri[:, 2]])
    closest = cp[rows, best]
    triangle = np.where(found, cand[rows, best], -1).astype(np.int64)
    return closest, triangle, distance


def spread_subset(points: np.ndarray, cell: float) -> np.ndarray:
    """(r,) int64 sorted ids of an evenly spread subset of ``points`` (n, 3): the
    lowest-numbered point of every occupied cubic cell of side ``cell`` (all points when
    ``cell <= 0`` or no two share a cell). Deterministic; the points' order decides only
    which point of a cell is kept.
    """
    p = np.asarray(points, dtype=np.float64)
    if cell <= 0 or len(p) == 0:
        return np.arange(len(p), dtype=np.int64)
    key = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


# --------------------------------------------------------------------------- marker pairs


def first_unique_pairs(a_ids: np.ndarray, b_ids: np.ndarray, use: np.ndarray | None = None):
    """(k,) bool: ``use`` without the pairs whose ``a`` or ``b`` id an earlier used pair took.

    a_ids, b_ids : (k,) int vertex ids of k marker pairs (two landmarks on one vertex: a coarse
    mesh, lips that touch); use : (k,) bool pairs taken into account (default all). The first
    pair of each id is kept; a later pair sharing either id is dropped.
    """
    a = np.asarray(a_ids, dtype=np.int64).ravel()
    b = np.asarray(b_ids, dtype=np.int64).ravel()
    keep = np.ones(len(a), dtype=bool) if use is None else np.asarray(use, dtype=bool).copy()
    idx = np.flatnonzero(keep)
    first_a = np.unique(a[idx], return_index=True)[1]
    first_b = np.unique(b[idx], return_index=True)[1]
    ok = np.zeros(len(idx), dtype=bool)
    ok[np.intersect1d(first_a, first_b)] = True
    keep[idx[~ok]] = False
    return keep
