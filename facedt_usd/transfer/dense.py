"""Dense targets: the skin solved on a coarser copy, its offsets carried to every vertex.

A source shape holds no motion finer than the source's own skin: a target skin many times
denser (a scan, a head subdivided for sculpting) adds unknowns, not detail, to the solve, and
on such a mesh the lid band rows crumple the lids (docs/transfer.md "Dense targets"). When the
target skin has more than ``TransferConfig.dense_from`` × the source skin's vertices (and more
than ``dense_min_vertices``), :func:`coarse_target` decimates it (quadric edge collapses,
``fast-simplification``, open borders kept in place: eye and mouth holes, the neck cut) to about
``dense_to`` × the source skin's vertices, keeps every other piece (eyes, teeth, lashes) as it
is, and the whole transfer (correspondence, margins, contacts, seal, checks, pieces) runs on
that face. :meth:`CoarseTarget.fine_output` then gives every target skin vertex the offsets of
its closest point on the coarse skin (barycentric in the closest triangle facing the same way:
the upper lip's vertices take the upper lip's motion even where the lips touch), and every
piece vertex its own offsets. The fine surface's detail rides on that smooth motion; a vertex
the coarse solve leaves still (all three corners exact zeros) stays exactly still.

Arrays: ``fine`` = the target's numbering (nt vertices), ``coarse`` = the coarse face's (the
coarse skin's nc vertices first, then the pieces' vertices in the order of
:attr:`~facedt_usd.transfer.pieces.Pieces.others`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from facedt_usd.geometry import (
    barycentric,
    centroid_radii,
    closest_on_triangles,
    closest_points_on_mesh,
    triangle_normals,
    vertex_normals,
)
from facedt_usd.mesh import FaceMesh, put_rows
from facedt_usd.transfer.pieces import split_pieces, weld_representatives

__all__ = ["CoarseTarget", "coarse_target"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class CoarseTarget:
    """A dense target face with its skin decimated.

    mesh : FaceMesh, the coarse face; fine_to_coarse : (nt,) int64 the coarse vertex of every
    fine piece vertex and the nearest coarse skin vertex of every fine skin vertex (-1 for a
    vertex in no triangle); skin_rows : (k,) int64 the fine vertices on the skin; carry :
    (k, nc_all) csr the barycentric weights of each of them on the coarse skin; piece_fine,
    piece_coarse : (m,) int64 the piece vertices in both numberings; skin_vertices : (nc,)
    the number of coarse skin vertices; fine_skin : int the fine skin's (welded) vertex count;
    carry_distance : float the largest distance of a fine skin vertex from the coarse skin
    (canonical units); fine_points : (k, 3) the fine skin vertices' positions.
    """

    mesh: FaceMesh
    fine_to_coarse: np.ndarray
    skin_rows: np.ndarray
    carry: sp.csr_matrix
    piece_fine: np.ndarray
    piece_coarse: np.ndarray
    skin_vertices: int
    fine_skin: int
    carry_distance: float
    fine_points: np.ndarray

    def ids(self, fine_ids) -> np.ndarray:
        """(k,) fine vertex ids (-1 = none) -> coarse vertex ids (-1 stays -1)."""
        f = np.asarray(fine_ids, dtype=np.int64).ravel()
        ok = (f >= 0) & (f < len(self.fine_to_coarse))
        return np.where(ok, self.fine_to_coarse[np.where(ok, f, 0)], -1)

    def labels(self, fine_labels):
        """(nt,) per-vertex part names -> (n coarse,): a coarse skin vertex takes the name of
        the fine skin vertex nearest to it; None stays None."""
        if fine_labels is None:
            return None
        lab = np.asarray(fine_labels, dtype=object)
        out = np.empty(self.mesh.n_points, dtype=object)
        out[self.piece_coarse] = lab[self.piece_fine]
        nearest = cKDTree(self.fine_points).query(self.mesh.points[:self.skin_vertices])[1]
        out[:self.skin_vertices] = lab[self.skin_rows[nearest]]
        return out

    def fine_offsets(self, coarse: np.ndarray) -> np.ndarray:
        """(s, n coarse, 3) offsets -> (s, nt, 3): the skin carried, the pieces copied."""
        c = np.asarray(coarse, dtype=np.float64)
        out = np.zeros((len(c), len(self.fine_to_coarse), 3))
        for k in range(len(c)):  # one shape at a time: no (s, k, 3) temporaries
            put_rows(out[k], self.skin_rows, np.ascontiguousarray(self.carry @ c[k]))
            put_rows(out[k], self.piece_fine, np.ascontiguousarray(c[k][self.piece_coarse]))
        return out

    def fine_output(self, out):
        """The :class:`~facedt_usd.transfer.driver.TransferOutput` of the coarse face in the
        fine numbering (offsets, closest source vertex and distance, piece names) with the
        coarse solve noted in its stats and the skin's piece entry."""
        nt = len(self.fine_to_coarse)
        major = np.asarray(self.carry.argmax(axis=1)).ravel()  # heaviest corner per fine vertex
        closest = np.full(nt, -1, dtype=np.int64)
        dist = np.full(nt, -1.0)
        if out.closest_source_vertex is not None:
            closest[self.skin_rows] = out.closest_source_vertex[major]
            closest[self.piece_fine] = out.closest_source_vertex[self.piece_coarse]
            dist[self.skin_rows] = out.closest_distance[major]
            dist[self.piece_fine] = out.closest_distance[self.piece_coarse]
        to_fine = np.full(self.mesh.n_points, -1, dtype=np.int64)
        to_fine[self.piece_coarse] = self.piece_fine
        info = {"fine_vertices": int(self.fine_skin), "coarse_vertices": int(self.skin_vertices),
                "carry_max_distance": float(self.carry_distance)}
        pieces = []
        for entry in out.pieces:
            e = dict(entry)
            name = str(e.get("piece", ""))
            if name.startswith("component@"):  # a piece is named by its first vertex: the fine one
                e["piece"] = f"component@{int(to_fine[int(name.split('@', 1)[1])])}"
            if e.get("piece") == "skin":
                e["target_vertices"] = int(len(self.skin_rows))
                e["coarse_solve"] = info
            pieces.append(e)
        stats = dict(out.stats, coarse_solve=info)
        return dataclasses.replace(out, target_offsets=self.fine_offsets(out.target_offsets),
                                   pieces=pieces, stats=stats, closest_source_vertex=closest,
                                   closest_distance=dist)


