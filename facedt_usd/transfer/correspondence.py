"""Correspondence phase of Sumner & Popović 2004 (§5): fit the source neutral onto the target.

Both meshes are in one canonical space (the source already aligned onto the target, e.g. with
:func:`align_similarity` on the landmark pairs). The unknowns are the source vertices (and,
for the last ``fourth_vertex_steps`` steps of the schedule, the paper's fourth vertices of its
triangles too); source marker vertex ``k`` is held on (near) target marker vertex ``k``
(eliminated from the system; see "Marker noise" below). The energy

    w_S · E_smooth (adjacent triangles deform alike) + w_I · E_identity (affine maps near I)
    + w_C · E_closest (each source vertex to its closest compatible target surface point)

is minimized first with ``w_C = 0`` and then once per entry of the ``w_C`` schedule, with the
closest points recomputed each time. Vertex-only steps (``fourth_vertex_steps`` below the
schedule's length; the default: every closest-point step, the soft-marker ``w_C = 0`` step on
the paper's unknowns by ``fourth_vertex_first``) take each triangle's in-plane affine map
(:func:`~facedt_usd.transfer.sparse.surface_gradient_operator`) and measure both terms on the
displacement's gradient, so the rest shape is the exact minimum: a third of the unknowns and a
sparser matrix, about 5x cheaper to factor (docs/transfer.md and docs/performance.md have what
it costs in accuracy). ``w_C`` only adds to the diagonal of the vertex block,
so the normal matrix's structure and its smoothness/identity part are built once; each step
only adds a diagonal. A step whose ``w_C`` is at most ``factor_reuse_ratio`` × the last factored
one (or below 1 % of the mean diagonal after the ``w_C = 0`` factor) is solved by block CG
preconditioned with that factor; other steps refactor.

Marker noise: landmarks detected on a render sit about one edge (a few mm) off their true
vertices, and a hard marker bakes that error into the fitted source. So the first solve
(``w_C = 0``: smoothness and identity only) treats the markers as **soft** constraints: through
the Schur complement ``S`` of the marker vertices in the already factored system (one
k-column solve, no new factorization), marker ``k`` gets weight ``marker_softness · S_kk`` (its
own stiffness when the others are held), so a marker inconsistent with a smooth deformation of
the others gives way about halfway while consistent ones barely move. The markers are then
re-snapped to the target surface where that soft fit puts them and held there (hard, as in the
paper) for the closest-point steps. ``marker_softness <= 0`` is the paper's hard markers.
Markers whose ``hold`` flag is False (the pipeline: detected landmarks; authored ids are held)
are released after that first solve: unknowns again, pulled towards their re-snapped positions
with ``marker_release · w_C`` alongside the closest-point term, so the detector's error does not
stay baked into the fit (the system changes once: one more factorization).

Symmetric closest points: in the steps with ``w_C >= symmetric_from`` every target vertex (of
an evenly spread subset, one per ``symmetric_cell`` source edges: all of them unless the target
is much finer than the source) also pulls its closest compatible point on the current fitted
source surface (a barycentric row over one source triangle, weight
``symmetric_weight · w_C · ns / n_pulling``), so the fit follows target features no source
vertex projects onto; same sparsity pattern, face onto itself still exact.
The triangle map then pairs source and target triangles whose centroids are close
with normals less than 90° apart, in both directions.

Every weight named here is a key of :class:`~facedt_usd.config.CorrespondenceConfig`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from facedt_usd.config import CorrespondenceConfig
from facedt_usd.errors import CorrespondenceError
from facedt_usd.geometry import (
    barycentric,
    centroid_radii,
    closest_points_on_mesh,
    edge_lengths,
    fourth_vertices,
    knn,
    min_altitude,
    spread_subset,
    triangle_normals,
)
from facedt_usd.mesh import FaceMesh, unique_rows
from facedt_usd.transfer.sparse import (
    factorize,
    gradient_operator,
    surface_gradient_operator,
    triangle_adjacency,
)

__all__ = ["Correspondence", "align_similarity", "build_correspondence", "triangle_map"]

log = logging.getLogger(__name__)

_PCG_TOL = 1e-12  # PCG stops at this preconditioned residual relative to x
_PCG_MAXITER = 80  # ... or refactors after this many iterations


def _pcg(mat, rhs, fac, x0, tol=_PCG_TOL):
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
        if (np.linalg.norm(z, axis=0) / xnorm).max() < tol:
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


# --------------------------------------------------------------------------- triangle map


_BLOCK = 32768  # centroids per block of the nearest-compatible search (bounds temporaries)


def _nearest_compatible(from_c, from_n, to_tree, to_n, min_cos, k):
    """For each ``from`` centroid, the nearest ``to`` centroid with a compatible normal (-1).

    from_c, from_n : (m, 3); to_n : (t, 3). Returns (m,) int64 index and (m,) distance,
    searched in blocks of centroids so the (block, k, 3) temporaries stay small.
    """
    k = min(k, to_tree.n)
    out_i = np.empty(len(from_c), dtype=np.int64)
    out_d = np.empty(len(from_c))
    for lo in range(0, len(from_c), _BLOCK):
        hi = min(lo + _BLOCK, len(from_c))
        d, idx = knn(to_tree, from_c[lo:hi], k)
        d, idx = d.reshape(hi - lo, k), idx.reshape(hi - lo, k)
        cos = np.einsum("ij,ikj->ik", from_n[lo:hi], to_n[idx])
        d = np.where(cos > min_cos, d, np.inf)
        best = np.argmin(d, axis=1)
        rows = np.arange(hi - lo)
        ok = np.isfinite(d[rows, best])
        out_i[lo:hi] = np.where(ok, idx[rows, best], -1)
        out_d[lo:hi] = d[rows, best]
    return out_i, out_d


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
            cap = 0.95 * np.minimum(min_altitude(target_points, target_triangles)[a],
                                    min_altitude(source_points, source_triangles)[b]) / 3.0
            ok &= np.asarray(sdm["v"], dtype=np.float64) < cap
            pairs.append(np.stack([b[ok], a[ok]], 1))
    p = np.concatenate(pairs).astype(np.int64)
    p = unique_rows(p)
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
    m_mf = base[sm][:, free]  # (k, nf) sparse: its products stay sparse x dense
    g = fac.solve(m_mf.T.toarray(order="C"))  # (nf, k), laid out as the solver reads it
    s_mat = base[sm][:, sm].toarray() - m_mf @ g
    s_mat = 0.5 * (s_mat + s_mat.T)
    y_f = fac.solve(np.ascontiguousarray(b_base[free]))
    r = b_base[sm] - m_mf @ y_f
    w = softness * np.diag(s_mat)
    x_m = np.linalg.solve(s_mat + np.diag(w), r + w[:, None] * x_fixed)
    cp, ctri, _ = closest_points_on_mesh(x_m, None, tpts, ttri, tnormals, np.inf, min_cos, ttree)
    new = np.where((ctri >= 0)[:, None], cp, x_fixed)
    return new, y_f - g @ new, np.linalg.norm(new - x_fixed, axis=1)


def _check_markers(source, target, sm, tm, hold, min_markers):
    """Validated marker pairs: (sm (k,), tm (k,), hold (k,)) without the ``-1`` pairs."""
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
    if len(sm) < min_markers:
        raise CorrespondenceError(
            f"only {len(sm)} usable markers, at least {min_markers} are needed; check the "
            "landmark detection on both faces", prim=names)
    return sm, tm, hold




@dataclass
class _System:
    """The parts of the fit's normal matrix built once (the ``w_C = 0`` energy).

    base : (nvar, nvar) csr smoothness + identity (+ a vanishing pull to rest on the vertices);
    b_base : (nvar, 3) its right-hand side; x0 : (nvar, 3) rest vertices and fourth vertices;
    valid : (ts,) source triangles with an invertible frame; diag_scale : mean |diagonal|.
    """

    base: sp.csr_matrix
    b_base: np.ndarray
    x0: np.ndarray
    valid: np.ndarray
    diag_scale: float
    ns: int
    nvar: int
    fourth: bool = True


def _build_system(source: FaceMesh, cfg: CorrespondenceConfig, fourth: bool = True,
                  adjacency: np.ndarray | None = None) -> _System:
    """Smoothness and identity blocks of the energy over the source's vertices + fourth
    vertices (Sumner & Popović §5), or over the vertices alone with the in-plane maps of
    :func:`~facedt_usd.transfer.sparse.surface_gradient_operator` (``fourth=False``).
    ``adjacency``: the source's :func:`triangle_adjacency` when the caller has it."""
    ps, ts = source.points, source.triangles
    ns, nts = len(ps), len(ts)
    nvar = ns + nts if fourth else ns
    a, valid = (gradient_operator if fourth else surface_gradient_operator)(ps, ts)
    adj = triangle_adjacency(ts) if adjacency is None else adjacency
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
    x0 = np.concatenate([ps, fourth_vertices(ps, ts)]) if fourth else ps.astype(np.float64)
    vmask = np.zeros(nvar)
    vmask[:ns] = 1.0
    base = (base + sp.diags(eps * vmask)).tocsr()
    if fourth:
        b_base = cfg.identity_weight * b_i + eps * vmask[:, None] * x0
    else:
        # in-plane maps of a curved surface differ from triangle to triangle at rest: measure
        # both terms on the displacement's gradient instead (T_j - T_j(rest)), so the rest
        # shape stays the exact minimum
        b_base = base @ x0
    return _System(base, b_base, x0, valid, diag_scale, ns, nvar, fourth)


