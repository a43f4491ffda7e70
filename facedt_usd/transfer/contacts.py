"""Lid and lip contacts that hold whatever the proportions (rows of the transfer, self-checks).

Deformation gradients carry the source's local rotation and stretch, but how far a lid must
travel to meet the other lid depends on the *target's* own opening: a source blink closes the
target's eye only as far as the source's opening. This module adds what the gradients cannot
know.

**Margins.** On each face the eye and inner-lip loops are the boundary loops the landmark
stage's correction uses (:func:`facedt_usd.landmarks.correct.correct_eyes_mouth`: true holes
first, else the rim of the front-visible skin), chosen with the face's own eye (36-41, 42-47)
and inner-lip (60-67) landmarks. A loop is split at its corners (extremes along its width axis)
into an upper and a lower margin.

**Pairs.** ``n`` points at even fractions ``τ`` of the width (away from the corners) are taken
on both margins of the target and, at the same ``τ``, of the source: a pair is an upper point
``U`` and a lower point ``L`` (each on a margin segment, two vertices with weights). ``g`` is the
pair's rest gap along the region's height axis ``h`` (upper minus lower).

**Rows.** For every pair, in every shape, the target's relative motion follows the source's
mapped through the pair's proportions (linear, so sums of shapes are right):

    u(U_t) - u(L_t) = M (d(U_s) - d(L_s)),
    M = α h_t h_sᵀ + σ (w_t w_sᵀ + n_t n_sᵀ),   α = (g_t + δ_t) / (g_s + δ_s)

with ``w``, ``h``, ``n`` the region's width, height and depth axes on each face, ``σ`` the ratio
of the region widths and ``δ = gap_floor × width`` (``TransferConfig.contact_gap_floor_eyes`` /
``_lips``): along the height a source shape that closes a fraction ``f`` of the source's rest gap
closes the same fraction of the target's (the margins meet when the source's meet, whatever the
target's opening); gaps small against ``δ`` (lips that touch at rest) scale with the width
instead. A source shape that closes a pair *past* its rest gap (ICT's blink: the upper margin
ends 4-50 % of the gap below the lower one) makes the target's margins overlap by the same
fraction: real lids close so (MakeHuman's own blink closes these margins by 0.83-1.69, its upper
rim sliding past the lower one), and mapping the source's full closure onto margins that just
meet left MakeHuman's lids open (docs/transfer.md). The lids beyond
each margin (a band up to ``contact_band`` × the width) follow the source's lid at the same
place in 3-D (width fraction; height beyond the margin and depth in front of it, both /
width; without the depth a lid vertex followed the lashes welded in front of it), relative to
the facing margin at its width fraction (as the pairs: a motion both lids share is not scaled
by ``α``), through the same map, so the whole lid travels, not only its rim. The bands hold the
front-visible skin and, for the eyes, the hidden skin near the margin along the surface (the
lids' back behind the eyeball, ``TransferConfig.contact_band_hidden``). The rows are soft
(weight ``TransferConfig.contact_weight`` × the mean diagonal), the same for every shape: one
factorization per target, per-shape right-hand sides.

**Absolute rows.** Where a target eye opens much more than the source's (median ``α`` beyond
``TransferConfig.contact_absolute_from``), the pair rows fix how far the margins close
but not where they meet: the gradients leave the extra travel to the lids' stiffness, and an
anime eye 2.5× the source's opening closed along a jagged line. There each margin point also
follows the source's point at its width fraction, absolutely, through the same ``M``:
``u(U_t) = M d(U_s)``, ``u(L_t) = M d(L_s)``, so the target splits a blink between its lids as
the source does and the meeting line is as smooth as the source's. A motion both lids share
is then scaled by ``α`` along the height too (the eye region is that much taller). The weight
ramps from 0 at ``contact_absolute_from`` to ``contact_absolute`` at ``contact_absolute_full``
(log of ``α``); the lips get none (the seal holds them).

**Checks.** :func:`closure_checks` measures, per shape, each region's closure (fraction of the
rest gap closed along the height, mean over the pairs; 1 = margins meet), the source's, and the
deepest crossing (upper margin below the lower, i.e. the overlap of the margins along the
height, beyond each pair's own crossing at rest) on both the target result and the source: both
rigs' blinks overlap by design, so a crossing warns only where the source's does not. A shape
that closes the source's lids or lips warns when the target's margins were not found.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from facedt_usd.mesh import FaceMesh

__all__ = ["REGIONS", "Margins", "ContactRows", "face_window", "find_margins", "lid_path",
           "skin_visibility", "seen_open", "contact_rows", "closure_checks", "region_closure"]

log = logging.getLogger(__name__)

#: report name -> (landmark-correction region, its landmarks)
REGIONS = {"eye_right": ("eye_right", tuple(range(36, 42))),
           "eye_left": ("eye_left", tuple(range(42, 48))),
           "lips": ("mouth", tuple(range(60, 68)))}


@dataclass(frozen=True, eq=False)
class Margins:
    """Upper/lower margin points of one region of one face (skin numbering).

    upper, lower : (k, 2) int64 vertex ids of the segment each point lies on, with weights
    upper_w, lower_w : (k, 2) float64; tau : (k,) fractions of the width; rest_gap : (k,) rest
    gap along ``height``; width, height, depth : (3,) unit axes; size : width of the region
    (corner to corner along ``width``); loop : (m,) the loop; centre : (3,) its centroid;
    upper_arc, lower_arc : (a,) loop vertices of each margin from the low corner to the high
    one; band : {"upper" | "lower": (ids (b,), tau (b,), eta (b,), zeta (b,))} skin vertices of
    the lids (lips) beyond each margin with their width fraction, height beyond the margin /
    size (negative for the skin on the opening's side: the lid's back, a rim hanging in front
    of the loop) and depth in front of the margin / size; kind : ``"loop"`` (a boundary or
    visible-rim loop of the correction) or ``"landmarks"`` (lids without an opening: the skin's
    edge path through the six lid landmarks, :func:`lid_path`); open_gap : (k,) the part of
    ``rest_gap`` seen open from the front (:func:`seen_open`; the lips only, else None): lips
    that touch in front of a loop lying behind them read 0.
    """

    upper: np.ndarray
    upper_w: np.ndarray
    lower: np.ndarray
    lower_w: np.ndarray
    tau: np.ndarray
    rest_gap: np.ndarray
    width: np.ndarray
    height: np.ndarray
    depth: np.ndarray
    size: float
    loop: np.ndarray
    centre: np.ndarray = None
    upper_arc: np.ndarray = None
    lower_arc: np.ndarray = None
    band: dict = None
    kind: str = "loop"
    open_gap: np.ndarray = None

    @property
    def seen_gap(self) -> np.ndarray:
        """(k,) the rest gap seen from the front: ``open_gap`` where measured, else
        ``rest_gap``."""
        return self.rest_gap if self.open_gap is None else self.open_gap

    def relative(self, offsets: np.ndarray) -> np.ndarray:
        """(..., k, 3) motion of the upper points minus the lower ones for offsets (..., n, 3)."""
        o = np.asarray(offsets, dtype=np.float64)
        up = (o[..., self.upper, :] * self.upper_w[..., None]).sum(-2)
        lo = (o[..., self.lower, :] * self.lower_w[..., None]).sum(-2)
        return up - lo

    def operator(self, n: int) -> sp.csr_matrix:
        """(k, n) sparse: ``(op @ x)[i]`` = upper point i minus lower point i of x (n, ...)."""
        k = len(self.tau)
        rows = np.repeat(np.arange(k), 4)
        cols = np.c_[self.upper, self.lower].ravel()
        vals = np.c_[self.upper_w, -self.lower_w].ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(k, n))


def _loops(skin: FaceMesh, ids68: np.ndarray, visible) -> dict:
    """Region name -> loop (m,) int64 found with the face's landmarks (correction's rules)."""
    from facedt_usd.landmarks.correct import correct_eyes_mouth

    names = tuple(r for r, _ in REGIONS.values())
    return correct_eyes_mouth(skin, skin.points, ids68, visible=visible, regions=names).loops


def skin_visibility(mesh: FaceMesh, skin_vertices: np.ndarray, occluders: np.ndarray,
                    face_points: np.ndarray | None = None, window: float = 0.0):
    """(k,) bool: skin vertex seen from the front (+Z) with the closed pieces in place.

    mesh : the whole face (canonical); skin_vertices : (k,) its skin's vertex ids;
    occluders : (t,) bool triangles drawn (the skin and the pieces that close on themselves:
    eyeballs and teeth hide the socket and the mouth bag behind the lid and lip lines, open
    shells such as eyelashes or tear films are left out so they do not hide the margins).
    face_points : (m, 3) the face's landmark points, window : float. The render frames the
    whole drawn mesh unless it is more than ``window`` × the landmarks' extent across (a head
    on a body): then a square of that size centred on the landmarks, so the pixels, and with
    them the depth test's slack, keep a head's scale (:func:`face_window`).
    """
    from facedt_usd.landmarks.correct import vertex_visibility
    from facedt_usd.raster import render

    tris = mesh.triangles[occluders]
    bounds = face_window(mesh.points[np.unique(tris)], face_points, window)
    raster = render(mesh.points, tris, bounds=bounds)
    return vertex_visibility(raster, mesh.points)[skin_vertices]


def face_window(drawn: np.ndarray, face_points: np.ndarray | None, window: float):
    """((xmin, ymin), (xmax, ymax)) canonical window of ``window`` × the landmarks' extent
    (the larger of width and height) centred on them, or None (frame the drawn points) when
    the drawn points (n, 3) span no more than that, ``window`` is 0 or there are fewer than
    two landmark points (m, 3)."""
    if face_points is None or window <= 0 or len(face_points) < 2 or len(drawn) == 0:
        return None
    f = np.asarray(face_points, dtype=np.float64)[:, :2]
    size = float(np.ptp(f, axis=0).max()) * float(window)
    if size <= 0 or float(np.ptp(np.asarray(drawn)[:, :2], axis=0).max()) <= size:
        return None
    c = (f.min(axis=0) + f.max(axis=0)) / 2.0
    return (tuple(c - size / 2.0), tuple(c + size / 2.0))


def _axes(q: np.ndarray):
    """Centre (3,), width axis (+X), height axis (+Y), depth axis of a closed loop (m, 3).

    The width is the loop's principal axis as a curve (its edges weighted by their length, so
    an unevenly tessellated loop does not tilt it); the height is the direction across the
    width in the image plane (the front view's XY plane): a margin pair's gap and its closing
    are what a front view shows. The loop's own minor axis, used before for the lids, leans
    into the depth wherever the loop does: a jaw dropped at rest puts the lower lip's margin
    behind the upper one (37° on MakeHuman with half its jawOpen at rest), and a narrow eye's
    loop wraps round the eyeball (a half-shut neutral: MakeHuman's blink 0.40 of its rig's at
    its pairs along that axis, 0.70 in the image plane), and where it leaned moved with the few
    rim vertices the front view gains or loses when a face is turned (the same head turned
    15°-25°: 0.74-0.79 per eye against 0.77-0.78; docs/transfer.md "The lids' height").
    """
    a, b = q, np.roll(q, -1, axis=0)
    mid = 0.5 * (a + b)
    ln = np.linalg.norm(b - a, axis=1)
    wts = ln / max(ln.sum(), 1e-300)
    mu = (mid * wts[:, None]).sum(0)
    e = b - a
    cov = ((mid - mu).T * wts) @ (mid - mu) + (e.T * wts) @ e / 12.0
    _, vec = np.linalg.eigh(cov)
    w = vec[:, 2] * (1.0 if vec[0, 2] >= 0 else -1.0)
    h = np.cross([0.0, 0.0, 1.0], w)  # in the image plane, across the width
    if not np.linalg.norm(h) > 1e-9:  # a loop whose width runs along the view: its own axis
        e2, e3 = vec[:, 1], vec[:, 0]
        h = e2 if abs(e2[2]) <= abs(e3[2]) else e3
    h = h - (h @ w) * w
    h = h / max(np.linalg.norm(h), 1e-300)
    h = h * (1.0 if h[1] >= 0 else -1.0)
    return mu, w, h, np.cross(w, h)


def _arc_points(q, s_norm, path, taus):
    """Points of the polyline ``path`` (loop positions, low corner to high corner) at width
    fractions ``taus``: (k, 2) loop positions and (k, 2) weights (first crossing segment)."""
    t = s_norm[path]
    pos = np.zeros((len(taus), 2), dtype=np.int64)
    wts = np.zeros((len(taus), 2))
    for i, tau in enumerate(taus):
        seg = np.flatnonzero((np.minimum(t[:-1], t[1:]) <= tau) & (np.maximum(t[:-1], t[1:])
                                                                      >= tau))
        if len(seg) == 0:
            j = int(np.argmin(np.abs(t - tau)))
            pos[i], wts[i] = [path[j], path[j]], [1.0, 0.0]
            continue
        j = int(seg[0])
        dt = t[j + 1] - t[j]
        a = 0.0 if abs(dt) < 1e-12 else (tau - t[j]) / dt
        pos[i], wts[i] = [path[j], path[j + 1]], [1.0 - a, a]
    return pos, wts


def _side_heights(adjacency, visible, loop, arcs, hh_of):
    """Mean height of the skin just beyond each arc (its off-loop neighbours, visible ones when
    known), or None when an arc has none: the upper lid (lip) lies above its margin even where
    the two margins touch at rest and their own heights cannot tell them apart."""
    on = np.zeros(adjacency.shape[0], dtype=bool)
    on[loop] = True
    out = []
    for arc in arcs:
        nb = np.unique(adjacency[loop[np.asarray(arc)]].indices)
        nb = nb[~on[nb]]
        if visible is not None:
            nb = nb[np.asarray(visible, dtype=bool)[nb]]
        if len(nb) == 0:
            return None
        out.append(float(hh_of(nb).mean()))
    return out


def _margins(points: np.ndarray, loop: np.ndarray, n_pairs: int, inset: float,
             adjacency=None, visible=None):
    """Margins of one loop, or None when it does not split into two arcs. With the skin's
    ``adjacency`` the upper arc is the one whose neighbours beyond the loop lie higher (lips
    that touch at rest), else the higher arc; the axes: :func:`_axes`."""
    q = points[loop]
    mu, w, h, d = _axes(q)
    s = (q - mu) @ w
    lo, hi = int(np.argmin(s)), int(np.argmax(s))
    size = float(s[hi] - s[lo])
    m = len(loop)
    arc1 = [(lo + k) % m for k in range(0, (hi - lo) % m + 1)]
    arc2 = [(hi + k) % m for k in range(0, (lo - hi) % m + 1)]
    if len(arc1) < 3 or len(arc2) < 3 or not size > 0:
        return None
    hh = (q - mu) @ h
    arc2 = arc2[::-1]  # both from the low corner to the high corner
    side = None if adjacency is None else _side_heights(
        adjacency, visible, loop, (arc1[1:-1], arc2[1:-1]), lambda v: (points[v] - mu) @ h)
    high = side if side is not None else [hh[arc1].mean(), hh[arc2].mean()]
    upper, lower = (arc1, arc2) if high[0] >= high[1] else (arc2, arc1)
    s_norm = (s - s[lo]) / size
    taus = np.linspace(inset, 1.0 - inset, n_pairs)
    up, uw = _arc_points(q, s_norm, np.asarray(upper), taus)
    dn, dw = _arc_points(q, s_norm, np.asarray(lower), taus)
    pu = (q[up] * uw[..., None]).sum(1)
    pl = (q[dn] * dw[..., None]).sum(1)
    gap = (pu - pl) @ h
    return Margins(loop[up], uw, loop[dn], dw, taus, gap, w, h, d, size, loop, mu,
                   loop[np.asarray(upper)], loop[np.asarray(lower)])


def seen_open(skin: FaceMesh, mg: Margins, cover: float = 0.02, samples: int = 16):
    """(k,) the part of each pair's rest gap seen open from the front (+Z).

    Each pair's segment from its upper to its lower point is sampled at ``samples`` points; a
    sample is covered when the skin lies in front of it by more than ``cover`` × the region's
    width along the view (a ray cast through the skin's triangles). The pair's open gap is its
    rest gap × the uncovered share. A mouth hole cut at the back of the lips (the rim where a
    mouth bag begins, several millimetres behind lips that touch) reads 0; lips apart at rest,
    their loop on the edges the camera sees, keep their rest gap. Negative rest gaps (pairs
    that cross at rest) are kept as they are.
    """
    pts = skin.points
    up = (pts[mg.upper] * mg.upper_w[..., None]).sum(1)
    lo = (pts[mg.lower] * mg.lower_w[..., None]).sum(1)
    t = (np.arange(samples) + 0.5) / samples
    q = (up[:, None] + t[None, :, None] * (lo - up)[:, None]).reshape(-1, 3)  # (k*s, 3)
    gap = np.asarray(mg.rest_gap, dtype=np.float64)
    if not len(q) or not (gap > 0).any():
        return gap.copy()
    tris = skin.triangles
    tp = pts[tris]  # (t, 3, 3)
    box_lo, box_hi = q[:, :2].min(0), q[:, :2].max(0)
    near = np.all((tp[:, :, :2].max(1) >= box_lo) & (tp[:, :, :2].min(1) <= box_hi), axis=1)
    tp = tp[near]
    covered = np.zeros(len(q), dtype=bool)
    if len(tp):
        a, b, c = tp[:, 0], tp[:, 1], tp[:, 2]
        v0, v1 = (b - a)[:, :2], (c - a)[:, :2]
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        ok = np.abs(den) > 1e-18
        a, v0, v1, den = a[ok], v0[ok], v1[ok], den[ok]
        za, zb, zc = a[:, 2], b[ok][:, 2], c[ok][:, 2]
        tol = float(cover) * mg.size
        for start in range(0, len(q), 64):  # (64, t) at a time
            p = q[start:start + 64]
            d = p[:, None, :2] - a[None, :, :2]
            wb = (d[..., 0] * v1[:, 1] - d[..., 1] * v1[:, 0]) / den
            wc = (v0[:, 0] * d[..., 1] - v0[:, 1] * d[..., 0]) / den
            inside = (wb >= 0) & (wc >= 0) & (wb + wc <= 1)
            z = za + wb * (zb - za) + wc * (zc - za)
            front = inside & (z > p[:, None, 2] + tol)
            covered[start:start + 64] = front.any(axis=1)
    share = 1.0 - covered.reshape(len(gap), samples).mean(axis=1)
    return np.where(gap > 0, gap * share, gap)


def _edge_graph(skin: FaceMesh) -> sp.csr_matrix:
    """(n, n) csr: the skin's edges weighted by their length."""
    a = skin.adjacency.tocoo()
    ln = np.linalg.norm(skin.points[a.row] - skin.points[a.col], axis=1)
    return sp.csr_matrix((np.maximum(ln, 1e-300), (a.row, a.col)), shape=a.shape)


def _surface_distance(graph: sp.csr_matrix, arc: np.ndarray, limit: float) -> np.ndarray:
    """(n,) distance from the vertices of ``arc`` along the edges of ``graph``
    (:func:`_edge_graph`; inf beyond ``limit``)."""
    from scipy.sparse.csgraph import dijkstra

    return np.asarray(dijkstra(graph, directed=False, indices=np.asarray(arc), limit=limit,
                               min_only=True))


def _with_band(skin: FaceMesh, mg: Margins, visible, extent: float,
               hidden: float = 0.0, graph: sp.csr_matrix | None = None) -> Margins:
    """The margins with the lid (lip) band: visible vertices within ``extent`` × width beyond
    each margin (along the height) and between the corners; with ``hidden`` > 0 also the
    hidden ones (the lid's back, behind the eyeball) within ``hidden`` × width of the margin
    along the skin and nearer to it than to the other margin."""
    points = skin.points
    q = points - mg.centre
    # width fractions relative to the corners, as the pairs use them
    lo_s = float(((points[mg.upper_arc[0]] - mg.centre) @ mg.width))
    t = (q @ mg.width - lo_s) / mg.size
    hgt = q @ mg.height
    dep = q @ mg.depth
    inside = (t > 0.02) & (t < 0.98) & (np.abs(dep) < extent * mg.size)
    seen = np.ones(len(points), dtype=bool) if visible is None else np.asarray(visible, bool)
    edges, fronts = {}, {}
    for side, arc in (("upper", mg.upper_arc), ("lower", mg.lower_arc)):
        qa = points[arc] - mg.centre
        ta = (qa @ mg.width - lo_s) / mg.size
        o = np.argsort(ta, kind="stable")
        edges[side] = np.interp(t, ta[o], (qa @ mg.height)[o])
        fronts[side] = np.interp(t, ta[o], (qa @ mg.depth)[o])
    back = {"upper": np.zeros(len(points), dtype=bool), "lower": np.zeros(len(points), bool)}
    if hidden > 0 and visible is not None:
        graph = _edge_graph(skin) if graph is None else graph
        du = _surface_distance(graph, mg.upper_arc, hidden * mg.size)
        dl = _surface_distance(graph, mg.lower_arc, hidden * mg.size)
        off_loop = np.ones(len(points), dtype=bool)
        off_loop[mg.loop] = False
        # the lid's back: skin behind the margin near it along the skin, hidden by an eyeball
        # or, where no eyeball hides it (an open eye-white shell), seen through the opening
        inner_u = hgt <= edges["upper"]  # on the opening's side of the upper margin
        inner_l = hgt >= edges["lower"]
        back["upper"] = (~seen | inner_u) & off_loop & np.isfinite(du) & (du < dl)
        back["lower"] = (~seen | inner_l) & off_loop & np.isfinite(dl) & (dl <= du)
    band = {}
    for side, sign in (("upper", 1.0), ("lower", -1.0)):
        eta = sign * (hgt - edges[side]) / mg.size
        zeta = (dep - fronts[side]) / mg.size
        # the back is chosen by its distance along the skin: it may hang below the rim's line
        sel = np.flatnonzero(inside & ((seen & (eta > 0) & (eta <= extent)) | back[side]))
        # eta < 0: skin on the opening's side of the margin (the lid's back, a rim hanging in
        # front of the loop), by that much of the width
        band[side] = (sel.astype(np.int64), t[sel], eta[sel], zeta[sel])
    return replace(mg, band=band)


def _crease_graph(skin: FaceMesh, pull: float) -> sp.csr_matrix:
    """(n, n) csr: the skin's edges weighted by their length / (1 + ``pull`` x valley), valley
    in [0, 1] the edge's concave bend (1 at 90° or more, 0 where flat or convex; the first
    two triangles of an edge decide it): shortest paths follow the creases, where lids meet
    the eye's surface."""
    from facedt_usd.mesh import triangle_normals

    tri, p = skin.triangles, skin.points
    # the directed triangle edges in FaceMesh.edge_ids order, their owner and far corner
    a = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]])
    b = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]])
    far = np.concatenate([tri[:, 2], tri[:, 0], tri[:, 1]])
    owner = np.tile(np.arange(len(tri)), 3)
    eid = skin.edge_ids
    order = np.argsort(eid, kind="stable")
    ordered = eid[order]
    first = order[np.r_[True, ordered[1:] != ordered[:-1]]]  # one directed edge per edge
    pair = np.flatnonzero(ordered[1:] == ordered[:-1])
    pair = pair[np.r_[True, ordered[pair[1:]] != ordered[pair[:-1]]]] if len(pair) else pair
    i, j = order[pair], order[pair + 1]  # an edge's first two triangles
    nrm = triangle_normals(p, tri)
    cos = np.clip((nrm[owner[i]] * nrm[owner[j]]).sum(1), -1.0, 1.0)
    # concave: the second triangle's far corner lies in front of the first one's plane
    side = ((p[far[j]] - p[a[i]]) * nrm[owner[i]]).sum(1)
    valley = np.zeros(int(eid.max()) + 1 if len(eid) else 0)
    valley[eid[i]] = np.where(side > 0, np.clip(1.0 - cos, 0.0, 1.0), 0.0)
    u, v = a[first], b[first]
    w = np.maximum(np.linalg.norm(p[u] - p[v], axis=1) / (1.0 + pull * valley[eid[first]]),
                   1e-300)
    return sp.csr_matrix((np.r_[w, w], (np.r_[u, v], np.r_[v, u])),
                         shape=(skin.n_points, skin.n_points))