def _proper(tris: np.ndarray) -> np.ndarray:
    """The triangles (t, 3) with three distinct corners."""
    a, b, c = tris.T
    return tris[(a != b) & (b != c) & (a != c)]


def _decimate(skin: FaceMesh, count: int, weld: float):
    """The skin decimated to about ``count`` vertices, its open borders kept: (points (m, 3),
    triangles (t, 3) int64, rep (n,) int64 the coarse vertex every skin vertex was collapsed
    into). Vertices closer than ``weld`` × the face size are welded (the collapses leave a few
    edges of ~1e-7 of the face, two vertices placed at one optimum), no triangle is degenerate
    and no vertex unused."""
    import fast_simplification

    tri = _proper(skin.triangles)
    want = int(min(len(tri) - 1, max(4, round(len(tri) * count / max(skin.n_points, 1)))))
    # writable copies: the binding refuses the mesh's read-only points
    src_pts, src_tri = np.array(skin.points, dtype=np.float64), np.array(tri, dtype=np.int64)
    pts, tris, collapses = fast_simplification.simplify(
        src_pts, src_tri, target_count=want, preserve_border=True, return_collapses=True)
    # the replay numbers the decimated vertices as the decimation does and tells which one
    # each skin vertex became (its positions are not the decimation's: those are kept)
    _, _, rep = fast_simplification.replay_simplification(src_pts, src_tri, collapses)
    pts = np.asarray(pts, dtype=np.float64)
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    rep = np.asarray(rep, dtype=np.int64)
    merge = weld_representatives(pts, weld * skin.face_size)
    tris = _proper(merge[tris])
    area = np.linalg.norm(triangle_normals(pts, tris, normalize=False), axis=1)
    tris = np.unique(tris[area > 0], axis=0)
    used = np.unique(tris)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    rep = remap[merge[rep]]
    if (rep < 0).any():  # a vertex whose coarse vertex lost its triangles: the nearest used one
        miss = rep < 0
        rep[miss] = cKDTree(pts[used]).query(skin.points[miss])[1]
    return pts[used], remap[tris], rep