@dataclass
class _Surface:
    """The target as the closest-point steps see it (valid triangles only).

    points : (nt, 3); tvalid : (tt,) triangles with a non-zero area; tri : (tv, 3) those;
    normals : (tv, 3) unit; tree : cKDTree of their centroids; vertex_normals : (nt, 3);
    radii : (tv,) their :func:`~facedt_usd.geometry.centroid_radii` (the closest-point bounds);
    spread : (r,) int64 the target vertices whose symmetric rows pull (``symmetric_cell``).
    """

    points: np.ndarray
    tvalid: np.ndarray
    tri: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    vertex_normals: np.ndarray
    radii: np.ndarray
    spread: np.ndarray | None = None  # target vertices of the symmetric rows (chosen once)


def _target_surface(target: FaceMesh) -> _Surface:
    tpts, ttri = target.points, target.triangles
    tvalid = np.linalg.norm(triangle_normals(tpts, ttri, normalize=False), axis=1) > 0
    ttri_v = ttri[tvalid]
    tree = cKDTree(tpts[ttri_v].mean(1))
    return _Surface(tpts, tvalid, ttri_v, triangle_normals(tpts, ttri_v), tree,
                    target.vertex_normals(tpts), centroid_radii(tpts, ttri_v, tree.data))


class _Fit:
    """State of the fit through the ``w_C`` schedule: unknowns, which are eliminated, factor.

    x : (nvar, 3) current vertices + fourth vertices; free : unknowns solved for; fixed_ids,
    fixed_x : eliminated marker vertices and their positions; x_fixed : (k, 3) positions of all
    markers (re-snapped after the soft first solve); rel_ids / rel_x : released markers and
    where they are pulled to (None until released).
    """

    def __init__(self, system: _System, sm, tm_points, hold):
        self.system = system
        self.sm, self.hold = sm, hold
        self.x = system.x0.copy()
        self.x[sm] = tm_points
        self.x_fixed = tm_points
        self.moved = np.zeros(len(sm))
        self.rel_ids = sm[~hold]
        self.rel_x = None
        self.fac, self.prev_w = None, 0.0
        self.times = {"factorize_s": 0.0, "solve_s": 0.0, "closest_s": 0.0}
        self.steps: list = []
        self._eliminate(sm, tm_points)

    def _eliminate(self, ids, pos):
        """Hold vertices ``ids`` at ``pos`` (eliminated); everything else is free."""
        base = self.system.base
        self.fixed_ids, self.fixed_x = ids, pos
        fixed = np.zeros(self.system.nvar, dtype=bool)
        fixed[ids] = True
        self.free = np.flatnonzero(~fixed)
        self.base_ff = base[self.free][:, self.free].tocsc()
        self.coupling = base[self.free][:, ids] @ pos  # (nfree, 3)

    def switch(self, system: _System, triangles, eliminate=True):
        """Carry the fit over to ``system`` (the same vertices, fourth vertices added from
        the current surface or dropped); the held markers stay eliminated (``eliminate=False``
        when :meth:`release` follows at once and eliminates them itself)."""
        ns = system.ns
        xv = self.x[:ns]
        self.system = system
        self.x = np.concatenate([xv, fourth_vertices(xv, triangles)]) if system.fourth \
            else xv.copy()
        if eliminate:
            self._eliminate(self.fixed_ids, self.fixed_x)
        self.fac, self.prev_w = None, 0.0

    def releases_at(self, w_c: float) -> bool:
        """Whether the step at weight ``w_c`` releases the markers not held."""
        return w_c > 0 and self.rel_x is None and len(self.rel_ids) > 0

    def release(self):
        """The markers not held become unknowns from the first closest-point step on."""
        self.rel_x = self.x_fixed[~self.hold]
        self._eliminate(self.sm[self.hold], self.x_fixed[self.hold])
        self.fac, self.prev_w = None, 0.0  # another system: factor it afresh