def _without_spurs(cycle: list) -> list:
    """The closed vertex path ``cycle`` without its spurs (``x, y, x``: a corner landmark
    lifted a vertex beyond where the upper and lower paths part)."""
    out = []
    for v in cycle:
        if len(out) >= 2 and out[-2] == v:
            out.pop()
        else:
            out.append(v)
    while len(out) >= 3:
        if out[0] == out[-1]:
            out.pop()
        elif out[1] == out[-1]:
            out = out[1:-1]
        else:
            break
    return out


def lid_path(skin: FaceMesh, ids: np.ndarray, graph: sp.csr_matrix | None = None):
    """(m,) int64 closed vertex path through a lid's six landmarks (``ids`` (6,) skin vertex
    ids in iBUG order: corner, upper, upper, corner, lower, lower) along the skin's shortest
    edge paths (spurs trimmed), or None: a landmark missing or repeated, a path that meets
    itself or touches the skin's boundary (a mesh with an opening there has a loop of its
    own), or landmarks not connected within twice the corner-to-corner distance.

    The margins of lids that have no opening (a scan whose eyeballs are fused to the lids):
    the upper and lower lid meet the eye's surface along the detected lid lines.
    """
    from scipy.sparse.csgraph import dijkstra

    ids = np.asarray(ids, dtype=np.int64)
    if ids.shape != (6,) or (ids < 0).any() or len(np.unique(ids)) < 6:
        return None
    graph = _edge_graph(skin) if graph is None else graph
    reach = 2.0 * float(np.linalg.norm(skin.points[ids[0]] - skin.points[ids[3]]))
    if not reach > 0:
        return None
    _, pred = dijkstra(graph, directed=False, indices=ids, return_predecessors=True,
                       limit=reach)
    loop = []
    for k in range(6):
        a, b = int(ids[k]), int(ids[(k + 1) % 6])
        path = [b]
        while path[-1] != a:
            nxt = int(pred[k, path[-1]])
            if nxt < 0:
                return None
            path.append(nxt)
        loop.extend(path[::-1][:-1])
    loop = np.asarray(_without_spurs(loop), dtype=np.int64)
    if len(np.unique(loop)) != len(loop) or len(loop) < 6:
        return None
    rim = np.zeros(skin.n_points, dtype=bool)
    rim[skin.boundary_edges.ravel()] = True
    if rim[loop].any():
        return None
    return loop


