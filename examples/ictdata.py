"""ICT-FaceKit helpers for the example generator and the benchmarks (development only).

Reads ``ict_facekit.npz`` from ``../shared/data/ict-facekit/`` (or ``$FACEDT_SHARED_DATA``), builds
identities, picks components and re-meshes a head by vertex clustering so a target has another
topology while every new vertex is an original vertex (so ``head_B[ids] + delta[ids]`` is an exact
ground truth for a transferred expression).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

SKIN = ("Face", "HeadAndNeck")
HEAD_PIECES = ("Face", "HeadAndNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight",
               "GumsAndTongue", "Teeth", "EyeballLeft", "EyeballRight")


def shared_data() -> Path:
    """The shared data folder (``$FACEDT_SHARED_DATA`` or ``<repo>/../shared/data``)."""
    env = os.environ.get("FACEDT_SHARED_DATA")
    return Path(env) if env else (REPO.parent / "shared" / "data").resolve()


def load_ict(path: str | Path | None = None) -> dict:
    """All arrays of ``ict_facekit.npz`` as a dict (float64 for geometry)."""
    path = Path(path) if path else shared_data() / "ict-facekit" / "ict_facekit.npz"
    z = np.load(path)
    d = {k: z[k] for k in z.files}
    for k in ("neutral", "identity_modes", "expression_modes"):
        d[k] = d[k].astype(np.float64)
    return d


def identity(ict: dict, weights: np.ndarray) -> np.ndarray:
    """(n, 3) head = neutral + Σ w_i · mode_i for (m,) weights (m ≤ 100)."""
    w = np.asarray(weights, dtype=np.float64)
    return ict["neutral"] + np.tensordot(w, ict["identity_modes"][: len(w)], axes=1)


def random_identity(ict: dict, seed: int, sigma: float = 1.0) -> np.ndarray:
    """Head of identity weights ~ N(0, sigma²) drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    return identity(ict, rng.normal(0.0, sigma, ict["identity_modes"].shape[0]))


def vertex_mask(ict: dict, names=HEAD_PIECES) -> np.ndarray:
    """(n,) bool: vertices of the named components."""
    names_all = [str(x) for x in ict["component_names"]]
    m = np.zeros(len(ict["neutral"]), dtype=bool)
    for nm in names:
        a, b = ict["component_vertex_ranges"][names_all.index(nm)]
        m[a: b + 1] = True
    return m