def _closest_terms(fit: _Fit, source: FaceMesh, surf: _Surface, cfg, w_c, min_cos):
    """Diagonal (nvar,) and right-hand side (nvar, 3) of the released-marker and source ->
    target closest-point terms at weight ``w_c``; matched count and mean distance."""
    ns = fit.system.ns
    diag = np.zeros(fit.system.nvar)
    rhs_c = np.zeros((fit.system.nvar, 3))
    matched, mean_d = 0, 0.0
    if fit.rel_x is not None:
        diag[fit.rel_ids] = cfg.marker_release * w_c
        rhs_c[fit.rel_ids] = cfg.marker_release * w_c * fit.rel_x
    if w_c > 0:
        tc = time.perf_counter()
        vn = source.vertex_normals(fit.x[:ns])
        cp, ctri, cd = closest_points_on_mesh(
            fit.x[:ns], vn, surf.points, surf.tri, surf.normals, cfg.max_distance, min_cos,
            surf.tree, surf.radii)
        ok = ctri >= 0
        diag[:ns][ok] += w_c
        rhs_c[:ns][ok] += w_c * cp[ok]
        matched = int(ok.sum())
        mean_d = float(cd[ok].mean()) if matched else float("nan")
        fit.times["closest_s"] += time.perf_counter() - tc
    return diag, rhs_c, matched, mean_d


