"""Correspondence phase of Sumner & Popović 2004 (§5): fit the source neutral onto the target.

Both meshes are in one canonical space (the source already aligned onto the target, e.g. with
:func:`align_similarity` on the landmark pairs). The unknowns are the source vertices and the
fourth vertices of its triangles; source marker vertex ``k`` is held on (near) target marker
vertex ``k`` (eliminated from the system; see "Marker noise" below). The energy

    w_S · E_smooth (adjacent triangles deform alike) + w_I · E_identity (affine maps near I)
    + w_C · E_closest (each source vertex to its closest compatible target surface point)

is minimized first with ``w_C = 0`` and then once per entry of the ``w_C`` schedule, with the
closest points recomputed each time. ``w_C`` only adds to the diagonal of the vertex block, so the
normal matrix's structure and its smoothness/identity part are built once; each step only adds a
diagonal. A step whose ``w_C`` is at most 10× the last factored one (or below 1 % of the mean
diagonal after the ``w_C = 0`` factor) is solved by block CG preconditioned with that factor
(condition number <= the ratio: a few tens of solves instead of a factorization); other steps
refactor.

Marker noise: landmarks detected on a render sit about one edge (a few mm) off their true
vertices, and a hard marker bakes that error into the fitted source. So the first solve
(``w_C = 0``: smoothness and identity only) treats the markers as **soft** constraints: through
the Schur complement ``S`` of the marker vertices in the already factored system (one
k-column solve, no new factorization), marker ``k`` gets weight ``MARKER_SOFTNESS · S_kk`` (its
own stiffness when the others are held), so a marker inconsistent with a smooth deformation of
the others gives way about halfway while consistent ones barely move. The markers are then
re-snapped to the target surface where that soft fit puts them and held there (hard, as in the
paper) for the closest-point steps. ``MARKER_SOFTNESS = None`` is the paper's hard markers.
Markers whose ``hold`` flag is False (the pipeline: detected landmarks; authored ids are held)
are released after that first solve: unknowns again, pulled towards their re-snapped positions
with ``MARKER_RELEASE · w_C`` alongside the closest-point term, so the detector's error does not
stay baked into the fit (the system changes once: one more factorization).

Symmetric closest points: in the steps with ``w_C >= SYMMETRIC_FROM`` every target vertex also
pulls its closest compatible point on the current fitted source surface (a barycentric row over
one source triangle, weight ``SYMMETRIC_WEIGHT · w_C · ns / nt``), so the fit follows target
features no source vertex projects onto; same sparsity pattern, face onto itself still exact.
The triangle map then pairs source and target triangles whose centroids are close
with normals less than 90° apart, in both directions.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from facedt_usd.config import CorrespondenceConfig
from facedt_usd.deform import (
    barycentric,
    factorize,
    fourth_vertices,
    gradient_operator,
    triangle_adjacency,
)
from facedt_usd.errors import CorrespondenceError
from facedt_usd.mesh import FaceMesh, triangle_normals

__all__ = [
    "Correspondence", "align_similarity", "build_correspondence", "closest_points_on_mesh",
    "triangle_map", "MIN_MARKERS",
]

log = logging.getLogger(__name__)

MIN_MARKERS = 4
_CANDIDATES = 12  # nearest triangle centroids examined per closest-point query
_PCG_MAX_RATIO = 10.0  # w_C steps up to this ratio reuse the previous factor (PCG)
_PCG_TOL = 1e-12
_PCG_MAXITER = 80
#: soft-marker weight relative to each marker's Schur stiffness in the w_C = 0 solve
#: (None: hard markers as in Sumner & Popović); measured on ICT in docs/transfer.md
MARKER_SOFTNESS = 0.4
#: weight of the target -> source closest-point rows (relative to w_C, per target vertex scaled
#: by ns / nt) in the closest-point steps with w_C >= SYMMETRIC_FROM; 0: source -> target only
#: (the paper); measured on ICT in docs/transfer.md
SYMMETRIC_WEIGHT = 10.0
SYMMETRIC_FROM = 500.0
#: markers not held (``hold`` False) are unknowns again in the closest-point steps, pulled
#: towards where the first fit put them with MARKER_RELEASE · w_C; measured in docs/transfer.md
MARKER_RELEASE = 1.0


def _pcg(mat, rhs, fac, x0):
    """Block preconditioned CG on ``mat x = rhs`` (n, k) with ``fac`` as preconditioner.

    Returns (x, iterations), or (None, iterations) when it did not reach the tolerance.
    """
    x = x0.copy()
    r = rhs - mat @ x
    z = fac.solve(r)
    p = z.copy()
    rz = (r * z).sum(0)
    for it in range(1, _PCG_MAXITER + 1):
        ap = mat @ p
        pap = (p * ap).sum(0)
        alpha = np.where(pap > 0, rz / np.where(pap > 0, pap, 1.0), 0.0)
        x += p * alpha
        r -= ap * alpha
        z = fac.solve(r)
        # stop on the preconditioned residual, which bounds the error in x within a factor of
        # the condition number (<= the w_C ratio); the plain residual is dominated by the
        # w_C rows and would stop before the weak identity/fourth-vertex modes converge
        xnorm = np.maximum(np.linalg.norm(x, axis=0), 1e-300)
        if (np.linalg.norm(z, axis=0) / xnorm).max() < _PCG_TOL:
            return x, it
        rz_new = (r * z).sum(0)
        beta = np.where(rz > 0, rz_new / np.where(rz > 0, rz, 1.0), 0.0)
        p = z + p * beta
        rz = rz_new
    return None, _PCG_MAXITER


@dataclass(frozen=True, eq=False)
class Correspondence:
    """Result of the correspondence phase.

    Attributes
    ----------
    deformed_source : (ns, 3) float64
        Source neutral fitted onto the target.
    triangle_pairs : (m, 2) int64
        ``[source_tri, target_tri]`` pairs, unique, sorted by target then source triangle.
    closest_source_vertex : (nt,) int64
        Nearest fitted-source vertex of every target vertex.
    closest_distance : (nt,) float64
        Its distance.
    timings : dict
    stats : dict
    """

    deformed_source: np.ndarray
    triangle_pairs: np.ndarray
    closest_source_vertex: np.ndarray
    closest_distance: np.ndarray
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def align_similarity(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares similarity (Umeyama 1991, with scale) taking ``src`` onto ``dst``.

    src, dst : (k, 3) float, k >= 3 non-collinear points.

    Returns (4, 4) float64 row-vector matrix ``M``: ``[p, 1] @ M ≈ [q, 1]``.
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or len(a) < 3:
        raise CorrespondenceError(
            f"align_similarity needs two (k, 3) arrays with k >= 3, got {a.shape} and {b.shape}")
    ma, mb = a.mean(0), b.mean(0)
    a0, b0 = a - ma, b - mb
    cov = b0.T @ a0 / len(a)
    u, s, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt  # column convention: q = c R p + t
    var = (a0 ** 2).sum() / len(a)
    if var <= 0:
        raise CorrespondenceError("align_similarity: the source points all coincide")
    c = float((s * d).sum() / var)
    t = mb - c * r @ ma
    m = np.eye(4)
    m[:3, :3] = c * r.T
    m[3, :3] = t
    return m


# --------------------------------------------------------------------------- closest points


def closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to p, all (k, 3) (Ericson, Real-Time Coll. Det.)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    denom = np.where(np.abs(denom) > 1e-300, denom, 1e-300)
    v = vb / denom
    w = vc / denom
    out = a + ab * v[:, None] + ac * w[:, None]  # interior

    def put(mask, val):
        out[mask] = val[mask]

    # edges (checked before vertices so vertex regions win)
    with np.errstate(divide="ignore", invalid="ignore"):
        m_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        put(m_ab, a + ab * np.nan_to_num(d1 / (d1 - d3))[:, None])
        m_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        put(m_ac, a + ac * np.nan_to_num(d2 / (d2 - d6))[:, None])
        m_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        t_bc = np.nan_to_num((d4 - d3) / ((d4 - d3) + (d5 - d6)))
        put(m_bc, b + (c - b) * t_bc[:, None])
    put((d1 <= 0) & (d2 <= 0), a)
    put((d3 >= 0) & (d4 <= d3), b)
    put((d6 >= 0) & (d5 <= d6), c)
    return out


def closest_points_on_mesh(
    query: np.ndarray, query_normals: np.ndarray | None, points: np.ndarray,
    triangles: np.ndarray, tri_normals: np.ndarray, max_distance: float,
    min_cos: float = 0.0, tree: cKDTree | None = None,
):
    """Closest compatible surface point of every query point.

    query : (q, 3), query_normals : (q, 3) unit or None (no normal test), points : (n, 3),
    triangles : (t, 3), tri_normals : (t, 3) unit, tree : cKDTree of the triangle centroids.

    Returns
    -------
    closest : (q, 3) float64, triangle : (q,) int64 (-1 when none), distance : (q,) float64
    (inf when none). A candidate is compatible when its normal makes an angle below
    ``arccos(min_cos)`` with the query normal and it lies within ``max_distance``.
    """
    q = np.asarray(query, dtype=np.float64)
    if tree is None:
        tree = cKDTree(points[triangles].mean(axis=1))
    k = min(_CANDIDATES, len(triangles))
    _, cand = tree.query(q, k=k)
    cand = cand.reshape(len(q), k)
    qq = np.repeat(q, k, axis=0)
    cf = cand.ravel()
    tri = triangles[cf]
    cp = closest_on_triangles(qq, points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]])
    dist = np.linalg.norm(cp - qq, axis=1).reshape(len(q), k)
    ok = dist <= max_distance
    if query_normals is not None:
        cos = (np.repeat(query_normals, k, axis=0) * tri_normals[cf]).sum(1).reshape(len(q), k)
        ok &= cos > min_cos
    dist_ok = np.where(ok, dist, np.inf)
    best = np.argmin(dist_ok, axis=1)
    rows = np.arange(len(q))
    distance = dist_ok[rows, best]
    found = np.isfinite(distance)
    closest = cp.reshape(len(q), k, 3)[rows, best]
    triangle = np.where(found, cand[rows, best], -1).astype(np.int64)
    return closest, triangle, distance


# --------------------------------------------------------------------------- triangle map


def _nearest_compatible(from_c, from_n, to_tree, to_n, min_cos, k):
    """For each ``from`` centroid, the nearest ``to`` centroid with a compatible normal (-1)."""
    k = min(k, to_tree.n)
    d, idx = to_tree.query(from_c, k=k)
    d, idx = d.reshape(len(from_c), k), idx.reshape(len(from_c), k)
    cos = np.einsum("ij,ikj->ik", from_n, to_n[idx])
    d = np.where(cos > min_cos, d, np.inf)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(from_c))
    ok = np.isfinite(d[rows, best])
    return np.where(ok, idx[rows, best], -1), d[rows, best]


def _min_altitude(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) smallest altitude of every triangle: 2 × area / longest edge."""
    p = points[triangles]
    edges = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return area2 / np.maximum(edges.max(axis=1), 1e-300)


