"""Faces made of several pieces: skin by deformation transfer, rigid pieces by rigid motion.

A face is one mesh whose connected components are its pieces (skin, eyeballs, teeth, tongue,
lashes...; several prims are concatenated into one :class:`FaceMesh` by the caller).

Rules
-----
* **Skin** = every connected component holding at least 10 % of the landmarks (at least one),
  plus components welded to it (vertices coinciding with skin vertices within 1e-6 of the face
  size: split seams). Coincident vertices are merged into one unknown. The skin gets the
  correspondence and the deformation-gradient transfer.
* **Matching**: every other source piece's centroid is carried into the target by the
  correspondence's skin displacement field (inverse-distance weights over the 8 nearest source
  skin vertices); target and source pieces are then paired by a one-to-one assignment
  (Hungarian) on ``distance / target face size + 0.25 |log(size ratio)|``, accepted when the
  distance is below half the larger piece size (plus 1 % of the face size) and the sizes are
  within a factor of 2. A target piece so matched to one of several concentric source pieces
  (centres within 10 % of the larger size, sizes within 1.5×: an eye's sclera and the iris
  layer inside it) takes the outermost one no other target piece took: one surface stands for
  the outside of the layers (:func:`_outer_layers`). **On the skin**: the position rule does
  not pair a target piece with a source piece when at least ``piece_on_skin`` of the target
  piece's vertices have their closest point (source carried by the correspondence) on the
  source's skin and at least four times as many as on that piece (:func:`_on_skin`): it
  grows on the skin (a lash line of a one-mesh face, a nose stuck on a muzzle) and follows it.
  **By name first**: when the caller gives per-vertex part names (a face made of several prims:
  the pipeline passes each prim's leaf name), a piece whose name (case-insensitive) exists on
  both sides is paired only with its namesakes, whatever the distance and size; the position
  rule still decides among several pieces of one name (a Teeth prim holding both jaws). The
  report says ``matched_by: name | position`` per piece.
  **Hair first out**: a piece whose name holds one of ``skin_hair_names`` (lashes, brows,
  beards...) and has no namesake on the source is matched to nothing and follows the skin.
  **Co-moving groups second**: a target piece left unmatched may stand for several source
  pieces that move as one rigid body (one mesh per jaw on the target, a mesh per tooth on the
  source, as ICT has). Source pieces within ``piece_group_gap`` × the face size of each other,
  each rigid and their motions agreeing within ``piece_group_tolerance`` × their joint size in
  every shape, are chained into groups (:func:`comoving_groups`); a group none of whose
  members is matched is one more candidate, by the same position, size and name rules on the
  union (``matched_by: group``), and moves the target piece by the union's rigid motion.
  **Inside a rigid source piece third**: a target piece still unmatched, at most half the size
  of a rigid source piece, whose vertices lie nearest to it (40 % or more; at most 60 % nearest
  to the source skin) within 5 % of the face size (the source carried by the correspondence),
  moves as part of it (``matched_by: inside``; a mesh per tooth on the target, one per jaw on
  the source): its pivots are always carried.
  **Layers last**: a target piece still unmatched whose centre and size are those of a piece
  matched by name or position (within 10 % of the size, 1.5×; an eye's cornea round its
  eyeball, where the source has one piece) takes that match (``matched_by: layer``).
* **rigid**: a matched piece moves, in each shape, by the source piece's best-fit rotation
  (Kabsch) about the source's pivot carried to the target (the point of the rotation axis
  nearest the source piece's centre: an eye's centre, placed at the same spot of the target
  eye; a jaw's hinge, carried by the correspondence), plus the pivot's own motion.
* **rigid+residual**: when the source piece also deforms (Kabsch residual above 2 % of its
  size in some shape: a pupil dilating, a tongue), its non-rigid residual is added, copied from
  the nearest source piece vertex in the piece's own frame (centres matched, sizes normalized).
* **part**: a deforming source piece of which less than ``piece_part_share`` lies near the
  target piece (:func:`part_share`): the target stands for a part of it (MakeHuman's tongue
  for ICT's gums-and-tongue piece, whose upper gums stay still while the rest turns with the
  jaw). The part is the source vertices nearest to the target's (the source piece carried by
  the correspondence); per shape, its dominant rigid motion (fitted again without the points
  that do not follow it) turns the target piece about the part's pivot carried over, plus the
  residual of the nearest point that follows (:func:`move_part`).
* **follow_skin**: every unmatched piece takes the transferred displacement of the target skin,
  interpolated from its 4 nearest skin vertices (inverse-distance weights).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from facedt_usd.config import TransferConfig
from facedt_usd.errors import CorrespondenceError
from facedt_usd.geometry import (
    barycentric,
    closest_points_on_mesh,
    knn,
    local_edge,
    triangle_normals,
    turn_rows,
    vertex_normals,
)
from facedt_usd.job import SubsetName
from facedt_usd.mesh import FaceMesh, sorted_unique, take_rows
from facedt_usd.transfer.correspondence import Correspondence

__all__ = [
    "Pieces", "split_pieces", "match_pieces", "kabsch", "move_piece", "piece_triangles",
    "follow_skin", "static_anchors", "nearest_source_vertex", "source_under",
    "low_motion_guides", "carry", "pivots", "comoving_groups", "part_share", "move_part",
    "rigid_pieces", "piece_fits",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Pieces:
    """A mesh split into skin and other pieces.

    Attributes
    ----------
    skin : FaceMesh
        Welded skin submesh (its own vertex numbering).
    skin_vertices : (k,) int64
        Original vertex of every skin vertex.
    skin_index : (n,) int64
        Skin vertex of every original vertex (-1 when not skin; welded duplicates share one).
    others : list of (p_i,) int64
        Original vertex ids of every other piece (one connected component each), ordered by
        their first vertex.
    """

    skin: FaceMesh
    skin_vertices: np.ndarray
    skin_index: np.ndarray
    others: list = field(default_factory=list)


def weld_representatives(points: np.ndarray, tol: float) -> np.ndarray:
    """(n,) int64: for every point (n, 3), the lowest id of the points joined to it by chains
    of pairs closer than ``tol`` (itself when none is)."""
    n = len(points)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    if not len(pairs):
        return np.arange(n)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    first = np.full(lab.max() + 1, n)
    np.minimum.at(first, lab, np.arange(n))
    return first[lab]


def split_pieces(mesh: FaceMesh, markers: np.ndarray, weld: float = 1e-6) -> Pieces:
    """Split ``mesh`` into its skin (the components carrying the markers) and other pieces.

    mesh : FaceMesh, markers : (k,) int landmark vertex ids (-1 entries ignored), weld :
    vertices closer than this × face size are one (``TransferConfig.weld_tolerance``).
    """
    markers = np.asarray(markers, dtype=np.int64).ravel()
    markers = markers[(markers >= 0) & (markers < mesh.n_points)]
    if len(markers) == 0:
        raise CorrespondenceError("no landmark lies on the mesh; cannot tell its skin",
                                  prim=mesh.name)
    comp = mesh.components
    used = mesh.used_vertices
    ncomp = int(comp.max()) + 1
    counts = np.bincount(comp[markers], minlength=ncomp)
    skin_c = counts >= max(1, int(np.ceil(0.1 * len(markers))))
    if not skin_c.any():
        skin_c[np.argmax(counts)] = True
    # weld duplicates: each used vertex -> lowest-id vertex at the same position
    rep = weld_representatives(mesh.points, weld * mesh.face_size)
    if (rep != np.arange(mesh.n_points)).any():
        # components welded to the skin join it
        changed = True
        while changed:
            skin_v = skin_c[comp]
            rep_skin = np.zeros(mesh.n_points, dtype=bool)
            rep_skin[rep[skin_v]] = True
            touch = np.unique(comp[rep_skin[rep] & ~skin_v])
            changed = len(touch) > 0
            skin_c[touch] = True
    skin_v = skin_c[comp] & used
    reps = sorted_unique(rep[skin_v])
    skin_index = np.full(mesh.n_points, -1, dtype=np.int64)
    local = np.full(mesh.n_points, -1, dtype=np.int64)
    local[reps] = np.arange(len(reps))
    skin_index[skin_v] = local[rep[skin_v]]
    tri = mesh.triangles
    tmask = skin_c[comp[tri[:, 0]]]
    stri = skin_index[tri[tmask]]
    skin = FaceMesh.from_triangles(mesh.points[reps], stri, name=f"{mesh.name}:skin")
    others = [np.flatnonzero((comp == c) & used) for c in range(ncomp) if not skin_c[c]]
    others = [o for o in others if len(o)]
    others.sort(key=lambda o: int(o[0]))
    return Pieces(skin, reps.astype(np.int64), skin_index, others)


def kabsch(rest: np.ndarray, moved: np.ndarray):
    """Best-fit rigid motion ``moved ≈ (rest - c) @ R + c + t`` (row vectors).

    rest : (p, 3), moved : (s, p, 3) or (p, 3)

    Returns R (s, 3, 3), t (s, 3) translation of the centre c = rest.mean(0), residual (s,)
    RMS distance after the fit.
    """
    rest = np.asarray(rest, dtype=np.float64)
    mv = np.asarray(moved, dtype=np.float64)
    single = mv.ndim == 2
    if single:
        mv = mv[None]
    c = rest.mean(0)
    a = rest - c
    cm = mv.mean(1)
    b = mv - cm[:, None]
    h = np.einsum("pi,spj->sij", a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    res = np.sqrt((((a @ r) - b) ** 2).sum(-1).mean(-1))
    t = cm - c
    if single:
        return r[0], t[0], res[0]
    return r, t, res


def _size(p):
    return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0


def _piece_names(pieces: Pieces, labels, pairing: bool = False):
    """(p,) normalized name of every other piece (its first vertex's label), None = unnamed;
    ``pairing``: the names that pair pieces across faces (a face subset's is not one:
    :class:`~facedt_usd.job.SubsetName`)."""
    if labels is None:
        return [None] * len(pieces.others)
    out = []
    for o in pieces.others:
        lab = labels[int(o[0])]
        skip = lab is None or str(lab) == "" or (pairing and isinstance(lab, SubsetName))
        out.append(None if skip else str(lab).strip().lower())
    return out


def piece_fits(points: np.ndarray, others: list, offsets: np.ndarray) -> list:
    """:func:`kabsch` of every piece of ``others`` ((p_i,) vertex ids) through the shapes
    ``offsets`` (s, n, 3): a list of (R (s, 3, 3), t (s, 3), residual (s,))."""
    return [kabsch(points[o], points[o] + offsets[:, o]) for o in others]


def comoving_groups(points: np.ndarray, others: list, offsets: np.ndarray, gap: float,
                    tolerance: float, fits=None) -> list[list[int]]:
    """Groups of pieces that move as one rigid body in every shape.

    points : (n, 3) rest positions, others : list of (p_i,) vertex ids (the pieces), offsets :
    (s, n, 3) the shapes. Two pieces are linked when both are rigid (their best-fit residual,
    :func:`kabsch`, within ``tolerance`` × their size in every shape), some vertex of one lies
    within ``gap`` (absolute) of the other, and their rigid motions agree: at the corners of
    their joint bounding box the two motions differ by at most ``tolerance`` × its diagonal in
    every shape. Groups are the linked chains of two pieces or more. ``fits``: the pieces'
    :func:`piece_fits`, when the caller has them. Returns lists of indices into ``others``
    (each sorted, the groups by their first member).
    """
    if len(offsets) == 0 or len(others) < 2:
        return []
    parent = list(range(len(others)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    fits = piece_fits(points, others, offsets) if fits is None else fits
    rigid = rigid_pieces(points, others, offsets, tolerance, fits)
    lo = np.array([points[o].min(0) for o in others])
    hi = np.array([points[o].max(0) for o in others])
    cen = np.array([points[o].mean(0) for o in others])
    rad = np.array([np.linalg.norm(points[o] - c, axis=1).max() for o, c in zip(others, cen)])
    trees = {}
    bits = np.array([[(k >> d) & 1 for d in range(3)] for k in range(8)], dtype=bool)
    for i in range(len(others)):
        for j in range(i + 1, len(others)):
            if not (rigid[i] and rigid[j]) or \
                    np.linalg.norm(cen[i] - cen[j]) > rad[i] + rad[j] + gap:
                continue
            box_lo, box_hi = np.minimum(lo[i], lo[j]), np.maximum(hi[i], hi[j])
            corners = np.where(bits, box_hi, box_lo)  # (8, 3)
            moved = [np.einsum("ki,sij->skj", corners - cen[k], fits[k][0]) + cen[k]
                     + fits[k][1][:, None] for k in (i, j)]
            if float(np.abs(moved[0] - moved[1]).max()) > tolerance * float(
                    np.linalg.norm(box_hi - box_lo)):
                continue
            a, b = (i, j) if len(others[i]) <= len(others[j]) else (j, i)
            if b not in trees:
                trees[b] = cKDTree(points[others[b]])
            if np.isfinite(trees[b].query(points[others[a]], k=1,
                                          distance_upper_bound=gap)[0]).any():
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(others)):
        groups.setdefault(root(i), []).append(i)
    return sorted((g for g in groups.values() if len(g) > 1), key=lambda g: g[0])


def _assign(tc, tsz, tn, sc, ss, sn, fs, forbid_t, forbid_s, forbid_pair=None):
    """One-to-one assignment of target candidates (centres tc (a, 3), sizes tsz (a,), names tn)
    to source candidates (sc (b, 3), ss (b,), sn): the position, size and name rules of
    :func:`match_pieces`; ``forbid_pair`` (a, b) bool: pairs the position rule may not make
    (:func:`_on_skin`). Returns (a,) index into the source candidates (-1) and (a,) bool
    matched by name."""
    dist = np.linalg.norm(tc[:, None] - sc[None], axis=2)
    ratio = np.log(np.maximum(tsz[:, None], 1e-12) / np.maximum(ss[None], 1e-12))
    cost = dist / fs + 0.25 * np.abs(ratio)
    near = dist <= 0.5 * np.maximum(tsz[:, None], ss[None]) + 0.01 * fs
    ok = near & (np.abs(ratio) < np.log(2))
    if forbid_pair is not None:
        ok &= ~np.asarray(forbid_pair, dtype=bool)
    # names shared by both sides: such pieces pair only with their namesakes (position and size
    # still decide among several pieces of one name, e.g. a Teeth prim with two jaws), and a
    # named pair may be farther apart than the position rule allows
    shared = {n for n in sn if n is not None} & {n for n in tn if n is not None}
    by_name = np.zeros_like(ok)
    for i, a in enumerate(tn):
        for j, b in enumerate(sn):
            if a in shared or b in shared:
                same = a == b
                by_name[i, j] = same
                ok[i, j] = same
    ok[np.asarray(forbid_t, dtype=bool)] = False
    ok[:, np.asarray(forbid_s, dtype=bool)] = False
    cost = np.where(ok, cost, 1e6)
    r, c = linear_sum_assignment(cost)
    out = np.full(len(tc), -1, dtype=np.int64)
    named = np.zeros(len(tc), dtype=bool)
    for i, j in zip(r, c):
        if ok[i, j]:
            out[i] = j
            named[i] = by_name[i, j]
    return out, named


def _carried_pieces(source: FaceMesh, source_pieces: Pieces, corr: Correspondence):
    """(m, 3) every source piece's vertices (``source_pieces.others`` concatenated) carried
    into the target by the correspondence."""
    return carry(source.points[np.concatenate(source_pieces.others)],
                 source_pieces.skin.points, corr.deformed_source)


def _nearest_shares(source: FaceMesh, source_pieces: Pieces, target: FaceMesh,
                    target_pieces: Pieces, corr: Correspondence, carried: np.ndarray):
    """(skin (a,), own (a, b)): with the source skin and every source piece carried into the
    target by the correspondence (``carried``: :func:`_carried_pieces`), the share of each
    target piece's vertices whose closest surface point (not vertex: a low-poly eyeball in a
    dense skin is still nearest where it is) lies on the source's skin, and on each source
    piece."""
    so, to = source_pieces.others, target_pieces.others
    ids = np.concatenate(so)
    n_skin = len(corr.deformed_source)
    # every piece's vertices after the skin's, its triangles renumbered so, in one pass
    pos = np.full(source.n_points, -1, dtype=np.int64)
    pos[ids] = n_skin + np.arange(len(ids))
    owner = np.full(source.n_points, -1, dtype=np.int64)
    owner[ids] = np.repeat(np.arange(len(so)), [len(o) for o in so])
    tri = np.asarray(source.triangles, dtype=np.int64)
    own_t = owner[tri]
    keep = (own_t[:, 0] >= 0) & (own_t == own_t[:, :1]).all(axis=1)
    pts = np.vstack([corr.deformed_source, carried])
    tris = np.vstack([source_pieces.skin.triangles, pos[tri[keep]]])
    label = np.concatenate([np.full(len(source_pieces.skin.triangles), len(so)),
                            own_t[keep, 0]])
    ids = np.concatenate(to)
    normals = np.zeros((len(tris), 3))  # unused: no query normals, no normal test
    _, tri, _ = closest_points_on_mesh(target.points[ids], None, pts, tris, normals, np.inf)
    near = label[np.maximum(tri, 0)]
    counts, start = [], 0
    for o in to:
        counts.append(np.bincount(near[start:start + len(o)], minlength=len(so) + 1) / len(o))
        start += len(o)
    counts = np.array(counts)
    return counts[:, -1], counts[:, :-1]


def _on_skin(shares, share: float, groups=None) -> np.ndarray | None:
    """(a, b) bool: target piece i lies on the source's skin rather than on source piece j (or
    on the members of co-moving group j, ``groups`` given): at least ``share`` of its vertices
    have their closest point on the skin and at least four times as many as on j (``shares``:
    :func:`_nearest_shares`; None: off). Such a piece grows on the skin (lash lines along a
    lid: 83-96 % on the skin, 4-12 % on the eyeball the position rule gave them; a nose stuck
    on a muzzle: 96 % and 0-4 % on an upper tooth), where a piece the source's skin wraps
    tightly still lies on its own piece too (ICT's eyeballs in MakeHuman's closed sockets:
    68-69 % on its skin, 31-32 % on its eyeball), and so does a piece the correspondence
    carries less well (an anime iris on a head turned 30°: 64 % and 19 %)."""
    if shares is None or share <= 0:
        return None
    skin, own = shares
    if groups is not None:
        own = np.stack([own[:, list(g)].sum(axis=1) for g in groups], axis=1)
    return (skin >= share)[:, None] & (skin[:, None] >= 4.0 * own)


def _outer_layers(first: np.ndarray, named: np.ndarray, sc: np.ndarray, ss: np.ndarray,
                  forbid_s) -> np.ndarray:
    """``first`` (a,) (source index per target piece, -1 none) with every target piece matched
    by position to one of several concentric source pieces (centres within 10 % of the larger
    size, sizes within 1.5×: an eye's sclera and its iris layer) moved to the outermost of them
    that no other target piece took: one surface stands for the outside of the layers
    (MakeHuman's one-mesh eyeball for ICT's eyeball and its dilating iris layer inside it), so
    it turns with the eye and does not take the inner layer's dilation. sc (b, 3), ss (b,):
    the source pieces' carried centres and sizes; forbid_s (b,) bool."""
    out = np.asarray(first, dtype=np.int64).copy()
    taken = set(out[out >= 0].tolist())
    for i, j in enumerate(out.tolist()):
        if j < 0 or named[i]:
            continue
        near = np.linalg.norm(sc - sc[j], axis=1) <= 0.1 * np.maximum(ss, ss[j])
        outer = near & (ss > ss[j]) & (ss <= 1.5 * ss[j]) & ~np.asarray(forbid_s, bool)
        outer[list(taken)] = False
        if outer.any():
            k = int(np.flatnonzero(outer)[np.argmax(ss[outer])])
            taken.discard(j)
            taken.add(k)
            out[i] = k
    return out


def rigid_pieces(points: np.ndarray, others: list, offsets: np.ndarray,
                 tolerance: float, fits=None) -> np.ndarray:
    """(k,) bool per piece of ``others``: its best-fit residual (:func:`kabsch`) stays within
    ``tolerance`` × its size in every shape of ``offsets`` (s, n, 3) (what :func:`move_piece`
    calls ``"rigid"``); ``fits``: the pieces' :func:`piece_fits`, when the caller has them."""
    if len(offsets) == 0:
        return np.ones(len(others), dtype=bool)
    fits = piece_fits(points, others, offsets) if fits is None else fits
    return np.array([float(f[2].max()) <= tolerance * max(_size(points[o]), 1e-12)
                     for f, o in zip(fits, others)], dtype=bool)


def _inside_rigid(source: FaceMesh, source_pieces: Pieces, target: FaceMesh,
                  target_pieces: Pieces, corr: Correspondence, left: list, rigid,
                  allowed, carried: np.ndarray) -> dict:
    """{target piece index: source piece index} for target pieces lying inside a rigid source
    piece (``rigid`` (k,) bool): with the source skin and rigid pieces carried into the target
    by the correspondence, at least 40 % of the target piece's vertices are nearest to that
    piece and at most 60 % to the skin (a piece the source's skin holds, as lashes on a lid,
    follows the skin), or at least 20 % and it touches (within 2 % of the face size) a target
    piece found inside the same source piece; within 5 % of the face size of it (median), and
    the target piece at most half its size (a part of it). ``allowed(i, k)``: the name rule of
    :func:`match_pieces`; ``carried``: :func:`_carried_pieces`."""
    so = source_pieces.others
    keep = [j for j in range(len(so)) if rigid[j]]
    if not keep or not left:
        return {}
    start = np.cumsum([0] + [len(o) for o in so])
    pts = np.vstack([corr.deformed_source]
                    + [carried[start[j]:start[j + 1]] for j in keep])
    label = np.concatenate([np.full(len(corr.deformed_source), -1)]
                           + [np.full(len(so[j]), j) for j in keep])
    tree = cKDTree(pts)
    sizes = {j: _size(source.points[so[j]]) for j in keep}
    out, held = {}, {}
    for i in left:
        q = target.points[target_pieces.others[i]]
        d, j = tree.query(q)
        near = label[j]
        vals, counts = np.unique(near[near >= 0], return_counts=True)
        if not len(vals):
            continue
        k = int(vals[np.argmax(counts)])
        if counts.max() >= 0.2 * len(near) and allowed(i, k) and _size(q) <= 0.5 * sizes[k] \
                and float(np.median(d[near == k])) <= 0.05 * target.face_size:
            if counts.max() >= 0.4 * len(near) and (near < 0).mean() <= 0.6:
                out[i] = k
            else:
                held[i] = k
    # a piece the skin holds too (a front incisor behind the lips) that touches a piece found
    # inside the same source piece (its neighbour tooth) is inside it as well
    gap = 0.02 * target.face_size
    trees = {}
    changed = True
    while changed and held:
        changed = False
        for i, k in list(held.items()):
            for m in [m for m, km in out.items() if km == k]:
                if m not in trees:
                    trees[m] = cKDTree(target.points[target_pieces.others[m]])
                d = trees[m].query(target.points[target_pieces.others[i]], k=1,
                                   distance_upper_bound=gap)[0]
                if np.isfinite(d).any():
                    out[i] = held.pop(i)
                    changed = True
                    break
    return out


def match_pieces(source: FaceMesh, source_pieces: Pieces, target: FaceMesh,
                 target_pieces: Pieces, corr: Correspondence, source_labels=None,
                 target_labels=None, exclude=None,
                 groups=None, rigid=None,
                 hair=(), on_skin: float = 0.0) -> tuple[list[tuple[int, ...]], list[str]]:
    """Source pieces matched to every target piece.

    source_labels, target_labels : optional (n,) per-vertex names (the prim a vertex came from
    in a face made of several prims). A piece named on both sides ("LeftEye" and "lefteye")
    is matched only among the other side's pieces of that name; pieces whose name has no
    namesake (or no name) are matched among the rest by position. ``exclude``: optional
    (source flags, target flags) per piece of ``others``: pieces left unmatched (worn ones).
    ``groups``: optional co-moving groups of source pieces (:func:`comoving_groups`), or a
    callable returning them (called only when a target piece is left unmatched): such a piece
    is then matched to a group whose members all are, by the same rules on the union's centre
    and size (a group's name: its members' when they share one).
    ``rigid``: optional callable returning (k,) bool per source piece (rigid in every shape):
    a target piece still unmatched that lies inside a rigid source piece (a tooth of the
    target in the source's one mesh per jaw, an eye's second layer; :func:`_inside_rigid`)
    moves as part of it (``"inside"``; several target pieces may lie in one source piece).
    ``hair``: name parts of pieces that grow on the skin (``TransferConfig.skin_hair_names``):
    a target piece whose name holds one and has no namesake on the source is matched to
    nothing (``how`` ``"hair"``: it follows the skin, as lashes their lid). ``on_skin``
    (``TransferConfig.piece_on_skin``, 0 = off): the position rule does not pair a target piece
    with a source piece it lies on the source's skin beside (:func:`_on_skin`).
    Returns (matches, how): ``matches[i]`` the indices into ``source_pieces.others`` moving
    target piece i (``()`` unmatched, one piece, or a group's members), ``how[i]``
    ``"name"``, ``"position"``, ``"group"``, ``"inside"``, ``"layer"`` (a target piece
    still unmatched sharing the centre and size of a piece matched by name or position, within
    10 % and 1.5×, takes that piece's match: an eye's second layer), ``"hair"`` or ``""``.
    """
    so, to = source_pieces.others, target_pieces.others
    # every name tells hair; prim names alone pair pieces across the faces
    sn_all, tn_all = (_piece_names(source_pieces, source_labels),
                      _piece_names(target_pieces, target_labels))
    sn, tn = (_piece_names(source_pieces, source_labels, pairing=True),
              _piece_names(target_pieces, target_labels, pairing=True))
    if not so or not to:
        return [()] * len(to), [""] * len(to)
    sc = carry(np.array([source.points[o].mean(0) for o in so]), source_pieces.skin.points,
               corr.deformed_source)
    ss = np.array([_size(source.points[o]) for o in so])
    tc = np.array([target.points[o].mean(0) for o in to])
    tsz = np.array([_size(target.points[o]) for o in to])
    fs = target.face_size
    ex_s = np.zeros(len(so), dtype=bool) if exclude is None else np.asarray(exclude[0], bool)
    ex_t = np.zeros(len(to), dtype=bool) if exclude is None else np.asarray(exclude[1], bool)
    names_s = {n for n in sn_all if n is not None}
    # a prim of its own: a piece of the skin's own mesh ("HairyHead") is not told by its name
    skin_names = set() if target_labels is None else {
        str(x).strip().lower() for x in set(np.asarray(target_labels, dtype=object)[
            target_pieces.skin_vertices].tolist()) if x is not None}
    grows = np.array([n is not None and n not in names_s and n not in skin_names
                      and any(h in n for h in hair) for n in tn_all], dtype=bool)
    ex_t = ex_t | grows
    carried = functools.cache(lambda: _carried_pieces(source, source_pieces, corr))
    shares = _nearest_shares(source, source_pieces, target, target_pieces, corr, carried()) \
        if on_skin > 0 else None
    first, named = _assign(tc, tsz, tn, sc, ss, sn, fs, ex_t, ex_s, _on_skin(shares, on_skin))
    first = _outer_layers(first, named, sc, ss, ex_s)
    out = [(int(j),) if j >= 0 else () for j in first]
    how = [("name" if named[i] else "position") if j >= 0 else ("hair" if grows[i] else "")
           for i, j in enumerate(first)]
    used = np.zeros(len(so), dtype=bool)
    used[first[first >= 0]] = True
    left = [i for i in range(len(to)) if first[i] < 0 and not ex_t[i]]
    if callable(groups) and left:
        groups = groups()
    free = [g for g in (groups if left and groups else ()) if not (used[g] | ex_s[g]).any()]
    if free:
        veto = _on_skin(shares, on_skin, free)
        _match_groups(source, source_pieces, corr, so, sn, tc, tsz, tn, fs, free, left, out,
                      how, None if veto is None else veto[left])
    left = [i for i in left if not out[i]]
    if left and rigid is not None:
        flags = np.asarray(rigid(), dtype=bool) & ~ex_s
        shared = {n for n in sn if n is not None} & {n for n in tn if n is not None}

        def allowed(i, k):  # a name both faces use pairs only with its namesakes
            return sn[k] == tn[i] or (sn[k] not in shared and tn[i] not in shared)

        for i, k in _inside_rigid(source, source_pieces, target, target_pieces, corr, left,
                                  flags, allowed, carried()).items():
            out[i], how[i] = (k,), "inside"
    # a layer of a matched piece (an eye's cornea round its eyeball: one centre, one size)
    # moves with it when the source has one piece where the target has two
    for i in [i for i in left if not out[i]]:
        for m in range(len(to)):
            if out[m] and how[m] in ("name", "position") and tn[m] == tn[i] and \
                    np.linalg.norm(tc[i] - tc[m]) <= 0.1 * max(tsz[i], tsz[m]) and \
                    abs(np.log(max(tsz[i], 1e-12) / max(tsz[m], 1e-12))) <= np.log(1.5):
                out[i], how[i] = out[m], "layer"
                break
    return out, how


def _match_groups(source, source_pieces, corr, so, sn, tc, tsz, tn, fs, free, left, out, how,
                  forbid_pair=None):
    """The co-moving groups ``free`` as candidates for the target pieces ``left`` (fills
    ``out`` and ``how`` of :func:`match_pieces`; ``forbid_pair`` (len(left), len(free)) bool:
    :func:`_on_skin`)."""
    gc, gs, gn = [], [], []
    for g in free:
        ids = np.concatenate([so[j] for j in g])
        gc.append(source.points[ids].mean(0))
        gs.append(_size(source.points[ids]))
        names = {sn[j] for j in g}
        gn.append(names.pop() if len(names) == 1 else None)
    gc = carry(np.array(gc), source_pieces.skin.points, corr.deformed_source)
    second, _ = _assign(tc[left], tsz[left], [tn[i] for i in left], gc, np.array(gs), gn, fs,
                        np.zeros(len(left), dtype=bool), np.zeros(len(free), dtype=bool),
                        forbid_pair)
    for i, k in zip(left, second):
        if k >= 0:
            out[i] = tuple(free[k])
            how[i] = "group"


def carry(points: np.ndarray, skin_rest: np.ndarray, fitted: np.ndarray, k: int = 8):
    """(p, 3) source positions carried into the target by the correspondence: each moves by
    the fitted source skin's displacement (fitted (ns, 3) - skin_rest (ns, 3)) at its k nearest
    source skin vertices (inverse-distance weights)."""
    k = min(k, len(skin_rest))
    dd, ii = knn(cKDTree(skin_rest), points, k)
    w = 1.0 / np.maximum(dd.reshape(len(points), k), 1e-12)
    disp = fitted - skin_rest
    return points + (disp[ii.reshape(len(points), k)] * w[:, :, None]).sum(1) / w.sum(
        1, keepdims=True)


def source_under(source_skin: FaceMesh, target_skin: FaceMesh, fitted_source: np.ndarray):
    """Source surface point under every target skin vertex.

    Returns source vertex ids (nt, 3) int64 and barycentric weights (nt, 3) of the closest
    point of each target vertex on the fitted source skin (fitted_source : (ns, 3)) among the
    triangles facing the same way (normals less than 90° apart: at a lip or lid slit, a vertex
    of one lip never lands on the other lip); vertices with no such triangle take the plain
    closest point.
    """
    return _closest_facing(target_skin.points, target_skin.vertex_normals(), fitted_source,
                           source_skin.triangles)


def _closest_facing(query: np.ndarray, query_normals: np.ndarray, points: np.ndarray,
                    triangles: np.ndarray):
    """Closest point of each query (q, 3) on the surface (points (n, 3), triangles (t, 3))
    among the triangles facing the same way as its normal (q, 3) (less than 90° apart), else
    the plain closest point: (q, 3) vertex ids of its triangle and (q, 3) barycentric
    weights."""
    tn = triangle_normals(points, triangles)
    cp, tri, _ = closest_points_on_mesh(query, query_normals, points, triangles, tn, np.inf, 0.0)
    miss = tri < 0
    if miss.any():
        cp2, tri2, _ = closest_points_on_mesh(query[miss], None, points, triangles, tn, np.inf)
        cp[miss], tri[miss] = cp2, tri2
    v = triangles[tri]
    return v, barycentric(cp, *(points[v[:, k]] for k in range(3)))


def nearest_source_vertex(source_skin: FaceMesh, target_skin: FaceMesh,
                          fitted_source: np.ndarray) -> tuple:
    """What :func:`static_anchors` needs of the fitted source whatever the shapes: the fitted
    source's local edge (ns,), every target skin vertex's distance (nt,) to its nearest fitted
    source vertex and that vertex (nt,) int, and the target's local edge (nt,). One search for
    every solver of a target (the skin's and the seal's)."""
    local = local_edge(fitted_source, source_skin.triangles)
    dn, vn = knn(cKDTree(fitted_source), target_skin.points)
    return local, dn, vn, local_edge(target_skin.points, target_skin.triangles)


def static_anchors(source_skin: FaceMesh, target_skin: FaceMesh, pairs: np.ndarray,
                   source_offsets: np.ndarray, tolerance: float,
                   fitted_source: np.ndarray | None = None, under=None,
                   config: TransferConfig | None = None, nearest=None) -> np.ndarray:
    """Target skin vertices the source does not move in any shape.

    source_offsets : (s, ns, 3) skin offsets; tolerance : length below which a vertex is static;
    fitted_source : (ns, 3) source skin fitted onto the target (default: its rest points);
    pairs : (m, 2) triangle map (target triangles without a partner never anchor);
    under : optional :func:`source_under` result; nearest : optional
    :func:`nearest_source_vertex` result of the same fitted source.
    A target vertex qualifies when the source motion interpolated at its closest point on the
    fitted source (barycentric weights of the per-vertex peak offsets) is below the tolerance,
    or, sitting on a source vertex (within ``config.on_vertex`` of its local edge), when that
    vertex is static, or, sitting between source vertices, when a static one is within
    ``config.static_snap`` edges (the larger of the two meshes' local mean edge lengths).
    Returns (a,) int64 target skin vertex ids.
    """
    cfg = config or TransferConfig()
    covered = np.zeros(len(target_skin.triangles), dtype=bool)
    covered[pairs[:, 1]] = True
    bad_v = np.ones(target_skin.n_points, dtype=bool)
    bad_v[target_skin.triangles[covered].ravel()] = False
    fs = source_skin.points if fitted_source is None else fitted_source
    sv, w = under if under is not None else source_under(source_skin, target_skin, fs)
    peak = _peak(source_offsets, source_skin.n_points)
    moving = (w * peak[sv]).sum(1) > tolerance
    # the fit lands vertices a fraction of an edge off, and a still vertex at the border of the
    # moving region would take the motion of the moving source triangle it lands on. So a target
    # vertex sitting on a source vertex (within on_vertex of its edge) is static when that vertex
    # is; one between source vertices (a re-meshed target) is static when a static source vertex
    # is within static_snap edges, an edge being the larger of the two meshes' local edges: a
    # coarser target cannot place the border of the moving region more finely than its own
    # edges (docs/transfer.md has the measurements)
    local, dn, vn, target_local = (nearest if nearest is not None
                                   else nearest_source_vertex(source_skin, target_skin, fs))
    on_vertex = dn < cfg.on_vertex * local[vn]
    moving &= ~(on_vertex & (peak[vn] <= tolerance))
    still = np.flatnonzero(peak <= tolerance)
    if len(still):
        ds, vs = knn(cKDTree(fs[still]), target_skin.points)
        reach = np.maximum(local[still[vs]], target_local)
        moving &= ~(~on_vertex & (ds < cfg.static_snap * reach))
    bad_v |= moving
    return np.flatnonzero(~bad_v & target_skin.used_vertices).astype(np.int64)


def _peak(offsets, n):
    """(n,) largest offset length of every vertex over the shapes."""
    if len(offsets) == 0:
        return np.zeros(n)
    return np.linalg.norm(offsets, axis=-1).max(axis=0)


def low_motion_guides(source_skin: FaceMesh, source_offsets: np.ndarray, under, anchors,
                      limit: float, weight: float = 1.0):
    """Soft guides for target vertices the source barely moves (see TransferSolver ``guides``).

    Every unanchored target vertex whose interpolated source peak motion ``m`` is below
    ``limit`` is pulled towards the source motion under it with weight
    ``weight * (1 - m / limit)²`` (``TransferConfig.guide_limit`` × face size and
    ``guide_weight`` in the pipeline): regions the source hardly moves cannot drift more than the
    source moves them. Returns (ids, source_vertices (h, 3), bary (h, 3), weights (h,)).
    """
    sv, w = under
    m = (w * _peak(source_offsets, source_skin.n_points)[sv]).sum(1)
    sel = m < limit
    sel[np.asarray(anchors, dtype=np.int64)] = False
    ids = np.flatnonzero(sel)
    return ids, sv[ids], w[ids], weight * (1.0 - m[ids] / limit) ** 2


def follow_skin(points_t, skin_t_points, skin_offsets, ids, k=4):
    """(s, len(ids), 3) displacement interpolated from the k nearest target skin vertices.

    points_t : (n, 3) target points, skin_t_points : (k_s, 3) target skin, skin_offsets :
    (s, k_s, 3) transferred skin offsets, ids : (p,) target vertices (of one piece or of
    several: each vertex's motion is its own, so every piece that follows the skin is moved in
    one call).
    """
    k = min(k, len(skin_t_points))
    tree = cKDTree(skin_t_points)
    d, i = knn(tree, points_t[ids], k)
    d, i = d.reshape(len(ids), k), i.reshape(len(ids), k)
    w = 1.0 / np.maximum(d, 1e-12)
    w /= w.sum(1, keepdims=True)
    # one shape at a time, the k skin rows of every vertex gathered as blocks (the same
    # products and sums as the batched expression, without its (s, p, k, 3) temporaries)
    out = np.empty((len(skin_offsets), len(ids), 3))
    for s in range(len(skin_offsets)):
        near = take_rows(skin_offsets[s], i.ravel()).reshape(len(ids), k, 3)
        out[s] = (near * w[:, :, None]).sum(1)
    return out


def pivots(rest: np.ndarray, r: np.ndarray, t: np.ndarray, min_angle: float = 1e-3):
    """(s, 3) pivot of a piece's rigid motion per shape, (s,) bool turned.

    rest : (p, 3), r : (s, 3, 3), t : (s, 3) from :func:`kabsch`. The pivot is the point of the
    rotation axis nearest the piece's centre (where ``(x - c) @ R + c + t`` moves least); a shape
    turning by less than ``min_angle`` radians has its centre as pivot (turned False).
    """
    c = rest.mean(0)
    out = np.tile(c, (len(r), 1))
    turned = np.zeros(len(r), dtype=bool)
    for i in range(len(r)):
        cos = np.clip((np.trace(r[i]) - 1.0) / 2.0, -1.0, 1.0)
        if np.arccos(cos) < min_angle:
            continue
        a = r[i] - np.eye(3)
        # q @ a = -t, least squares, minimum norm (the axis direction is free)
        q = np.linalg.lstsq(a.T, -t[i], rcond=1e-6)[0]
        out[i] = c + q
        turned[i] = True
    return out, turned


def piece_triangles(triangles: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(t', 3) the triangles of ``triangles`` (t, 3) whose three vertices are in ``ids`` (p,),
    renumbered 0..p-1 in the order of ``ids``."""
    ids = np.asarray(ids, dtype=np.int64)
    local = np.full(int(max(triangles.max(), ids.max())) + 1, -1, dtype=np.int64)
    local[ids] = np.arange(len(ids))
    t = local[np.asarray(triangles, dtype=np.int64)]
    return t[(t >= 0).all(axis=1)]


def _residual_at(placed: np.ndarray, resid: np.ndarray, target_rest: np.ndarray,
                 source_triangles, target_triangles) -> np.ndarray:
    """(s, p, 3) the source residual (s, q, 3) at every target piece vertex.

    The same vertex when both pieces have the same triangles (the same mesh: a vertex pair that
    coincides at rest but parts in a shape, as ICT's gums along the closed mouth, keeps its
    own motion); else barycentric on the closest triangle of the source piece placed on the
    target (``placed`` (q, 3)) facing the same way (normals < 90° apart); the nearest placed
    source vertex when there are no triangles."""
    if source_triangles is None or target_triangles is None or not len(source_triangles):
        return resid[:, knn(cKDTree(placed), target_rest)[1]]
    if (len(placed) == len(target_rest) and source_triangles.shape == target_triangles.shape
            and np.array_equal(source_triangles, target_triangles)):
        return resid
    v, w = _closest_facing(target_rest, vertex_normals(target_rest, target_triangles), placed,
                           source_triangles)
    out = np.empty((len(resid), len(v), 3))
    for s in range(len(resid)):  # per shape, the corners' rows gathered as blocks
        out[s] = np.einsum("pk,pkj->pj", w, take_rows(resid[s], v.ravel()).reshape(len(v), 3, 3))
    return out


def part_share(placed: np.ndarray, target_rest: np.ndarray, target_triangles=None) -> float:
    """Share of a source piece (``placed`` (q, 3): carried into the target) lying within a
    tenth of the target piece's size (target_rest (p, 3), its triangles (t, 3) optional) of
    the target piece's surface: ~1 when the target piece is the whole counterpart (an eye for
    an eye), lower when it stands for a part (a tongue for a gums-and-tongue piece)."""
    near = 0.1 * _size(target_rest)
    if target_triangles is not None and len(target_triangles):
        tn = triangle_normals(target_rest, target_triangles)
        d = closest_points_on_mesh(placed, None, target_rest, target_triangles, tn, np.inf)[2]
    else:
        d = cKDTree(target_rest).query(placed)[0]
    return float(np.mean(d <= near)) if len(d) else 1.0


def _trimmed_fit(rest: np.ndarray, moved: np.ndarray, rounds: int = 3):
    """Kabsch of ``rest`` (q, 3) onto ``moved`` (q, 3) on the points that follow its dominant
    rigid motion: refitted ``rounds`` times on the points within 3 × the median distance of
    the last fit. Returns (R (3, 3), t (3,), inliers (q,) bool), in :func:`kabsch`'s form about
    the centre of all of ``rest``: ``moved ≈ (rest - c) @ R + c + t`` on the inliers."""
    keep = np.ones(len(rest), dtype=bool)
    for _ in range(rounds):
        r, t, _ = kabsch(rest[keep], moved[keep])
        c = rest[keep].mean(0)
        err = np.linalg.norm((rest - c) @ r + c + t - moved, axis=1)
        new = err <= max(3.0 * float(np.median(err[keep])), 1e-9 * max(_size(rest), 1e-12))
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    r, t, _ = kabsch(rest[keep], moved[keep])
    shift = rest[keep].mean(0) - rest.mean(0)  # kabsch's t is about the inliers' centre
    return r, t + shift - shift @ r, keep


def move_part(source_rest: np.ndarray, source_offsets: np.ndarray, target_rest: np.ndarray,
              placed: np.ndarray, carry_to_target) -> np.ndarray:
    """(s, p, 3) offsets of a target piece standing for a part of a deforming source piece
    (a tongue for ICT's gums-and-tongue piece, whose upper gums stay while the rest turns with
    the jaw).

    source_rest : (q, 3), source_offsets : (s, q, 3), target_rest : (p, 3); ``placed`` (q, 3)
    the source piece carried into the target by the correspondence, ``carry_to_target`` the
    carry itself. The part is the source vertices nearest to the target piece's vertices
    (placed); per shape its dominant rigid motion (:func:`_trimmed_fit`: the points that do
    not follow it, the upper gums in jawOpen, are left out of the fit) turns the target piece
    about the part's pivot carried over, plus the residual of the nearest point that follows.
    """
    tree = cKDTree(placed)
    nearest = tree.query(target_rest)[1]
    part = np.unique(nearest)
    if len(part) < 4:  # a tiny target piece: its 4 nearest each, enough for a fit
        part = np.unique(tree.query(target_rest, k=min(4, len(placed)))[1])
    rest, pl = source_rest[part], placed[part]
    local = np.searchsorted(part, nearest)
    c, c_t = rest.mean(0), pl.mean(0)
    out = np.empty((len(source_offsets), len(target_rest), 3))
    for k in range(len(source_offsets)):
        moved = rest + source_offsets[k, part]
        r, t, keep = _trimmed_fit(rest, moved)
        piv, turned = pivots(rest, r[None], t[None])
        if turned[0]:  # about the part's pivot carried over, plus the pivot's own motion
            piv_t, tau = carry_to_target(piv)[0], (piv[0] - c) @ r + c + t - piv[0]
        else:  # a translation: the part's centre's
            piv_t, tau = c_t, t
        resid = moved - ((rest - c) @ r + c + t)
        inl = np.flatnonzero(keep)
        src = local if keep.all() else inl[cKDTree(pl[inl]).query(pl[local])[1]]
        out[k] = (target_rest - piv_t) @ r + piv_t + tau - target_rest + resid[src]
    return out


def move_piece(source_rest: np.ndarray, source_offsets: np.ndarray, target_rest: np.ndarray,
               rigid_tolerance: float, carry_to_target=None, source_triangles=None,
               target_triangles=None, part_below: float = 0.0, inside: bool = False):
    """Offsets of a target piece matched to a source piece: the rigid rules.

    source_rest : (q, 3) the source piece, source_offsets : (s, q, 3) its offsets in the
    shapes, target_rest : (p, 3) the target piece; rigid_tolerance : Kabsch residual (relative
    to the piece size) above which the non-rigid residual is added.

    carry_to_target : callable (k, 3) source positions -> (k, 3) target positions (the
    correspondence, :func:`carry`), optional.

    inside : the target piece lies inside the source piece (``match_pieces`` ``"inside"``):
    every pivot is carried by the correspondence, none placed by the centres.
    part_below : a deforming source piece of which less than this share lies near the target
    piece (:func:`part_share`) moves it as a part (:func:`move_part`, rule ``"part"``; needs
    ``carry_to_target``; 0 = never).

    Returns (offsets (s, p, 3), rule ``"rigid"``, ``"rigid+residual"`` or ``"part"``, relative
    residual).
    **rigid**: per shape the source piece's best-fit rotation (Kabsch) about its pivot carried
    to the target, plus the pivot's own motion. The pivot (:func:`pivots`) is the point of the
    rotation axis nearest the source piece's centre: inside the piece (an eye turning about its
    centre) it is placed at the same spot of the target piece (centres matched, sizes
    normalized); outside (a jaw turning about its hinge) it is carried by the correspondence.
    A shape that does not turn moves the target piece's centre as the source centre moves.
    **rigid+residual**: plus the source piece's non-rigid residual (scaled by the size ratio)
    in the piece's own frame (centres matched, sizes normalized), taken where each target
    vertex lies on the source piece (:func:`_residual_at`; ``source_triangles`` /
    ``target_triangles`` (t, 3) piece-local, optional: without them the nearest source vertex).
    """
    rest = source_rest
    r, t, res = kabsch(rest, rest + source_offsets)
    rel = float(res.max()) / max(_size(rest), 1e-12) if len(source_offsets) else 0.0
    pt = target_rest
    if rel > rigid_tolerance and carry_to_target is not None and part_below > 0:
        placed = carry_to_target(rest)
        if part_share(placed, pt, target_triangles) < part_below:
            return move_part(rest, source_offsets, pt, placed, carry_to_target), "part", rel
    ct, cs = pt.mean(0), rest.mean(0)
    ratio = _size(pt) / max(_size(rest), 1e-12)
    piv_s, turned = pivots(rest, r, t)
    # the pivot's own motion in each shape (a hinge: ~0; a pure translation: the centre's)
    tau = np.einsum("si,sij->sj", piv_s - cs, r) + cs + t - piv_s
    piv_t = ct + (piv_s - cs) * ratio
    far = turned & (np.linalg.norm(piv_s - cs, axis=1) > 0.5 * _size(rest))
    if inside:  # the target piece is a part of the source piece: its pivot is carried
        far = turned
    if far.any() and carry_to_target is not None:
        piv_t[far] = carry_to_target(piv_s[far])
    moved = turn_rows(pt[None] - piv_t[:, None], r) + (piv_t + tau)[:, None]
    rule = "rigid"
    if rel > rigid_tolerance:
        # the source piece also deforms (a pupil dilating, a tongue): add its non-rigid
        # residual, copied from the nearest source piece vertex in the piece's own frame
        rule = "rigid+residual"
        fit = turn_rows(rest - cs, r) + cs + t[:, None]
        resid = rest + source_offsets - fit  # (s, p, 3)
        moved = moved + ratio * _residual_at((rest - cs) * ratio + ct, resid, pt,
                                             source_triangles, target_triangles)
    return moved - pt, rule, rel