def find_margins(skin: FaceMesh, landmarks: np.ndarray, n_pairs: int = 16,
                 inset: float = 0.1, visible: np.ndarray | None = None,
                 band: float = 0.3, hidden: float = 0.0, lid_paths: bool = True,
                 crease: float = 0.0, lip_cover: float = 0.02) -> dict:
    """Region name (``eye_left``, ``eye_right``, ``lips``) -> :class:`Margins`, for the regions
    whose loop the face's landmarks find.

    skin : the face's skin in the canonical frame (front = +Z, up = +Y); landmarks : (68,) int
    skin vertex ids (-1 = none); n_pairs pairs at width fractions ``inset .. 1 - inset``;
    visible : (n,) bool front-visible skin vertices (:func:`skin_visibility`), whose rims are
    candidate loops besides the true holes; band : extent of the lid bands beyond each
    margin (× the region's width); hidden : the lid bands (eyes only) also take the hidden
    skin (the lids' back, behind the eyeball) within this distance of the margin along the
    skin (× the width; 0: visible vertices only); lid_paths : an eye with no loop (lids
    without an opening) takes the edge path through its six landmarks (:func:`lid_path`,
    ``kind == "landmarks"``); crease : how much the path prefers concave edges (the crease
    where a lid meets the eye's surface; :func:`_crease_graph`, 0 = edge lengths alone);
    lip_cover : how far in front of the lips' loop (× the mouth width) skin hides their gap
    (:func:`seen_open`).
    """
    ids = np.asarray(landmarks, dtype=np.int64)
    if ids.shape != (68,):
        return {}
    loops = _loops(skin, ids, visible)
    graph = _edge_graph(skin) if hidden > 0 and visible is not None else None
    paths = None
    out = {}
    for name, (region, marks) in REGIONS.items():
        loop, adjacency, kind = loops.get(region), skin.adjacency, "loop"
        if loop is None and lid_paths and name != "lips":
            if paths is None:
                paths = _crease_graph(skin, crease) if crease > 0 else _edge_graph(skin)
            loop = lid_path(skin, ids[list(marks)], paths)
            # a path on the surface has skin on both sides: its arcs' own heights tell the
            # upper margin from the lower
            adjacency, kind = None, "landmarks"
        if loop is None:
            continue
        mg = _margins(skin.points, np.asarray(loop, dtype=np.int64), n_pairs, inset,
                      adjacency, visible)
        if mg is None:
            continue
        if name == "lips":
            mg = replace(mg, open_gap=seen_open(skin, mg, lip_cover))
        if kind != "loop":
            mg = replace(mg, kind=kind)
            log.info("%s: %s has no lid opening: its margins are the skin's path through its "
                     "landmarks", skin.name, name)
        # a path's opening side is the eye's own surface, not a lid's back: no hidden band
        out[name] = _with_band(skin, mg, visible, band,
                               0.0 if name == "lips" or kind != "loop" else hidden, graph)
    return out