def triangle_map(
    source_points: np.ndarray, source_triangles: np.ndarray, target_points: np.ndarray,
    target_triangles: np.ndarray, radius: float, min_cos: float = 0.0,
    max_distance: float = np.inf,
) -> np.ndarray:
    """Pairs of compatible triangles (Sumner & Popović §5, last step).

    source_points : (ns, 3) fitted source, source_triangles : (ts, 3), target_points : (nt, 3),
    target_triangles : (tt, 3), radius : centroid distance within which every compatible pair
    is kept; besides, each triangle of either mesh keeps its nearest compatible partner (if
    within ``max_distance``).

    Returns (m, 2) int64 ``[source_tri, target_tri]``, unique, sorted by target then source.
    """
    cs = source_points[source_triangles].mean(1)
    ct = target_points[target_triangles].mean(1)
    ns = triangle_normals(source_points, source_triangles)
    nt = triangle_normals(target_points, target_triangles)
    ts, tt = cKDTree(cs), cKDTree(ct)
    pairs = []
    # nearest compatible in both directions
    j, d = _nearest_compatible(ct, nt, ts, ns, min_cos, 16)
    ok = (j >= 0) & (d <= max_distance)
    pairs.append(np.stack([j[ok], np.flatnonzero(ok)], 1))
    i, d = _nearest_compatible(cs, ns, tt, nt, min_cos, 16)
    ok = (i >= 0) & (d <= max_distance)
    pairs.append(np.stack([np.flatnonzero(ok), i[ok]], 1))
    # every compatible pair within the radius
    if radius > 0:
        sdm = tt.sparse_distance_matrix(ts, radius, output_type="ndarray")
        if len(sdm):
            a = np.asarray(sdm["i"], dtype=np.int64)
            b = np.asarray(sdm["j"], dtype=np.int64)
            ok = (nt[a] * ns[b]).sum(1) > min_cos
            # local cap: a centroid closer than a third of the smallest altitude lies inside the
            # other triangle's own region, so a face mapped onto itself pairs each triangle only
            # with itself (no blur from neighbours), whatever the triangle sizes
            cap = 0.95 * np.minimum(_min_altitude(target_points, target_triangles)[a],
                                    _min_altitude(source_points, source_triangles)[b]) / 3.0
            ok &= np.asarray(sdm["v"], dtype=np.float64) < cap
            pairs.append(np.stack([b[ok], a[ok]], 1))
    p = np.concatenate(pairs).astype(np.int64)
    p = np.unique(p, axis=0)
    return p[np.lexsort((p[:, 0], p[:, 1]))]