def _symmetric_terms(fit: _Fit, source: FaceMesh, surf: _Surface, cfg, w_c, min_cos,
                     mat, rhs):
    """Add the target -> source closest-point rows to ``mat`` and ``rhs`` (their count)."""
    tc = time.perf_counter()
    ns = fit.system.ns
    if surf.spread is None:  # the target vertices that pull: evenly spread, chosen once
        cell = cfg.symmetric_cell * float(np.median(edge_lengths(source.points,
                                                                 source.triangles)))
        surf.spread = spread_subset(surf.points, cell)
    ids = surf.spread
    pmat, goal = _reverse_rows(fit.x[:ns], source.triangles[fit.system.valid], surf.points[ids],
                               surf.vertex_normals[ids], cfg.max_distance, min_cos,
                               fit.system.nvar)
    # per target vertex, so the two directions weigh alike whatever the resolution ratio
    wr = w_c * (cfg.symmetric_weight * ns / max(len(ids), 1))
    p_f = pmat[:, fit.free]
    mat = (mat + wr * (p_f.T @ p_f)).tocsr()
    rhs = rhs + wr * (p_f.T @ (goal - pmat[:, fit.fixed_ids] @ fit.fixed_x))
    fit.times["closest_s"] += time.perf_counter() - tc
    return mat, rhs, pmat.shape[0]