@dataclass(frozen=True, eq=False)
class ContactRows:
    """The fixed contact rows of one target (see the module docstring).

    target : (r, nt) csr target operator (upper minus lower point); source : (r, ns) csr source
    operator; maps : (r, 3, 3) ``M`` of every row; regions : {name: slice of the rows}.
    """

    target: sp.csr_matrix
    source: sp.csr_matrix
    maps: np.ndarray
    regions: dict

    def __len__(self):
        return self.target.shape[0]

    def want(self, source_offsets: np.ndarray) -> np.ndarray:
        """(c, r, 3) wanted target relative motions for source offsets (c, ns, 3)."""
        d = np.asarray(source_offsets, dtype=np.float64)
        c, ns = d.shape[:2]
        rel = (self.source @ d.transpose(1, 0, 2).reshape(ns, c * 3)).reshape(-1, c, 3)
        return np.einsum("rij,rcj->cri", self.maps, rel)


def _floor(name: str, floors) -> float:
    return floors[1] if name == "lips" else floors[0]


def _gap_ratio(s: Margins, t: Margins, floor: float) -> np.ndarray:
    """(k,) ``α`` of every pair: the target's rest gap over the source's, both + ``floor`` ×
    their width."""
    return (np.maximum(t.rest_gap, 0) + floor * t.size) / (
        np.maximum(s.rest_gap, 0) + floor * s.size)