# --------------------------------------------------------------------------- the fit


def _reverse_rows(xs, stri, tpts, tvn, max_distance, min_cos, nvar):
    """Target -> source closest-point rows: each target vertex to its closest compatible point
    on the current fitted source surface, as a barycentric combination of source vertices.

    xs : (ns, 3) current source vertices, stri : (ts, 3) valid source triangles, tpts : (nt, 3)
    target vertices, tvn : (nt, 3) their unit normals, nvar : number of unknowns.

    Returns (P (r, nvar) csr, goal (r, 3)): the energy rows ``|P x - goal|²``.
    """
    sn = triangle_normals(xs, stri)
    cp, tri, _ = closest_points_on_mesh(tpts, tvn, xs, stri, sn, max_distance, min_cos)
    ok = np.flatnonzero(tri >= 0)
    t3 = stri[tri[ok]]
    bw = barycentric(cp[ok], xs[t3[:, 0]], xs[t3[:, 1]], xs[t3[:, 2]])
    rows = np.repeat(np.arange(len(ok)), 3)
    pmat = sp.csr_matrix((bw.ravel(), (rows, t3.ravel())), shape=(len(ok), nvar))
    return pmat, tpts[ok]


def _soft_markers(fac, base, free, sm, b_base, x_fixed, tpts, ttri, tnormals, ttree, min_cos,
                  softness):
    """Markers as soft constraints of the ``w_C = 0`` energy, re-snapped onto the target.

    fac : factor of ``base[free][:, free]``; base : (nvar, nvar) normal matrix; free : (nf,)
    free unknowns; sm : (k,) marker vertices; b_base : (nvar, 3) right-hand side;
    x_fixed : (k, 3) marker positions on the target; tpts, ttri, tnormals, ttree: the target.

    Eliminating the free unknowns leaves ``S x_m = r`` on the markers (``S`` the (k, k) Schur
    complement, ``x_f = y_f - G x_m``); soft markers solve ``(S + W) x_m = r + W x_fixed`` with
    ``W = softness · diag(S)``. Returns new marker positions (k, 3) on the target surface (the
    closest point of the soft solution), the free unknowns (nf, 3) held by them, and the
    displacement of every marker (k,).
    """
    m_fm = base[free][:, sm].toarray()  # (nf, k)
    g = fac.solve(m_fm)
    s_mat = base[sm][:, sm].toarray() - m_fm.T @ g
    s_mat = 0.5 * (s_mat + s_mat.T)
    y_f = fac.solve(np.ascontiguousarray(b_base[free]))
    r = b_base[sm] - m_fm.T @ y_f
    w = softness * np.diag(s_mat)
    x_m = np.linalg.solve(s_mat + np.diag(w), r + w[:, None] * x_fixed)
    cp, ctri, _ = closest_points_on_mesh(x_m, None, tpts, ttri, tnormals, np.inf, min_cos, ttree)
    new = np.where((ctri >= 0)[:, None], cp, x_fixed)
    return new, y_f - g @ new, np.linalg.norm(new - x_fixed, axis=1)