def _solve_step(fit: _Fit, mat, rhs, w_c, cfg, solver, names, solve=True):
    """Solve one step: CG preconditioned with the last factor when ``w_c`` is close enough to
    the last factored weight, else a new factorization. Returns (x_free, how); x_free is None
    with ``solve=False`` (only the factor is wanted: the soft-marker step solves itself)."""
    tf = time.perf_counter()
    xf, how = None, "factor"
    ratio = cfg.factor_reuse_ratio
    # a small diagonal added to the w_C = 0 factor's matrix (not yet the symmetric rows, which
    # are not a diagonal: from the w_C = 0 factor CG took 80+ iterations on them)
    small = (fit.prev_w == 0 and w_c <= 0.01 * fit.system.diag_scale and ratio > 0
             and not (cfg.symmetric_weight and w_c >= cfg.symmetric_from))
    if fit.fac is not None and w_c > 0 and (small or (
            fit.prev_w > 0 and w_c / fit.prev_w <= ratio)):
        # M(w2) <= (w2/w1) M(w1): the previous factor preconditions CG with a condition
        # number <= w2/w1, a few solves instead of a factorization
        xf, iters = _pcg(mat, rhs, fit.fac, fit.x[fit.free])
        how = f"pcg:{iters}" if xf is not None else "factor"
    if xf is None:
        try:
            fit.fac = factorize(mat, solver)
        except (RuntimeError, ValueError) as exc:  # CHOLMOD: "not positive definite"
            raise CorrespondenceError(
                f"the correspondence system could not be factored at w_C = {w_c} ({exc}); "
                "the source mesh may have degenerate or duplicated triangles", prim=names
            ) from exc
        fit.times["factorize_s"] += time.perf_counter() - tf
        ts_ = time.perf_counter()
        xf = fit.fac.solve(rhs) if solve else None
        fit.times["solve_s"] += time.perf_counter() - ts_
        fit.prev_w = w_c
    else:
        fit.times["solve_s"] += time.perf_counter() - tf
    return xf, how


def _run_step(fit: _Fit, source, surf, cfg, w_c, first, min_cos, solver, names):
    """One entry of the ``w_C`` schedule: closest points, assembly, solve, bookkeeping."""
    system = fit.system
    if fit.releases_at(w_c):
        fit.release()
    diag, rhs_c, matched, mean_d = _closest_terms(fit, source, surf, cfg, w_c, min_cos)
    mat = (fit.base_ff + sp.diags(diag[fit.free])).tocsr() if w_c > 0 else fit.base_ff
    rhs = (system.b_base + rhs_c)[fit.free] - fit.coupling
    n_rev = 0
    if w_c > 0 and cfg.symmetric_weight and w_c >= cfg.symmetric_from:
        # symmetric closest points: the target's vertices pull the fitted source surface too
        # (rows inside source triangles: within the existing sparsity pattern)
        mat, rhs, n_rev = _symmetric_terms(fit, source, surf, cfg, w_c, min_cos, mat, rhs)
    soft = first and cfg.marker_softness > 0
    xf, how = _solve_step(fit, mat, rhs, w_c, cfg, solver, names, solve=not soft)
    if soft:
        ts_ = time.perf_counter()
        fit.x_fixed, xf, fit.moved = _soft_markers(
            fit.fac, system.base, fit.free, fit.sm, system.b_base, fit.x_fixed, surf.points,
            surf.tri, surf.normals, surf.tree, min_cos, cfg.marker_softness)
        fit.fixed_x = fit.x_fixed
        fit.coupling = system.base[fit.free][:, fit.sm] @ fit.x_fixed
        rhs = system.b_base[fit.free] - fit.coupling
        fit.x[fit.sm] = fit.x_fixed
        fit.times["solve_s"] += time.perf_counter() - ts_
    if not np.isfinite(xf).all():
        raise CorrespondenceError(
            f"the correspondence solve gave non-finite positions at w_C = {w_c}; the source "
            "mesh may have degenerate triangles or markers far off the target", prim=names)
    fit.x[fit.free] = xf
    resid = float(np.abs(mat @ xf - rhs).max() / max(np.abs(rhs).max(), 1e-300))
    fit.steps.append({"w_c": w_c, "matched": matched, "reverse_matched": n_rev,
                      "mean_closest_distance": mean_d, "solve": how, "residual": resid})
    log.debug("correspondence %s: w_C=%g matched %d/%d vertices (mean distance %.4g)",
              names, w_c, matched, system.ns, mean_d)


