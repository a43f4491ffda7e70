"""Eye and mouth correction with PCA of their boundary loops (paper §3.3, Figure 3).

After the inverse Z-buffer, eye and mouth points sit on whatever vertex the ring search reached:
an eye corner detected in the opening lands a few pixels off the real corner. For each eye and
the mouth:

1. the centre of the group's current 3D points picks the nearest plausible *edge circle*
   (a boundary loop of the surface those points lie on);
2. PCA of the loop's vertices: the first axis is the width; the two corners (36/39, 42/45, 60/64)
   are the loop vertices extreme along it;
3. of the two remaining axes the height is the one at the smaller angle to the image plane (the
   front view's XY plane). The paper says "the circle plane"; a closed mouth is a slit whose
   depth (it wraps around the face) exceeds its height, so the best-fit plane would pick the
   depth axis there: the image plane does not;
4. the lid / inner-lip points are the loop vertices of the upper and lower arcs (the loop split
   at the corners; upper = larger mean height) at even fractions: 1/3, 2/3 of the lid's 3D arc
   length (iBUG spaces contour points evenly along the lid, which wraps round the eyeball, so
   they sit nearer the corners than thirds of the width), 1/4, 1/2, 3/4 of the mouth's width
   (a closed lip line is a slit whose 3D length is dominated by the tucks at the corners).

5. when the detector's image points are given (``detected`` and ``to_image``), each corrected
   point is the loop vertex, on its own arc (corners: anywhere on the loop), whose image
   position is nearest ``blend · detected + (1 - blend) · image position of the PCA point``
   (a corner's loop vertex; a lid or lip point's place at its fraction of the arc, between
   the arc's vertices, so a coarse loop does not move the prior by half an edge).
   ``blend = 0`` is the paper's pure PCA placement; ``blend = 1`` snaps the detected point onto
   its arc. The PCA rule fixes *which arc* and roughly *where*; the detector knows where this
   character's lid or lip points sit along it, which the loop's shape alone does not (rigs
   differ in how far the inner eye corner lies beyond the lid loop, how the lid points are
   spaced). Measured on held-out renders (docs/landmarks-accuracy.md), 0.7 halves the gap
   between the pure PCA placement and the best of both on every set.

Only the inner lip (60-67) is corrected on the mouth: the mouth loop *is* the inner lip line;
the outer lip (48-59) lies on skin away from any loop and keeps its detected vertices.

Loops come from :attr:`FaceMesh.boundary_loops` (true holes). Many production heads have no hole
there: the eye sockets and mouth bag are sewn onto the lid and lip lines (ICT-FaceKit does this).
When ``visible`` vertex flags are given, the boundary loops of the front-visible part of the
surface are candidates too: the lid margin and the lip line are where the visible skin ends.
Without the detector's points, loops are matched on the connected piece holding most of the
group's points (the paper's rule). With them, any piece holding one of the points offers its
loops, and each loop's misfit to the closed polygon of the detected points (in the image) joins
its score: on a head whose lid points lift onto shells in front of the eye, the eyelash strip's
rim is as wide as the eye and centred on it but does not follow the lid line, while the
occlusion shell's lid-shaped hole and the skin's rim do (docs/landmarks.md). Visibility is judged
against the skin alone, so on a separate *closed* piece (an eyeball, a ball nose: no boundary edge
of its own) "visible" only means "in front of the skin": the edge of its visible part is where the
skin hides it, never a rim of its own. Seen through the lid opening, that edge is the lid line on
the eyeball's front cap, which faces the camera; a cartoon eyeball stuck on a closed skin shows
itself down to where it enters the skin, near its outline, where its surface turns away (its
"loop" there lies behind the lid). With the ``skin`` vertices given, a closed piece's loop is a
candidate only if the piece faces the camera along it (``closed_min_facing``). A region is left
alone, with a reason, when it has fewer than 3 points, no candidate loop, or only implausible ones
(width ratio to the landmarks outside [0.5, 2], centre too far, not horizontal).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import numpy as np

from facedt_usd.errors import MeshError
from facedt_usd.landmarks.ids import LandmarkIds
from facedt_usd.mesh import loops_of_edges, triangle_normals, vertex_normals

__all__ = ["Region", "REGIONS", "Correction", "correct_eyes_mouth", "vertex_visibility",
           "loop_axes"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Region:
    """One corrected feature.

    members : landmarks whose centre selects the loop and whose ids may change
    centre_from : landmarks whose valid points give the centre
    width_pair : landmarks whose distance is the expected loop width
    corners : (low-X landmark, high-X landmark)
    upper, lower : landmarks along the upper / lower arc, from low X to high X
    fractions : fractions (0 = low corner, 1 = high corner) of upper[i] and lower[i]
    spacing : "arc" (fractions of the arc's 3D length) or "width" (of the width axis)
    """

    members: tuple
    centre_from: tuple
    width_pair: tuple
    corners: tuple
    upper: tuple
    lower: tuple
    fractions: tuple
    spacing: str = "arc"


REGIONS = {
    "eye_right": Region(tuple(range(36, 42)), tuple(range(36, 42)), (36, 39), (36, 39),
                        (37, 38), (41, 40), (1 / 3, 2 / 3)),
    "eye_left": Region(tuple(range(42, 48)), tuple(range(42, 48)), (42, 45), (42, 45),
                       (43, 44), (47, 46), (1 / 3, 2 / 3)),
    "mouth": Region(tuple(range(60, 68)), tuple(range(48, 68)), (48, 54), (60, 64),
                    (61, 62, 63), (67, 66, 65), (0.25, 0.5, 0.75), "width"),
}

_MIN_RATIO, _MAX_RATIO = 0.5, 2.0
_MAX_CENTRE = 0.5  # loop centroid within this fraction of the landmark width
_MAX_TILT_DEG = 30.0  # width axis, seen in the front view, within this angle of X
#: an open feature (detected height >= _OPEN x its width) takes no loop enclosing less than
#: _MIN_AREA x the detected outline's area (in the image): such a loop runs round a crack along
#: the lids or lips (both sides of a thin gap, as a cut scan has), not round the opening
_OPEN, _MIN_AREA = 0.2, 0.35
#: detected points round each region, in order (the closed contour a loop must follow)
_CONTOURS = {"eye_right": tuple(range(36, 42)), "eye_left": tuple(range(42, 48)),
             "mouth": tuple(range(60, 68))}


@dataclass(frozen=True, eq=False)
class Correction:
    """Result of :func:`correct_eyes_mouth`.

    vertex_ids : (68,) int64 corrected ids (-1 kept where the input had -1)
    corrected : (68,) bool the id changed
    reasons : dict region -> "corrected (...)" or why it was left alone
    loops : dict region -> (m,) int64 loop used
    """

    vertex_ids: np.ndarray
    corrected: np.ndarray
    reasons: dict = field(default_factory=dict)
    loops: dict = field(default_factory=dict)


def vertex_visibility(raster, points: np.ndarray, tolerance_px: float = 3.0) -> np.ndarray:
    """(n,) bool: vertex seen by the raster's camera (depth test against the Z-buffer).

    The test is made at the pixel centre nearest the vertex's projection. Where the raster
    shows nothing there (the vertex lies on a rim or a silhouette: the pixel centre fell in the
    hole or past the edge), the four pixel centres round the projection are tried as well, and
    the vertex is seen if one of them shows a surface not in front of it. One pixel alone
    marked about half of such vertices hidden, at random: on a coarse mesh the visible loop
    round an eye then detoured a ring outward (docs/landmarks.md, "Visibility").
    raster : Raster of the same canonical ``points`` (n, 3); ``tolerance_px`` is the depth slack
    in pixels (converted with ``raster.scale``).
    """
    p = np.asarray(points, dtype=np.float64)
    h, w = raster.face_id.shape
    xy = raster.project(p)
    tol = float(tolerance_px) / float(raster.scale)
    vis = np.zeros(len(p), dtype=bool)
    edge = np.zeros(len(p), dtype=bool)  # nothing drawn at the nearest pixel centre
    for k, (fx, fy) in enumerate(((np.rint, np.rint), (np.floor, np.floor), (np.floor, np.ceil),
                                  (np.ceil, np.floor), (np.ceil, np.ceil))):
        c, r = fx(xy[:, 0]).astype(np.int64), fy(xy[:, 1]).astype(np.int64)
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h) & ~vis
        at = np.flatnonzero(ok if k == 0 else ok & edge)
        cov = raster.face_id[r[at], c[at]] >= 0
        if k == 0:
            edge[at[~cov]] = True
        at = at[cov]
        vis[at] = p[at, 2] >= raster.depth[r[at], c[at]] - tol
    return vis


def loop_axes(loop_points: np.ndarray):
    """PCA of a loop: centroid (3,), width axis (3,) towards +X, height axis (3,) towards +Y.

    The height is whichever of the two minor axes makes the smaller angle with the image plane.
    """
    q = np.asarray(loop_points, dtype=np.float64)
    mu = q.mean(axis=0)
    _, _, vt = np.linalg.svd(q - mu, full_matrices=False)
    e1 = vt[0] * (1.0 if vt[0][0] >= 0 else -1.0)
    e2, e3 = vt[1], vt[2]
    h = e2 if abs(e2[2]) <= abs(e3[2]) else e3
    h = h * (1.0 if h[1] >= 0 else -1.0)
    return mu, e1, h


def _local_edges(mesh, near):
    """Boundary-edge finder for the triangles round the vertices ``near`` (n,) bool.

    Returns (star (s,) triangle ids touching a ``near`` vertex, ``edges(sel)``: the directed
    boundary edges (e, 2) of the star triangles ``sel`` (s,) bool whose two ends are both
    ``near``). Every triangle holding such an edge is in the star, so those edges are the
    ones :meth:`FaceMesh.subset_boundary_edges` finds, in the same (corner, triangle) order;
    no edge of the whole mesh is keyed.
    """
    star = np.flatnonzero(near[mesh.triangles[:, 0]] | near[mesh.triangles[:, 1]]
                          | near[mesh.triangles[:, 2]])
    t = mesh.triangles[star]
    a = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    b = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    _, inv = np.unique(np.minimum(a, b) * mesh.n_points + np.maximum(a, b),
                       return_inverse=True)
    inv = inv.reshape(-1)
    both = near[a] & near[b]

    def edges(sel):
        pos = np.flatnonzero(np.tile(np.asarray(sel, dtype=bool), 3))
        cnt = np.bincount(inv[pos], minlength=int(inv.max(initial=-1)) + 1)
        pos = pos[(cnt[inv[pos]] == 1) & both[pos]]
        return np.stack([a[pos], b[pos]], axis=1)

    return star, edges


def _local_facing(points, triangles, n) -> np.ndarray:
    """(n,) |Z| of the vertex normals of ``triangles`` (k, 3) (0 off them), computed on their
    own vertices: the same additions in the same order as :func:`vertex_normals` over all
    ``n`` points, without its (n, 3) arrays."""
    vid, inv = np.unique(triangles, return_inverse=True)
    out = np.zeros(n)
    if len(vid):
        out[vid] = np.abs(vertex_normals(points[vid], inv.reshape(-1, 3))[:, 2])
    return out


def _closed_pieces(mesh, holes: np.ndarray, skin: np.ndarray) -> np.ndarray:
    """(pieces,) bool: the pieces outside the ``skin`` (n,) bool vertices with no edge among
    ``holes`` (e, 2) boundary edges: closed parts (an eyeball, a ball nose)."""
    n_pieces = int(mesh.components.max()) + 1
    open_piece = np.zeros(n_pieces, dtype=bool)
    open_piece[mesh.components[holes[:, 0]]] = True
    skin_piece = np.zeros(n_pieces, dtype=bool)
    skin_piece[mesh.components[skin]] = True
    return ~open_piece & ~skin_piece


def _loop_candidates(mesh, points, visible, skin=None, closed_min_facing: float = 0.5,
                     near=None):
    """List of (loop ids, source) from true holes, then from the visible surface.

    near : (n,) bool, optional: only loops whose vertices are all ``near`` (the eyes' and
    the mouth's windows of a dense face, docs/landmarks.md "Dense faces"), found from the
    triangles round them alone; None = every loop of the mesh.

    skin : (n,) bool, optional: the vertices of the surface ``visible`` was judged against.
    Given, a visible-surface loop on a *closed* piece (no boundary edge of its own) outside the
    skin is a candidate only where that piece faces the camera along it (mean |normal . Z| of
    its vertices >= ``closed_min_facing``). Such a piece (an eyeball) has no rim: the edge of its
    visible part is where the skin hides it. Seen through the lid opening, that edge is the lid
    line on the eyeball's front cap; a ball stuck on in front of the skin shows itself down to
    where it enters the skin, near its own outline, where its surface turns away.
    """
    if near is None:
        star, tris, tcomp = None, mesh.triangles, mesh.triangle_components
        holes = mesh.boundary_edges
        cands = [(loop, "boundary") for loop in mesh.boundary_loops]
    else:
        star, local = _local_edges(mesh, np.asarray(near, dtype=bool))
        tris, tcomp = mesh.triangles[star], mesh.triangle_components[star]
        holes = local(np.ones(len(star), dtype=bool))
        cands = [(loop, "boundary") for loop in loops_of_edges(holes)]
    closed = None
    if skin is not None:
        sk = np.asarray(skin, dtype=bool)
        if sk.shape != (mesh.n_points,):
            raise MeshError(f"skin must be ({mesh.n_points},) bool, got {sk.shape}",
                            prim=mesh.name)
        closed = _closed_pieces(mesh, holes, sk)
    if visible is not None:
        vis = np.asarray(visible, dtype=bool)
        if vis.shape != (mesh.n_points,):
            raise MeshError(f"visible must be ({mesh.n_points},) bool, got {vis.shape}",
                            prim=mesh.name)
        tv = vis[tris].all(axis=1)
        if tv.any() and not tv.all():
            area2 = np.linalg.norm(triangle_normals(points, tris[tv],
                                                    normalize=False), axis=1)
            if (area2 > 0).any():  # else every visible triangle is degenerate: no loops
                edges = mesh.subset_boundary_edges(tv) if near is None else local(tv)
                loops = loops_of_edges(edges)
                facing = None
                if closed is not None and closed.any():
                    on_closed = closed[tcomp]
                    if near is None:
                        facing = np.abs(vertex_normals(points, tris[on_closed])[:, 2])
                    else:  # the same sums, for the vertices of those triangles only
                        facing = _local_facing(points, tris[on_closed], mesh.n_points)
                for loop in loops:
                    if facing is not None and closed[mesh.components[loop[0]]] and \
                            not float(facing[loop].mean()) >= closed_min_facing:
                        continue
                    cands.append((loop, "visible"))
    return cands


def _contour_fit(loop_img: np.ndarray, contour: np.ndarray) -> float:
    """Symmetric mean distance between a projected loop and the detected contour, / its width.

    loop_img : (m, 2) image positions of the loop's vertices (closed polyline); contour : (k, 2)
    the detector's points of the feature in order round it (closed polygon).
    """
    def to_polyline(pts, poly):
        a = poly
        b = np.roll(poly, -1, axis=0)
        ab = b - a
        t = np.einsum("pkd,kd->pk", pts[:, None, :] - a[None], ab)
        t = np.clip(t / np.maximum((ab * ab).sum(axis=1), 1e-12), 0.0, 1.0)
        near = a[None] + t[..., None] * ab[None]
        return np.linalg.norm(pts[:, None, :] - near, axis=2).min(axis=1).mean()

    width = float(np.ptp(contour[:, 0]))
    if not width > 0:
        return 0.0
    return float(to_polyline(contour, loop_img) + to_polyline(loop_img, contour)) / width


def _choose(region, name, ids, mesh, points, cands, contour=None, to_image=None,
            fit_weight: float = 2.0, skin_pieces=frozenset(), closed_pieces=frozenset):
    """Best plausible loop for a region, or (None, reason).

    Without the detected ``contour`` ((k, 2) image points round the feature) the loop must lie
    on the piece holding most of the region's points; with it (and ``to_image``), any piece
    holding one of them is a candidate and the loop's fit to the contour joins the score; a
    loop of the ``skin_pieces`` round a candidate loop of another piece replaces it (the
    opening is the skin's even when every detected point lifts onto the eyeball behind it).
    """
    mem = np.array(region.centre_from)
    vid = ids[mem]
    vid = vid[vid >= 0]
    if len(vid) < 3:
        return None, f"left alone: only {len(vid)} of its points are on the mesh"
    comps = mesh.components[vid]
    vals, counts = np.unique(comps, return_counts=True)
    fit = None
    if contour is not None and to_image is not None and np.isfinite(contour).all():
        comp = {int(v) for v in vals}

        def fit(loop):
            return _contour_fit(np.asarray(to_image(points[loop]), dtype=np.float64), contour)

        def flat(q):
            return np.asarray(to_image(q), dtype=np.float64)
        outline = contour
    else:
        comp = {int(vals[np.argmax(counts)])}

        def flat(q):
            return q[:, :2]
        own = ids[list(_CONTOURS[name])]
        outline = points[own][:, :2] if (own >= 0).all() else None
    low = None
    if outline is not None and float(np.ptp(outline[:, 1])) >= _OPEN * float(
            np.ptp(outline[:, 0])) and _area(outline) > 0:
        def low(loop):
            return _area(flat(points[loop])) / _area(outline)
    centre = points[vid].mean(axis=0)
    a, b = ids[list(region.width_pair)]
    if a >= 0 and b >= 0 and a != b:
        width = float(np.linalg.norm(points[a] - points[b]))
    else:
        q = points[vid]
        width = float(np.max(np.linalg.norm(q[:, None] - q[None], axis=2)))
    if not width > 0:
        return None, "left alone: its points collapse onto one vertex"
    best, why = _best_loop(cands, mesh, points, comp, centre, width, fit, fit_weight, low,
                           flat, skin_pieces, closed_pieces)
    if best is not None:
        return best, None
    return None, "left alone: " + (why or "no boundary loop on its surface (closed lids "
                                   "or a sealed mouth?)")


def _area(poly: np.ndarray) -> float:
    """Area enclosed by the closed polygon ``poly`` (m, 2) (shoelace; a loop that runs out and
    back along both sides of a thin gap encloses about none)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _inside(poly: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(m,) bool: points q (m, 2) inside the closed polygon ``poly`` (k, 2) (even-odd rule)."""
    x, y = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    qx, qy = q[:, :1], q[:, 1:2]
    cross = (y > qy) != (y2 > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = x + (qy - y) * (x2 - x) / (y2 - y)
    return ((cross & (qx < at)).sum(axis=1) % 2) == 1


def _best_loop(cands, mesh, points, comp_given, centre, width, fit=None,
               fit_weight: float = 2.0, low=None, flat=None, skin_pieces=frozenset(),
               closed_pieces=frozenset):
    """((loop, source) or None, why) on a piece of ``comp_given`` (set of piece ids), nearest the
    landmarks' centre and width; ``fit(loop) -> float`` (contour misfit / width), if given, is
    added to the score with weight ``fit_weight``; ``low(loop) -> float`` (the area the loop
    encloses in the image / the detected outline's), if given, refuses loops below
    ``_MIN_AREA``. With ``flat`` ((k, 3) points -> (k, 2) front view) and ``skin_pieces``
    none of which holds a landmark of the region (every point lifted onto an eyeball behind
    the lids): when the best loop is the visible edge of one of ``closed_pieces()`` (a
    callable returning the closed pieces' ids) lying inside a plausible loop of the skin, it
    is that opening seen on what lies behind it, sampled at the piece's vertices, and the
    skin's loop is taken instead (a skin loop is taken only so then)."""
    best, best_score, why = None, np.inf, None
    kept = []
    # no landmark on the skin: its loops may stand for what is seen through them
    through = flat is not None and bool(skin_pieces) and not set(skin_pieces) & set(comp_given)
    comp = set(comp_given) | (set(skin_pieces) if through else set())
    tan_tilt = np.tan(np.radians(_MAX_TILT_DEG))
    for loop, source in cands:
        pieces = mesh.components[loop]
        if len(loop) < 6 or int(pieces[0]) not in comp or not (pieces == pieces[0]).all():
            continue
        q = points[loop]
        mu, e1, h = loop_axes(q)
        s = (q - mu) @ e1
        lw = float(s.max() - s.min())
        dist = float(np.linalg.norm(mu - centre))
        ratio = lw / width
        if dist > _MAX_CENTRE * width:
            why = why or f"nearest loop too far ({dist / width:.2f} x its width)"
            continue
        if not _MIN_RATIO <= ratio <= _MAX_RATIO:
            why = f"loop width is {ratio:.2f} x the landmarks' width"
            continue
        if abs(e1[1]) > tan_tilt * abs(e1[0]):  # tilt in the front view (yaw is allowed)
            why = "loop is not horizontal in the front view"
            continue
        hh = (q - mu) @ h
        if float(hh.max() - hh.min()) > lw:
            why = "loop is taller than wide"
            continue
        enclosed = None if low is None else low(loop)
        if enclosed is not None and enclosed < _MIN_AREA:
            why = (f"loop encloses {enclosed:.2f} x the detected opening's area (a crack "
                   "along the lids or lips, as a cut scan has?)")
            continue
        score = dist / width + abs(np.log(ratio))
        if fit is not None:
            score += fit_weight * fit(loop)
        kept.append((score, loop, source, int(pieces[0])))
    for score, loop, source, piece in kept:  # a skin loop only stands in (below) then
        if not (through and piece in skin_pieces) and score < best_score - 1e-12:
            best, best_score = (loop, source), score
    if through and best is not None and best[1] == "visible":
        # an eyeball's edge won: the skin's loop round it (90 % of its points within the skin
        # loop grown by 10 % about its centre: a coarse polygon's chords cut off the edge of
        # what is seen through it) is the opening it was seen through
        if int(mesh.components[best[0][0]]) in closed_pieces():
            seen = flat(points[best[0]])
            round_it = []
            for score, loop, source, on in kept:
                if on in skin_pieces:
                    q = flat(points[loop])
                    if _inside(1.1 * (q - q.mean(0)) + q.mean(0), seen).mean() >= 0.9:
                        round_it.append((score, loop, source))
            if round_it:
                _, loop, source = min(round_it, key=lambda k: k[0])
                best = (loop, source)
    return best, why


def _place(region, loop, points, detected=None, to_image=None, blend=0.0):
    """{landmark: vertex id} from the loop's PCA axes, pulled towards the detection if given.

    detected : (68, 2) image points; to_image : (k, 3) -> (k, 2) projection; blend : weight of
    the detected point (see the module docstring, step 5).
    """
    q = points[loop]
    mu, e1, h = loop_axes(q)
    s = (q - mu) @ e1
    hh = (q - mu) @ h
    lo, hi = int(np.argmin(s)), int(np.argmax(s))
    m = len(loop)
    arc1 = [(lo + k) % m for k in range(1, (hi - lo) % m)]
    arc2 = [(hi + k) % m for k in range(1, (lo - hi) % m)]
    if not arc1 or not arc2:
        return None
    arc1, arc2 = np.array(arc1), np.array(arc2)
    upper, lower = (arc1, arc2) if hh[arc1].mean() >= hh[arc2].mean() else (arc2, arc1)
    out = {region.corners[0]: int(loop[lo]), region.corners[1]: int(loop[hi])}
    exact = {}
    for arc, names in ((upper, region.upper), (lower, region.lower)):
        # the arc from the low-X corner to the high-X corner, corners included
        path = np.concatenate([[lo], arc, [hi]]) if s[arc[0]] <= s[arc[-1]] else \
            np.concatenate([[lo], arc[::-1], [hi]])
        if region.spacing == "arc":  # 3D length along the loop
            seg = np.linalg.norm(np.diff(q[path], axis=0), axis=1)
        else:  # "width": position along the width axis
            seg = np.abs(np.diff(s[path]))
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if not cum[-1] > 0:
            return None
        inner = np.arange(1, len(path) - 1)
        for lm, f in zip(names, region.fractions):
            j = inner[np.argmin(np.abs(cum[inner] - f * cum[-1]))]
            out[lm] = int(loop[path[j]])
            # the PCA point itself, between the arc's vertices (the pull's prior)
            t = float(np.clip(f * cum[-1], 0.0, cum[-1]))
            k = int(np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(path) - 2))
            a = (t - cum[k]) / seg[k] if seg[k] > 0 else 0.0
            exact[lm] = (1.0 - a) * q[path[k]] + a * q[path[k + 1]]
    if detected is None or to_image is None or not blend > 0:
        return out
    det = np.asarray(detected, dtype=np.float64)
    img = np.asarray(to_image(q), dtype=np.float64)
    prior = dict(zip(exact, np.asarray(to_image(np.array(list(exact.values()))), np.float64)))
    pos = {int(v): k for k, v in enumerate(loop)}
    allowed = {region.corners[0]: np.arange(m), region.corners[1]: np.arange(m)}
    allowed.update({lm: upper for lm in region.upper})
    allowed.update({lm: lower for lm in region.lower})
    pulled = {}
    for lm, v in out.items():
        if not np.isfinite(det[lm]).all():
            pulled[lm] = v
            continue
        goal = blend * det[lm] + (1.0 - blend) * (prior[lm] if lm in prior else img[pos[v]])
        cand = allowed[lm]
        d = np.linalg.norm(img[cand] - goal, axis=1)
        pulled[lm] = int(loop[cand[int(np.argmin(d))]])
    return pulled


def correct_eyes_mouth(mesh, points: np.ndarray, vertex_ids: np.ndarray,
                       visible: np.ndarray | None = None, regions=("eye_right", "eye_left",
                                                                   "mouth"),
                       detected: np.ndarray | None = None, to_image=None,
                       blend: float = 0.0, fit_weight: float = 2.0,
                       skin: np.ndarray | None = None,
                       closed_min_facing: float = 0.5,
                       near: np.ndarray | None = None) -> Correction:
    """Correct eye and inner-lip vertex ids onto their loops.

    Parameters
    ----------
    mesh : FaceMesh
    points : (n, 3) float
        Canonical points of the mesh (the view the landmarks were found in: +Z to the camera).
    vertex_ids : LandmarkIds or (68,) int
        Ids after the inverse Z-buffer, -1 = none (checked by :meth:`LandmarkIds.parse`).
    visible : (n,) bool, optional
        Front-visible vertices (:func:`vertex_visibility`), enabling loops of the visible surface
        on meshes whose eyes and mouth have no hole.
    regions : names from :data:`REGIONS`.
    detected : (68, 2) float, optional
        The detector's image points (NaN = none); with ``to_image`` and ``blend`` > 0 the PCA
        placement is pulled towards them along the loop (module docstring, step 5).
    to_image : callable, optional
        ``(k, 3) points -> (k, 2)`` image positions, in the image ``detected`` lives on.
    blend : float
        Weight of the detected point, in [0, 1] (0 = the paper's PCA placement).
    fit_weight : float
        Weight of a loop's misfit to the detected contour in its score
        (``LandmarkConfig.correction_fit_weight``; used when ``detected`` is given).
    skin : (n,) bool, optional
        Vertices of the surface ``visible`` was judged against (the pipeline: the largest
        piece). Given, a closed piece outside it (an eyeball) offers a visible-surface loop only
        where it faces the camera along it (:func:`_loop_candidates`).
    closed_min_facing : float
        That facing, mean |normal . Z| of the loop's vertices
        (``LandmarkConfig.correction_closed_min_facing``; used when ``skin`` is given).
    near : (n,) bool, optional
        Only loops whose vertices all lie here are candidates, found from the triangles
        round them alone (a dense face: the windows round the eyes and the mouth,
        docs/landmarks.md "Dense faces"); default every loop of the mesh.

    Raises MeshError (bad arrays), LandmarkIdsError (malformed ``vertex_ids``).
    """
    if not 0.0 <= float(blend) <= 1.0:
        raise MeshError(f"blend must be in [0, 1], got {blend}", prim=mesh.name)
    if detected is not None and np.asarray(detected).shape != (68, 2):
        raise MeshError(f"detected must be (68, 2), got {np.asarray(detected).shape}",
                        prim=mesh.name)
    p = np.asarray(points, dtype=np.float64)
    if p.shape != (mesh.n_points, 3):
        raise MeshError(f"points must be ({mesh.n_points}, 3), got {p.shape}", prim=mesh.name)
    if isinstance(vertex_ids, LandmarkIds):
        ids = np.array(vertex_ids.ids, dtype=np.int64)
    elif np.shape(vertex_ids) == (68,) and (np.asarray(vertex_ids) == -1).all():
        ids = np.full(68, -1, dtype=np.int64)  # nothing on the mesh: every region left alone
    else:
        ids = np.array(LandmarkIds.parse(vertex_ids, mesh.n_points, mesh.name,
                                         "vertex ids to correct").ids)
    out = ids.copy()
    reasons, loops = {}, {}
    if near is not None and np.shape(near) != (mesh.n_points,):
        raise MeshError(f"near must be ({mesh.n_points},) bool, got {np.shape(near)}",
                        prim=mesh.name)
    cands = _loop_candidates(mesh, p, visible, skin, float(closed_min_facing), near)
    skin_pieces = frozenset()
    closed_pieces = frozenset
    if skin is not None:
        sk = np.asarray(skin, dtype=bool)
        skin_pieces = frozenset(np.unique(mesh.components[sk]).tolist())

        @functools.cache
        def closed_pieces():  # only when an eyeball's edge wins (a dense face's mesh-wide
            return frozenset(np.flatnonzero(  # boundary is found only then)
                _closed_pieces(mesh, mesh.boundary_edges, sk)).tolist())
    for name in regions:
        region = REGIONS[name]
        contour = None
        if detected is not None and to_image is not None:
            contour = np.asarray(detected, dtype=np.float64)[list(_CONTOURS[name])]
        best, why = _choose(region, name, ids, mesh, p, cands, contour, to_image,
                            float(fit_weight), skin_pieces, closed_pieces)
        if best is None:
            reasons[name] = why
            log.info("%s: %s %s", mesh.name, name, why)
            continue
        loop, source = best
        placed = _place(region, loop, p, detected, to_image, float(blend))
        if placed is None:
            reasons[name] = "left alone: degenerate loop (corners adjacent)"
            continue
        for lm, v in placed.items():
            out[lm] = v
        loops[name] = np.asarray(loop, dtype=np.int64)
        reasons[name] = f"corrected on a {len(loop)}-vertex {source} loop"
    corrected = out != ids
    return Correction(vertex_ids=out, corrected=corrected, reasons=reasons, loops=loops)