def _check_markers(source, target, sm, tm, hold=None):
    sm = np.asarray(sm).ravel()
    tm = np.asarray(tm).ravel()
    names = f"{source.name} -> {target.name}"
    if sm.shape != tm.shape:
        raise CorrespondenceError(
            f"{sm.size} source markers but {tm.size} target markers; give one target vertex "
            "per source marker", prim=names)
    if not (np.issubdtype(sm.dtype, np.integer) or sm.size == 0) or not (
            np.issubdtype(tm.dtype, np.integer) or tm.size == 0):
        raise CorrespondenceError("marker ids must be integers", prim=names)
    sm, tm = sm.astype(np.int64), tm.astype(np.int64)
    keep = (sm >= 0) & (tm >= 0)  # -1 = unused landmark
    if ((sm >= source.n_points) | (tm >= target.n_points)).any():
        raise CorrespondenceError(
            f"marker ids out of range (source has {source.n_points} points, target "
            f"{target.n_points}); the landmarks do not belong to these meshes", prim=names)
    if hold is None:
        hold = np.ones(sm.shape, dtype=bool)
    hold = np.asarray(hold, dtype=bool).ravel()
    if hold.shape != sm.shape:
        raise CorrespondenceError(f"hold must be one flag per marker ({sm.size}), got "
                                  f"{hold.size}", prim=names)
    sm, tm, hold = sm[keep], tm[keep], hold[keep]
    if len(np.unique(sm)) != len(sm) or len(np.unique(tm)) != len(tm):
        raise CorrespondenceError(
            "duplicate marker vertices (two landmarks on one vertex); re-run the landmark "
            "refinement or drop the duplicates", prim=names)
    if len(sm) < MIN_MARKERS:
        raise CorrespondenceError(
            f"only {len(sm)} usable markers, at least {MIN_MARKERS} are needed; check the "
            "landmark detection on both faces", prim=names)
    return sm, tm, hold