def _opposite(m: Margins, side: str, tau: np.ndarray):
    """(b, 4) vertex ids and weights of the point of the margin facing ``side`` at width
    fractions ``tau`` (b,): linear between its pair points, the end pairs beyond them."""
    ids, w = (m.lower, m.lower_w) if side == "upper" else (m.upper, m.upper_w)
    k = len(m.tau)
    i = np.clip(np.searchsorted(m.tau, tau) - 1, 0, k - 2)
    a = np.clip((tau - m.tau[i]) / np.maximum(m.tau[i + 1] - m.tau[i], 1e-12), 0.0, 1.0)
    return (np.c_[ids[i], ids[i + 1]],
            np.c_[w[i] * (1.0 - a)[:, None], w[i + 1] * a[:, None]])


def _into_opening(m: Margins, tau: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """(b,) band heights for matching: beyond the margin as they are (/ width), on the
    opening's side (eta < 0) as the fraction of the pair gap at their width fraction."""
    gap = np.maximum(np.interp(tau, m.tau, m.rest_gap), 1e-12 * m.size)
    return np.where(eta < 0, eta * m.size / gap, eta)


def _band_rows(s: Margins, t: Margins, alpha, m_w, ns, nt, weight, k=4):
    """Rows holding every target band vertex, relative to the facing margin at its width
    fraction, at the mapped relative motion of the source's band at the same (width fraction,
    height beyond the margin, depth in front of it; both / width): (target op, source op,
    maps). Relative as the pair rows are, so a motion both lids share (a look down, a squint)
    is left to the gradients and not scaled by the gap ratio."""
    from scipy.spatial import cKDTree

    tops, sops, maps = [], [], []
    for side in ("upper", "lower"):
        tid, tt, te_signed, tz = t.band[side]
        sid, st, se, sz = s.band[side]
        if len(tid) == 0 or len(sid) < k:
            continue
        te = np.maximum(te_signed, 0.0)
        # the same place in 3-D: lashes and tear shells welded to the lid share the lid skin's
        # (width, height) but sit in front of / behind it and move otherwise. Skin on the
        # opening's side of the margin is placed by the fraction of the gap it reaches into
        # the opening, so a rim hanging in front of the loop follows the source's rim there
        # (an anime eye 2.5x the source's opening: matched by the width its rim vertices
        # moved as the margin and folded under the other lid)
        d, j = cKDTree(np.c_[st, _into_opening(s, st, se), sz]).query(
            np.c_[tt, _into_opening(t, tt, te_signed), tz], k=k)
        wj = 1.0 / np.maximum(d, 1e-9)
        wj /= wj.sum(1, keepdims=True)
        extent = max(float(te.max()), 1e-12)
        root = np.sqrt(weight * np.clip(1.0 - te / (extent * 1.0001), 0.0, 1.0))
        r = len(tid)
        rr = np.arange(r)
        ot, owt = _opposite(t, side, tt)
        src_tau = (wj * st[j]).sum(1)
        os_, ows = _opposite(s, side, src_tau)
        tc = np.c_[tid, ot]
        tv = np.c_[np.ones(r), -owt] * root[:, None]
        tops.append(sp.csr_matrix((tv.ravel(), (np.repeat(rr, tc.shape[1]), tc.ravel())),
                                  shape=(r, nt)))
        sc = np.c_[sid[j], os_]
        sv = np.c_[wj, -ows] * root[:, None]
        sops.append(sp.csr_matrix((sv.ravel(), (np.repeat(rr, sc.shape[1]), sc.ravel())),
                                  shape=(r, ns)))
        a = np.interp(tt, t.tau, alpha)
        maps.append(a[:, None, None] * np.outer(t.height, s.height)[None] + m_w[None])
    return tops, sops, maps


def _absolute_weight(alpha: np.ndarray, weight: float, ramp) -> float:
    """Weight of a region's absolute margin rows: 0 while the median gap ratio ``α`` is below
    ``ramp[0]``, ``weight`` from ``ramp[1]`` on, log-linear between. Eyes that open less than
    the source's get none: there the gradients bring the lids past each other and the pair
    rows stop them (no jagged closure), and the rows cost likeness (MakeHuman's eyes × 0.7:
    median cosine 0.77 → 0.72 at a quarter of the weight)."""
    if weight <= 0 or not len(alpha):
        return 0.0
    a = float(np.log(max(float(np.median(alpha)), 1e-12)))
    lo, hi = np.log(ramp[0]), np.log(ramp[1])
    return float(weight * np.clip((a - lo) / max(hi - lo, 1e-12), 0.0, 1.0))


def _point_op(ids: np.ndarray, w: np.ndarray, n: int, scale: float) -> sp.csr_matrix:
    """(k, n) sparse: row i = the point of segment ``ids[i]`` with weights ``w[i]``, × scale."""
    k = len(ids)
    return sp.csr_matrix(((w * scale).ravel(), (np.repeat(np.arange(k), ids.shape[1]),
                                                 ids.ravel())), shape=(k, n))


def contact_rows(source: dict, target: dict, ns: int, nt: int, floors=(0.02, 0.2),
                 band_weight: float = 0.0, regions_on=("eye_left", "eye_right", "lips"),
                 source_offsets: np.ndarray | None = None, absolute_weight: float = 0.0,
                 absolute_ramp=(1.25, 2.0)):
    """Rows for the regions found on both faces (``find_margins`` of each), or None.

    floors : (eyes, lips) gap floors ``δ / width``; band_weight : weight of the band rows
    relative to the pair rows (0: pairs only); regions_on : regions that get rows;
    source_offsets : (c, ns, 3) the source's shapes, optional (the lid rows do not depend on
    them: a source closing a pair past its rest gap makes the target's margins overlap by the
    same fraction of their gap); absolute_weight, absolute_ramp : the eyes' absolute margin
    rows (module docstring), weight relative to the pair rows and the (from, full) gap ratios
    of its ramp.
    """
    tops, sops, maps, regions = [], [], [], {}
    start = 0
    for name in REGIONS:
        if name not in source or name not in target or name not in regions_on:
            continue
        s, t = source[name], target[name]
        sigma = t.size / s.size
        fl = _floor(name, floors)
        alpha = _gap_ratio(s, t, fl)
        m_w = sigma * (np.outer(t.width, s.width) + np.outer(t.depth, s.depth))
        m = alpha[:, None, None] * np.outer(t.height, s.height)[None] + m_w[None]
        tops.append(t.operator(nt))
        sops.append(s.operator(ns))
        maps.append(m)
        n_rows = len(t.tau)
        weight = _absolute_weight(alpha, absolute_weight, absolute_ramp)
        if weight > 0 and name != "lips":
            root = float(np.sqrt(weight))
            for side in ("upper", "lower"):
                tops.append(_point_op(getattr(t, side), getattr(t, side + "_w"), nt, root))
                sops.append(_point_op(getattr(s, side), getattr(s, side + "_w"), ns, root))
                maps.append(m)
                n_rows += len(t.tau)
        if band_weight > 0 and s.band and t.band:
            bt, bs, bm = _band_rows(s, t, alpha, m_w, ns, nt, band_weight)
            tops += bt
            sops += bs
            maps += bm
            n_rows += sum(x.shape[0] for x in bt)
        regions[name] = slice(start, start + n_rows)
        start += n_rows
    if not tops:
        return None
    return ContactRows(sp.vstack(tops).tocsr(), sp.vstack(sops).tocsr(),
                       np.concatenate(maps), regions)


def _overlap(margins: Margins, offsets: np.ndarray) -> np.ndarray:
    """(c, k) how far each pair's upper point ends below the lower one along the height,
    beyond the pair's own crossing at rest (>= 0), for offsets (c, n, 3). Margins that touch
    at rest (lips) may cross a little there already: a shape that leaves them alone does not
    cross them."""
    now = margins.rest_gap[None] + margins.relative(offsets) @ margins.height
    return np.maximum(np.maximum(-now, 0.0) - np.maximum(-margins.rest_gap, 0.0)[None], 0.0)


def region_closure(margins: Margins, offsets: np.ndarray, floor: float):
    """Closure and crossing of one region for offsets (c, n, 3).

    Returns closure (c,) (mean over the pairs whose rest gap exceeds ``floor`` × width of the
    fraction of the rest gap closed along the height; NaN when there is none) and crossing
    (c,) (deepest upper-below-lower beyond the pair's own crossing at rest, >= 0, same units
    as the points).
    """
    rel = margins.relative(offsets) @ margins.height  # (c, k) change of the gap
    g = margins.rest_gap
    ok = g > floor * margins.size
    cross = _overlap(margins, offsets).max(axis=1)
    if ok.any():
        closure = (-rel[:, ok] / g[ok][None]).mean(axis=1)
    else:
        closure = np.full(len(rel), np.nan)
    return closure, cross


def _band_density(s: Margins, t: Margins) -> float:
    """How many times the source's lid band vertices the target's lid band holds."""
    if not s.band or not t.band:
        return 0.0
    ns = sum(len(v[0]) for v in s.band.values())
    return sum(len(v[0]) for v in t.band.values()) / max(ns, 1)


def closure_checks(source: dict, target: dict, source_offsets: np.ndarray,
                   target_offsets: np.ndarray, to_mm: float, floors=(0.02, 0.2),
                   tolerance: float = 0.15, max_crossing_mm: float = 0.3,
                   dense_band: float = 4.0) -> list:
    """Per shape, the self-check of every region (None where a region does not apply).

    source_offsets : (c, ns, 3), target_offsets : (c, nt, 3) skin offsets (canonical);
    to_mm : millimetres per canonical unit of the target. A region warns when the source
    closes it by more than half its gap and the target's closure differs from the source's by
    more than ``tolerance``, or when the target crosses deeper than ``max_crossing_mm`` where
    the source does not: for the lids, beyond the source's own overlap mapped pair by pair by
    the ratio of the gaps (both rigs' blinks overlap their margins by design: ICT's 4-50 % of
    the gap, MakeHuman's 0-69 %); for the lips, where the source's crossing (scaled by the
    widths) stays below it (ICT's mouthClose alone crosses the lips by design). A lid
    warning on a target whose lid band holds more than ``dense_band`` × the source band's
    vertices says so and names the work-around (docs/transfer.md, dense targets).

    Returns a list (one per shape) of ``{"eye_left": {...} | None, "eye_right": ..., "lips":
    ..., "status": "ok" | "warning", "warnings": [str]}`` with ``{"closure", "source_closure",
    "crossing_mm"}`` per region.
    """
    c = len(target_offsets)
    per = [{"eye_left": None, "eye_right": None, "lips": None, "status": "ok", "warnings": []}
           for _ in range(c)]
    for name in REGIONS:
        if name in source and name not in target:
            # the source closes a region the target's landmarks found no margin for: the
            # transfer had no rows there and nothing can say whether it closed
            fs, _ = region_closure(source[name], source_offsets, _floor(name, floors))
            label = "lids" if name.startswith("eye") else "lips"
            for i in np.flatnonzero(np.nan_to_num(fs, nan=0.0) > 0.5):
                per[i]["warnings"].append(
                    f"{name}: the source closes its {label} ({fs[i]:.2f} of their gap) but the "
                    f"target's {label[:-1]} margins were not found, so this shape's {label} were "
                    "neither held nor checked: give the face's landmarks (--landmarks-json) "
                    "or seeds (--seed) so the landmark correction finds the loop")
            continue
        if name not in source or name not in target:
            continue
        fl = _floor(name, floors)
        s, t = source[name], target[name]
        fs, xs = region_closure(s, source_offsets, fl)
        ft, xt = region_closure(t, target_offsets, fl)
        if name == "lips":  # the source's crossing scaled by the widths
            excess = np.where(xs * t.size / s.size * to_mm <= max_crossing_mm, xt, 0.0)
        else:  # the lids' overlap beyond the source's, mapped pair by pair as the rows map it
            alpha = _gap_ratio(s, t, fl)
            excess = (_overlap(t, target_offsets) - alpha * _overlap(s, source_offsets)).max(1)
        dense = _band_density(s, t) if name != "lips" else 0.0
        hint = ("" if dense <= dense_band else
                f"; the target's lid band holds {dense:.0f}x the source's vertices: on a mesh "
                "this dense the band rows crumple the lid, try transfer.dense_from=4 (the skin "
                "solved on a decimated copy) or transfer.contact_band_weight=0 "
                "(docs/transfer.md, dense targets)")
        for i in range(c):
            cl = None if np.isnan(ft[i]) else round(float(ft[i]), 4)
            sc = None if np.isnan(fs[i]) else round(float(fs[i]), 4)
            cross = float(xt[i] * to_mm)
            per[i][name] = {"closure": cl, "source_closure": sc, "crossing_mm": round(cross, 4)}
            label = "lids" if name.startswith("eye") else "lips"
            if sc is not None and cl is not None and sc > 0.5 and abs(cl - sc) > tolerance:
                per[i]["warnings"].append(
                    f"{name}: the {label} close {cl:.2f} of their gap, the source's {sc:.2f}"
                    + hint)
            if cross > max_crossing_mm and excess[i] * to_mm > max_crossing_mm:
                per[i]["warnings"].append(
                    f"{name}: the {label} cross by {cross:.2f} mm" + (
                        "" if name == "lips" else
                        f" ({excess[i] * to_mm:.2f} mm beyond the source's, in proportion)"
                        + hint))
    for p in per:
        p["status"] = "warning" if p["warnings"] else "ok"
    return per