def _relax(cp: np.ndarray, ct: np.ndarray, skin: FaceMesh, rounds: int,
           step: float = 0.5) -> np.ndarray:
    """(m, 3) the copy's vertices moved ``rounds`` times half way to their neighbours' mean
    along the surface (the normal part of the move dropped) and put back on the fine skin
    (its closest point facing the same way): the collapses leave slivers and fans where the
    fine skin is flat (a subdivided head is flat within each of its first triangles), and a
    solve on those crumpled the lids; open-border vertices stay."""
    if rounds <= 0:
        return cp
    copy = FaceMesh.from_triangles(cp, ct)
    adj = copy.adjacency
    deg = np.asarray(adj.sum(axis=1)).ravel()
    fixed = np.zeros(len(cp), dtype=bool)
    fixed[copy.boundary_edges.ravel()] = True
    ftri = skin.triangles
    tn = triangle_normals(skin.points, ftri)
    tree = cKDTree(skin.points[ftri].mean(axis=1))
    radii = centroid_radii(skin.points, ftri, tree.data)  # prunes the candidates of each round
    p = cp.copy()
    for _ in range(rounds):
        nrm = vertex_normals(p, ct)
        d = (adj @ p) / np.maximum(deg, 1)[:, None] - p
        d -= (d * nrm).sum(1, keepdims=True) * nrm
        q = p + step * d
        q[fixed] = p[fixed]
        on, tri, _ = closest_points_on_mesh(q, nrm, skin.points, ftri, tn, np.inf, 0.5, tree,
                                            radii)
        ok = (tri >= 0) & ~fixed
        new = p.copy()
        new[ok] = on[ok]
        p = _keep_shape(p, new, ct)
    return p


def _keep_shape(old: np.ndarray, new: np.ndarray, ct: np.ndarray) -> np.ndarray:
    """``new`` (m, 3) with the corners of every triangle that a move turned over or shrank
    below a tenth of its area put back where they were in ``old`` (until none does)."""
    a0 = triangle_normals(old, ct, normalize=False)
    area0 = np.linalg.norm(a0, axis=1)
    p = new.copy()
    for _ in range(20):
        a1 = triangle_normals(p, ct, normalize=False)
        bad = ((a1 * a0).sum(1) <= 0.1 * area0 * area0) | (np.linalg.norm(a1, axis=1)
                                                             < 0.1 * area0)
        if not bad.any():
            return p
        back = np.unique(ct[bad])
        p[back] = old[back]
    return old


def _nearest_among(points, rows, rep, cand_of, cp, ct, best_d, best_t, best_p):
    """For ``points[rows]``, the closest point on the triangles of ``cand_of[rep[rows]]`` (a
    csr row of candidate triangles per coarse vertex), written into best_d / best_t / best_p
    where nearer."""
    for lo in range(0, len(rows), 100_000):  # (point, candidate) pairs in bounded batches
        r = rows[lo:lo + 100_000]
        sub = cand_of[rep[r]]
        owner = np.repeat(r, np.diff(sub.indptr))
        cand = sub.indices
        q = points[owner]
        c = closest_on_triangles(q, cp[ct[cand, 0]], cp[ct[cand, 1]], cp[ct[cand, 2]])
        d = np.linalg.norm(c - q, axis=1)
        o = np.lexsort((cand, d, owner))  # per point the nearest, ties to the lower triangle
        first = o[np.r_[True, owner[o][1:] != owner[o][:-1]]]
        better = d[first] < best_d[owner[first]]
        first = first[better]
        best_d[owner[first]] = d[first]
        best_t[owner[first]] = cand[first]
        best_p[owner[first]] = c[first]