def polygons_subset(ict: dict, keep: np.ndarray):
    """Polygons whose vertices are all kept, re-indexed.

    Returns ``ids`` (k,) original vertex ids, ``counts`` (f,), ``indices`` (sum,) new ids.
    """
    counts = ict["face_vertex_counts"].astype(np.int64)
    idx = ict["face_vertex_indices"].astype(np.int64)
    face_of = np.repeat(np.arange(len(counts)), counts)
    bad = np.zeros(len(counts), dtype=bool)
    np.logical_or.at(bad, face_of, ~keep[idx])
    sel = ~bad[face_of]
    ids = np.flatnonzero(keep)
    remap = -np.ones(len(keep), dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    return ids, counts[~bad], remap[idx[sel]]


def triangulate(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(t, 3) fan triangulation of USD-style polygons."""
    out = []
    o = 0
    for c in counts.tolist():
        for k in range(1, c - 1):
            out.append((indices[o], indices[o + k], indices[o + k + 1]))
        o += c
    return np.asarray(out, dtype=np.int64)


def cluster_remesh(points: np.ndarray, triangles: np.ndarray, cell: float,
                   labels: np.ndarray | None = None):
    """Re-mesh by vertex clustering on a grid of size ``cell``.

    points (n, 3), triangles (t, 3), labels (n,) optional piece label (clusters never cross
    pieces). Every cluster is represented by its medoid vertex (the original vertex nearest the
    cluster mean), so the new mesh samples the original surface exactly at original vertices.

    Returns ``ids`` (m,) original vertex id of every new vertex and ``tris`` (u, 3) new triangles.
    """
    p = np.asarray(points, dtype=np.float64)
    used = np.zeros(len(p), dtype=bool)
    used[triangles.ravel()] = True
    lab = np.zeros(len(p), dtype=np.int64) if labels is None else np.asarray(labels, np.int64)
    cells = np.floor((p - p.min(0)) / cell).astype(np.int64)
    key = np.column_stack([lab, cells])
    key[~used] = -1
    _, cluster = np.unique(key, axis=0, return_inverse=True)
    cluster = cluster.ravel()
    ncl = cluster.max() + 1
    sums = np.zeros((ncl, 3))
    np.add.at(sums, cluster, p)
    cnt = np.bincount(cluster, minlength=ncl)[:, None]
    mean = sums / np.maximum(cnt, 1)
    d = np.linalg.norm(p - mean[cluster], axis=1)
    d[~used] = np.inf
    order = np.lexsort((np.arange(len(p)), d, cluster))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cluster[order][1:] != cluster[order][:-1]
    medoid = -np.ones(ncl, dtype=np.int64)
    medoid[cluster[order][first]] = order[first]
    t = cluster[triangles]
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    t = t[ok]
    _, first_idx = np.unique(np.sort(t, axis=1), axis=0, return_index=True)
    t = t[np.sort(first_idx)]
    live = np.unique(t)
    live = live[medoid[live] >= 0]
    remap = -np.ones(ncl, dtype=np.int64)
    remap[live] = np.arange(len(live))
    t = remap[t]
    t = t[(t >= 0).all(1)]
    return medoid[live], t


def component_labels(ict: dict) -> np.ndarray:
    """(n,) named-component index of every vertex."""
    lab = np.zeros(len(ict["neutral"]), dtype=np.int64)
    for i, (a, b) in enumerate(ict["component_vertex_ranges"]):
        lab[a: b + 1] = i
    return lab


def decimate(points: np.ndarray, triangles: np.ndarray, target_vertices: int):
    """Quadric decimation (fast-simplification, a development dependency) to about
    ``target_vertices`` vertices. Returns new points (m, 3) float64 and triangles (u, 3) int64;
    the new vertices do not coincide with the old ones (use :func:`closest_on_surface`)."""
    import fast_simplification

    reduction = float(np.clip(1.0 - target_vertices / len(points), 0.0, 0.99))
    p, f = fast_simplification.simplify(points.astype(np.float64), triangles.astype(np.int32),
                                        target_reduction=reduction)
    return np.asarray(p, np.float64), np.asarray(f, np.int64)


def closest_on_surface(points: np.ndarray, triangles: np.ndarray, query: np.ndarray,
                       k: int = 24, query_normals: np.ndarray | None = None):
    """Closest point on a triangle mesh for every query point.

    points (n, 3), triangles (t, 3), query (m, 3) -> tri (m,) int64, bary (m, 3) float64,
    dist (m,) float64. Exact point-triangle distance over the ``k`` triangles with the nearest
    centroids. With ``query_normals`` (m, 3), triangles facing away (normal · n < 0.3) are
    skipped where a facing one is among the candidates, so a point on the upper lip never
    lands on the lower lip across the mouth slit.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, np.float64)
    q = np.asarray(query, np.float64)
    a, b, c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    tree = cKDTree((a + b + c) / 3.0)
    _, cand = tree.query(q, k=min(k, len(triangles)))
    best_d = np.full(len(q), np.inf)
    best_t = np.zeros(len(q), np.int64)
    best_b = np.zeros((len(q), 3))
    tn = np.cross(b - a, c - a)
    tn /= np.maximum(np.linalg.norm(tn, axis=1, keepdims=True), 1e-300)
    for j in range(cand.shape[1]):
        t = cand[:, j]
        bary, d = _closest_bary(q, a[t], b[t], c[t])
        if query_normals is not None:
            d = d + np.where((tn[t] * query_normals).sum(1) < 0.3, 1e6, 0.0)
        better = d < best_d
        best_d[better], best_t[better], best_b[better] = d[better], t[better], bary[better]
    if query_normals is not None:
        best_d = np.linalg.norm(q - sample(p, triangles, best_t, best_b), axis=1)
    return best_t, best_b, best_d


def _closest_bary(p, a, b, c):
    """Barycentrics (m, 3) of the closest point of triangles (a, b, c) to p, and distance."""
    from facedt_usd.geometry import barycentric, closest_on_triangles

    cp = closest_on_triangles(p, a, b, c)
    return barycentric(cp, a, b, c), np.linalg.norm(p - cp, axis=1)


def sample(values: np.ndarray, triangles: np.ndarray, tri: np.ndarray, bary: np.ndarray):
    """Interpolate per-vertex values (..., n, 3) at surface samples (tri (m,), bary (m, 3))."""
    v = np.asarray(values)
    corners = triangles[tri]  # (m, 3)
    return (v[..., corners, :] * bary[..., :, :, None]).sum(axis=-2)