def _map_triangles(source: FaceMesh, deformed, surf: _Surface, valid, cfg, min_cos, names):
    """Triangle pairs (m, 2) in the meshes' own numbering, the radius used, and the target
    vertices' nearest fitted-source vertices and distances."""
    ts = source.triangles
    edge = edge_lengths(surf.points, surf.tri)
    sedge = edge_lengths(deformed, ts)
    radius = 0.25 * max(float(np.median(edge)), float(np.median(sedge)))
    tri_idx = np.flatnonzero(surf.tvalid)
    pairs = triangle_map(deformed, ts[valid], surf.points, surf.tri, radius, min_cos,
                         cfg.max_distance)
    pairs = np.stack([np.flatnonzero(valid)[pairs[:, 0]], tri_idx[pairs[:, 1]]], 1)
    d, cv = knn(cKDTree(deformed), surf.points)
    if len(pairs) == 0:
        raise CorrespondenceError(
            "no source triangle lies near a target triangle with a compatible normal; the "
            "faces are not aligned (check the landmarks)", prim=names)
    return pairs, radius, d, cv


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
        the paper) or released from the first closest-point step on (``marker_release``).

    Raises
    ------
    CorrespondenceError
        Too few / duplicate / out-of-range markers, or a non-finite solve.
    """
    cfg = config or CorrespondenceConfig()
    names = f"{source.name} -> {target.name}"
    sm, tm, hold = _check_markers(source, target, source_markers, target_markers, hold,
                                  cfg.min_markers)
    timings: dict = {}
    t0 = time.perf_counter()
    schedule = (0.0,) + tuple(float(w) for w in cfg.closest_weights)
    # the last fourth_vertex_steps steps on the paper's system, the steps before vertex-only
    # (and the soft-marker w_C = 0 step with fourth_vertex_first)
    fourth = [it >= len(schedule) - cfg.fourth_vertex_steps or (it == 0 and cfg.fourth_vertex_first)
              for it in range(len(schedule))]
    adjacency = triangle_adjacency(source.triangles)  # both kinds of system use it
    system = _build_system(source, cfg, fourth[0], adjacency)
    fit = _Fit(system, sm, target.points[tm], hold)
    timings["build_s"] = time.perf_counter() - t0

    surf = _target_surface(target)
    min_cos = float(np.cos(np.deg2rad(cfg.normal_angle_deg)))
    for it, w_c in enumerate(schedule):
        if progress:
            progress("correspondence", it, len(schedule))
        if fourth[it] != fit.system.fourth:
            tb = time.perf_counter()
            fit.switch(_build_system(source, cfg, fourth[it], adjacency), source.triangles,
                       eliminate=not fit.releases_at(w_c))
            timings["build_s"] += time.perf_counter() - tb
        _run_step(fit, source, surf, cfg, w_c, it == 0, min_cos, solver, names)
    system = fit.system
    deformed = fit.x[:system.ns].copy()
    if progress:
        progress("correspondence", len(schedule), len(schedule))

    tm0 = time.perf_counter()
    pairs, radius, d, cv = _map_triangles(source, deformed, surf, system.valid, cfg, min_cos,
                                          names)
    timings["triangle_map_s"] = time.perf_counter() - tm0
    timings.update(fit.times, total_s=time.perf_counter() - t0)
    covered = np.zeros(len(target.triangles), dtype=bool)
    covered[pairs[:, 1]] = True
    stats = {
        "markers": int(len(sm)), "source_vertices": system.ns,
        "target_vertices": target.n_points,
        "unknowns": int(len(fit.free)), "pairs": int(len(pairs)),
        "target_triangles_covered": float(covered.mean()),
        "marker_residual": float(np.linalg.norm(deformed[sm] - fit.x_fixed, axis=1).max()),
        "markers_released": int(len(fit.rel_ids)) if fit.rel_x is not None else 0,
        "marker_softness": cfg.marker_softness if cfg.marker_softness > 0 else None,
        "symmetric_weight": cfg.symmetric_weight,
        "marker_moved_max": float(fit.moved.max()),
        "marker_moved_median": float(np.median(fit.moved)),
        "mean_closest_distance": float(d.mean()), "steps": fit.steps, "radius": radius,
    }
    return Correspondence(deformed, pairs, cv.astype(np.int64), d.astype(np.float64),
                          timings, stats)