def _carry_weights(points: np.ndarray, rep: np.ndarray, cp: np.ndarray, ct: np.ndarray,
                   n_all: int):
    """(k, n_all) csr barycentric weights of every point (k, 3) on its closest coarse
    triangle among those near the coarse vertex ``rep`` (k,) it was collapsed into (touching
    that vertex or its neighbours: the same sheet of skin, never the other lip across a closed
    mouth), and the largest distance. The closest triangle of the whole copy is taken where it
    is one of those (nearly every point); the others are searched among them alone."""
    nc, nt = len(cp), len(ct)
    inc = sp.csr_matrix((np.ones(3 * nt), (ct.ravel(), np.repeat(np.arange(nt), 3))),
                        shape=(nc, nt))
    near = ((inc @ inc.T) @ inc).tocsr()  # triangles touching the one-ring of each vertex
    near.sort_indices()
    best_p, best_t, best_d = closest_points_on_mesh(points, None, cp, ct,
                                                    triangle_normals(cp, ct), np.inf)
    # is the triangle found among those near the point's own coarse vertex?
    keys = rep.astype(np.int64) * nt + best_t
    coo = near.tocoo()
    have = np.isin(keys, coo.row.astype(np.int64) * nt + coo.col)
    off = np.flatnonzero(~have | (best_t < 0))
    best_d[off] = np.inf
    _nearest_among(points, off, rep, near, cp, ct, best_d, best_t, best_p)
    corners = ct[best_t]
    w = barycentric(best_p, cp[corners[:, 0]], cp[corners[:, 1]], cp[corners[:, 2]])
    k = len(points)
    m = sp.csr_matrix((w.ravel(), (np.repeat(np.arange(k), 3), corners.ravel())),
                      shape=(k, n_all))
    m.sum_duplicates()
    return m, float(best_d.max()) if k else 0.0


def coarse_target(target: FaceMesh, markers: np.ndarray, source_skin_vertices: int,
                  tcfg) -> CoarseTarget | None:
    """The coarse face of a dense target, or None when its skin is not dense (module
    docstring). target : FaceMesh (canonical); markers : (k,) its landmark ids (they tell the
    skin, as in the transfer); source_skin_vertices : the source skin's vertex count; tcfg :
    TransferConfig (``dense_from``, ``dense_to``, ``dense_min_vertices``, ``dense_relax``,
    ``weld_tolerance``).
    """
    if tcfg.dense_from <= 0:
        return None
    pieces = split_pieces(target, markers, tcfg.weld_tolerance)
    skin = pieces.skin
    n_skin = skin.n_points
    if n_skin <= max(tcfg.dense_min_vertices, tcfg.dense_from * source_skin_vertices):
        return None
    count = int(max(tcfg.dense_to * source_skin_vertices, 1000))
    if count > 0.5 * n_skin:  # a copy not much smaller than the skin saves nothing
        return None
    try:
        cp, ct, rep = _decimate(skin, count, tcfg.weld_tolerance)
    except (ValueError, RuntimeError, MemoryError) as exc:  # the full solve is always there
        log.warning("%s: the skin (%d vertices) could not be decimated (%s); it is solved at "
                    "its own resolution", target.name, n_skin, exc)
        return None
    cp = _relax(cp, ct, skin, tcfg.dense_relax)
    nc = len(cp)
    piece_fine = (np.concatenate(pieces.others) if pieces.others
                  else np.zeros(0, dtype=np.int64)).astype(np.int64)
    piece_coarse = nc + np.arange(len(piece_fine), dtype=np.int64)
    fine_to_coarse = np.full(target.n_points, -1, dtype=np.int64)
    fine_to_coarse[piece_fine] = piece_coarse
    tris = target.triangles
    keep = fine_to_coarse[tris].min(axis=1) >= 0  # the pieces' triangles, as they are
    piece_tris = fine_to_coarse[tris[keep]]
    points = np.concatenate([cp, target.points[piece_fine]])
    mesh = FaceMesh.from_triangles(points, np.concatenate([ct, piece_tris]), target.name)
    skin_rows = np.flatnonzero(pieces.skin_index >= 0)
    local = pieces.skin_index[skin_rows]
    fine_pts = skin.points[local]
    carry, reach = _carry_weights(fine_pts, rep[local], cp, ct, len(points))
    fine_to_coarse[skin_rows] = rep[local]
    out = CoarseTarget(mesh, fine_to_coarse, skin_rows, carry, piece_fine, piece_coarse, nc,
                       n_skin, reach, fine_pts)
    log.info("%s: the skin (%d vertices, %.0fx the source's) is solved on a copy of %d "
             "vertices and carried back (farthest vertex %.3g from the copy, canonical units)",
             target.name, n_skin, n_skin / max(source_skin_vertices, 1), nc, reach)
    return out