def build_correspondence(
    source: FaceMesh, target: FaceMesh, source_markers: np.ndarray, target_markers: np.ndarray,
    config: CorrespondenceConfig | None = None, progress=None, solver: str = "auto",
    hold: np.ndarray | None = None,
) -> Correspondence:
    """Fit the source neutral onto the target and build the triangle map.

    Parameters
    ----------
    source, target : FaceMesh
        In one canonical space (source aligned onto the target).
    source_markers, target_markers : (k,) int
        Marker vertex ids (pairs with a -1 are ignored).
    config : CorrespondenceConfig
    progress : callable(stage: str, done: int, total: int), optional
    solver : str
        ``auto``, ``cholmod`` or ``superlu``.
    hold : (k,) bool, optional
        Per marker pair: held on its target point to the end (True, the default for all, as in
        the paper) or released from the first closest-point step on (``MARKER_RELEASE``).

    Raises
    ------
    CorrespondenceError
        Too few / duplicate / out-of-range markers, or a non-finite solve.
    """
    cfg = config or CorrespondenceConfig()
    names = f"{source.name} -> {target.name}"
    sm, tm, hold = _check_markers(source, target, source_markers, target_markers, hold)
    timings: dict = {}
    t0 = time.perf_counter()
    ps, ts = source.points, source.triangles
    ns, nts = len(ps), len(ts)
    nvar = ns + nts
    a, valid = gradient_operator(ps, ts)
    adj = triangle_adjacency(ts)
    adj = adj[valid[adj[:, 0]] & valid[adj[:, 1]]]
    na = len(adj)
    diff = sp.csr_matrix(
        (np.r_[np.ones(na), -np.ones(na)], (np.r_[np.arange(na), np.arange(na)],
                                           np.r_[adj[:, 0], adj[:, 1]])), shape=(na, nts))
    da = sp.kron(diff, sp.eye(3), format="csr") @ a
    m_s = (da.T @ da).tocsr()
    m_i = (a.T @ a).tocsr()
    eye_rhs = np.tile(np.eye(3), (nts, 1))  # row 3j+k, column d: delta_dk
    eye_rhs[np.repeat(~valid, 3)] = 0.0
    b_i = a.T @ eye_rhs  # (nvar, 3)
    base = cfg.smoothness_weight * m_s + cfg.identity_weight * m_i
    diag_scale = float(np.abs(base.diagonal()).mean()) or 1.0
    # tiny pull to the rest shape: keeps marker-less components and unused points determined
    eps = 1e-9 * diag_scale
    x0 = np.concatenate([ps, fourth_vertices(ps, ts)])
    vmask = np.zeros(nvar)
    vmask[:ns] = 1.0
    base = (base + sp.diags(eps * vmask)).tocsr()
    b_base = cfg.identity_weight * b_i + eps * vmask[:, None] * x0
    fixed = np.zeros(nvar, dtype=bool)
    fixed[sm] = True
    free = np.flatnonzero(~fixed)
    x_fixed = target.points[tm]
    base_ff = base[free][:, free].tocsc()
    coupling = base[free][:, sm] @ x_fixed  # (nfree, 3)
    timings["build_s"] = time.perf_counter() - t0

    tpts, ttri = target.points, target.triangles
    tvalid = np.linalg.norm(triangle_normals(tpts, ttri, normalize=False), axis=1) > 0
    ttri_v = ttri[tvalid]
    tnormals = triangle_normals(tpts, ttri_v)
    ttree = cKDTree(tpts[ttri_v].mean(1))
    min_cos = float(np.cos(np.deg2rad(cfg.normal_angle_deg)))
    schedule = (0.0,) + tuple(float(w) for w in cfg.closest_weights)
    tvn = target.vertex_normals(tpts)
    stri_v = ts[valid]
    # per target vertex, so the two directions weigh alike whatever the resolution ratio
    sym_scale = SYMMETRIC_WEIGHT * ns / max(target.n_points, 1)
    x = x0.copy()
    x[sm] = x_fixed
    moved = np.zeros(len(sm))
    steps = []
    fac, prev_w = None, 0.0
    t_fact = t_solve = t_closest = 0.0
    fixed_ids, fixed_x = sm, x_fixed  # the vertices eliminated from the system
    rel_ids = sm[~hold]
    rel_x = None
    for it, w_c in enumerate(schedule):
        if progress:
            progress("correspondence", it, len(schedule))
        if w_c > 0 and rel_x is None and len(rel_ids) and MARKER_RELEASE is not None:
            # the markers not held become unknowns from the first closest-point step on
            rel_x = x_fixed[~hold]
            fixed_ids, fixed_x = sm[hold], x_fixed[hold]
            keep_fixed = np.zeros(nvar, dtype=bool)
            keep_fixed[fixed_ids] = True
            free = np.flatnonzero(~keep_fixed)
            base_ff = base[free][:, free].tocsc()
            coupling = base[free][:, fixed_ids] @ fixed_x
            fac, prev_w = None, 0.0  # another system: factor it afresh
        diag = np.zeros(nvar)
        rhs_c = np.zeros((nvar, 3))
        matched = 0
        mean_d = 0.0
        if rel_x is not None:
            diag[rel_ids] = MARKER_RELEASE * w_c
            rhs_c[rel_ids] = MARKER_RELEASE * w_c * rel_x
        if w_c > 0:
            tc = time.perf_counter()
            vn = source.vertex_normals(x[:ns])
            cp, ctri, cd = closest_points_on_mesh(
                x[:ns], vn, tpts, ttri_v, tnormals, cfg.max_distance, min_cos, ttree)
            ok = ctri >= 0
            diag[:ns][ok] += w_c
            rhs_c[:ns][ok] += w_c * cp[ok]
            matched = int(ok.sum())
            mean_d = float(cd[ok].mean()) if matched else float("nan")
            t_closest += time.perf_counter() - tc
        tf = time.perf_counter()
        mat = (base_ff + sp.diags(diag[free])).tocsr() if w_c > 0 else base_ff
        rhs = (b_base + rhs_c)[free] - coupling
        n_rev = 0
        if w_c > 0 and SYMMETRIC_WEIGHT and w_c >= SYMMETRIC_FROM:
            # symmetric closest points: the target's vertices pull the fitted source surface
            # too (rows inside source triangles: within the existing sparsity pattern)
            tc = time.perf_counter()
            pmat, goal = _reverse_rows(x[:ns], stri_v, tpts, tvn, cfg.max_distance, min_cos,
                                       nvar)
            n_rev = pmat.shape[0]
            wr = w_c * sym_scale
            p_f = pmat[:, free]
            mat = (mat + wr * (p_f.T @ p_f)).tocsr()
            rhs = rhs + wr * (p_f.T @ (goal - pmat[:, fixed_ids] @ fixed_x))
            t_closest += time.perf_counter() - tc
            tf = time.perf_counter()
        xf, how = None, "factor"
        small = prev_w == 0 and w_c <= 0.01 * diag_scale
        if fac is not None and w_c > 0 and (small or (
                prev_w > 0 and w_c / prev_w <= _PCG_MAX_RATIO)):
            # M(w2) <= (w2/w1) M(w1): the previous factor preconditions CG with a condition
            # number <= w2/w1, a few solves instead of a factorization
            xf, iters = _pcg(mat, rhs, fac, x[free])
            how = f"pcg:{iters}" if xf is not None else "factor"
        if xf is None:
            try:
                fac = factorize(mat, solver)
            except (RuntimeError, ValueError) as exc:  # CHOLMOD: "not positive definite"
                raise CorrespondenceError(
                    f"the correspondence system could not be factored at w_C = {w_c} ({exc}); "
                    "the source mesh may have degenerate or duplicated triangles", prim=names
                ) from exc
            t_fact += time.perf_counter() - tf
            ts_ = time.perf_counter()
            xf = fac.solve(rhs)
            t_solve += time.perf_counter() - ts_
            prev_w = w_c
        else:
            t_solve += time.perf_counter() - tf
        if it == 0 and MARKER_SOFTNESS is not None:
            x_fixed, xf, moved = _soft_markers(
                fac, base, free, sm, b_base, x_fixed, tpts, ttri_v, tnormals, ttree, min_cos,
                MARKER_SOFTNESS)
            fixed_x = x_fixed
            coupling = base[free][:, sm] @ x_fixed
            rhs = b_base[free] - coupling
            x[sm] = x_fixed
        if not np.isfinite(xf).all():
            raise CorrespondenceError(
                f"the correspondence solve gave non-finite positions at w_C = {w_c}; the source "
                "mesh may have degenerate triangles or markers far off the target", prim=names)
        x[free] = xf
        resid = float(np.abs(mat @ xf - rhs).max() / max(np.abs(rhs).max(), 1e-300))
        steps.append({"w_c": w_c, "matched": matched, "reverse_matched": n_rev,
                      "mean_closest_distance": mean_d,
                      "solve": how, "residual": resid})
        log.debug("correspondence %s: w_C=%g matched %d/%d vertices (mean distance %.4g)",
                  names, w_c, matched, ns, mean_d)
    deformed = x[:ns].copy()
    if progress:
        progress("correspondence", len(schedule), len(schedule))

    tm0 = time.perf_counter()
    edge = np.concatenate([
        np.linalg.norm(tpts[ttri_v[:, i]] - tpts[ttri_v[:, (i + 1) % 3]], axis=1)
        for i in range(3)])
    sedge = np.concatenate([
        np.linalg.norm(deformed[ts[:, i]] - deformed[ts[:, (i + 1) % 3]], axis=1)
        for i in range(3)])
    radius = 0.25 * max(float(np.median(edge)), float(np.median(sedge)))
    tri_idx = np.flatnonzero(tvalid)
    pairs = triangle_map(deformed, ts[valid], tpts, ttri_v, radius, min_cos, cfg.max_distance)
    pairs = np.stack([np.flatnonzero(valid)[pairs[:, 0]], tri_idx[pairs[:, 1]]], 1)
    d, cv = cKDTree(deformed).query(tpts)
    timings["triangle_map_s"] = time.perf_counter() - tm0
    timings.update(factorize_s=t_fact, solve_s=t_solve, closest_s=t_closest,
                   total_s=time.perf_counter() - t0)
    if len(pairs) == 0:
        raise CorrespondenceError(
            "no source triangle lies near a target triangle with a compatible normal; the "
            "faces are not aligned (check the landmarks)", prim=names)
    covered = np.zeros(len(ttri), dtype=bool)
    covered[pairs[:, 1]] = True
    stats = {
        "markers": int(len(sm)), "source_vertices": ns, "target_vertices": target.n_points,
        "unknowns": int(len(free)), "pairs": int(len(pairs)),
        "target_triangles_covered": float(covered.mean()),
        "marker_residual": float(np.linalg.norm(deformed[sm] - x_fixed, axis=1).max()),
        "markers_released": int(len(rel_ids)) if rel_x is not None else 0,
        "marker_softness": MARKER_SOFTNESS, "symmetric_weight": SYMMETRIC_WEIGHT,
        "marker_moved_max": float(moved.max()), "marker_moved_median": float(np.median(moved)),
        "mean_closest_distance": float(d.mean()), "steps": steps, "radius": radius,
    }
    return Correspondence(deformed, pairs, cv.astype(np.int64), d.astype(np.float64),
                          timings, stats)
