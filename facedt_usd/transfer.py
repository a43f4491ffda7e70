"""Deformation transfer (Sumner & Popović 2004, §3-4), fourth-vertex formulation.

Each target triangle paired with source triangles should deform like them: with ``A`` the
target's gradient operator (:func:`facedt_usd.deform.gradient_operator`), the target
displacements ``u`` (vertices and fourth vertices) minimize

    Σ_(s, t) in pairs w_t ‖ A_t u_d - (S_s - I)[d, :] ‖²      (d = x, y, z)

plus, for target triangles no pair covers, ‖A_t u_d‖² (they stay undeformed). The normal matrix
``AᵀA`` depends only on the target and the map: :class:`TransferSolver` builds and factors it
once and then solves any number of shapes, batched (3 right-hand sides per shape).

Translation: hard anchors (target vertices held at rest, eliminated from the system) fix it;
components without an anchor get a vanishing pull towards the rest shape (1e-10 of the mean
diagonal), so the system stays positive definite and their free translation is the one of least
mean displacement instead of an arbitrary pin.
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from facedt_usd.deform import (
    barycentric,
    deformation_gradients,
    factorize,
    gradient_operator,
    inverse_frames,
)
from facedt_usd.errors import TransferError
from facedt_usd.mesh import FaceMesh

__all__ = ["TransferSolver", "REGULARIZATION", "Contacts", "contact_pairs", "consistent_contacts",
           "local_edge", "CONTACT_WEIGHT"]

log = logging.getLogger(__name__)

REGULARIZATION = 1e-10  # relative weight of the pull to rest on unanchored components
_CHUNK = 8  # shapes per batched solve (bounds memory: 3 * 8 right-hand sides)
_THREADS = max(1, min(2, os.cpu_count() or 1))  # right-hand-side builders


class TransferSolver:
    """Factor once per target, solve every shape.

    Parameters
    ----------
    source, target : FaceMesh
        Rest meshes (any common space; only the source's affine maps are used).
    triangle_pairs : (m, 2) int
        ``[source_tri, target_tri]`` from the correspondence.
    anchors : (a,) int, optional
        Target vertices held exactly at rest in every shape.
    solver : str
        ``auto`` (CHOLMOD through cholespy when installed, else SuperLU), ``cholmod``,
        ``superlu``.
    guides : tuple, optional
        Soft positional guides ``(ids (h,), source_vertices (h, 3), bary (h, 3), weights (h,))``:
        target vertex ``ids[i]`` is pulled towards the source offset interpolated with ``bary``
        over ``source_vertices``, with ``weights`` relative to the mean diagonal (see
        :func:`facedt_usd.pieces.low_motion_guides`). Changes the matrix only on the diagonal.
    contacts : Contacts, optional
        Soft contact rows (:func:`contact_pairs`): in every shape, the separation of each pair
        follows the source's relative displacement, corrected by the rest-separation
        difference in proportion to the source's closure (capped at 1), weight
        ``contact_weight`` (default ``CONTACT_WEIGHT``) relative to the mean diagonal. The rows
        are the same for every shape (one factorization); only the right-hand side changes.
        A shape that pushes the source pair through (closure > 1, ICT's mouthClose alone) gets
        the full correction, so a combination that makes the contact (jawOpen + mouthClose)
        is a contact on the target too.

    Attributes
    ----------
    timings : dict
        ``build_s``, ``factorize_s``; after a solve ``solve_s_per_shape`` (list: each batch's
        time divided among its shapes).
    stats : dict
        unknowns, pairs, anchors, unanchored_components, solver.
    """

    def __init__(self, source: FaceMesh, target: FaceMesh, triangle_pairs: np.ndarray,
                 anchors: np.ndarray | None = None, solver: str = "auto", guides=None,
                 contacts: "Contacts | None" = None, contact_weight: float | None = None):
        t0 = time.perf_counter()
        self.source, self.target = source, target
        names = f"{source.name} -> {target.name}"
        pairs = np.asarray(triangle_pairs)
        if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
            raise TransferError(f"triangle_pairs must be (m, 2) int, got {pairs.shape} "
                                f"{pairs.dtype}", prim=names)
        pairs = pairs.astype(np.int64)
        ts, tt = len(source.triangles), len(target.triangles)
        if len(pairs) == 0 or pairs.min() < 0 or pairs[:, 0].max() >= ts or \
                pairs[:, 1].max() >= tt:
            raise TransferError(
                f"triangle_pairs is empty or refers to triangles outside the meshes ({ts} "
                f"source, {tt} target triangles); rebuild the correspondence", prim=names)
        nt = target.n_points
        anchors = np.unique(np.asarray([] if anchors is None else anchors, dtype=np.int64))
        if len(anchors) and (anchors.min() < 0 or anchors.max() >= nt):
            raise TransferError(f"anchor ids outside [0, {nt})", prim=names)
        a, valid = gradient_operator(target.points, target.triangles)
        # every target triangle's goal is the mean affine map of its source partners; target
        # triangles without a partner keep their shape (goal = identity)
        cnt = np.bincount(pairs[:, 1], minlength=tt).astype(np.float64)
        self._avg = sp.csr_matrix((1.0 / cnt[pairs[:, 1]], (pairs[:, 1], pairs[:, 0])),
                                  shape=(tt, ts))
        covered = cnt > 0
        rest_tris = np.flatnonzero(~covered & valid)
        nvar = a.shape[1]
        m = (a.T @ a).tocsr()
        # regularize vertex unknowns of components without any anchor, and unused points
        comp = target.components
        anchored_comp = np.zeros(comp.max() + 1, dtype=bool)
        anchored_comp[comp[anchors]] = True
        weak = ~anchored_comp[comp] | ~target.used_vertices
        diag_scale = float(np.abs(m.diagonal()).mean()) or 1.0
        reg = np.zeros(nvar)
        reg[:nt][weak] = REGULARIZATION * diag_scale
        self._guides = None
        if guides is not None and len(guides[0]):
            gid, gsv, gbw, gw = (np.asarray(x) for x in guides)
            gw = np.asarray(gw, dtype=np.float64) * diag_scale
            np.add.at(reg, gid.astype(np.int64), gw)
            self._guides = (gid.astype(np.int64), gsv.astype(np.int64),
                            gbw.astype(np.float64) * gw[:, None])
        self._contacts = None
        if contacts is not None and len(contacts):
            cw = (CONTACT_WEIGHT if contact_weight is None else contact_weight) * diag_scale
            c = len(contacts)
            cm = sp.csr_matrix(
                (np.r_[np.ones(c), -contacts.partner_weights.ravel()],
                 (np.r_[np.arange(c), np.repeat(np.arange(c), 3)],
                  np.r_[contacts.vertex, contacts.partner.ravel()])), shape=(c, nvar))
            reg_m = cw * (cm.T @ cm)
            m = m + reg_m
            self._contacts = (cw * cm.T.tocsr(), contacts.source, contacts.rest_source,
                              contacts.rest_target - contacts.rest_source)
        m = (m + sp.diags(reg)).tocsr()
        free = np.ones(nvar, dtype=bool)
        free[anchors] = False
        self._free = np.flatnonzero(free)
        self._a_t = a.T.tocsr()
        self._src_inv = inverse_frames(source.points, source.triangles)
        t1 = time.perf_counter()
        mff = m[self._free][:, self._free]
        try:
            self._factor = factorize(mff, solver)
        except Exception as exc:  # CHOLMOD refuses a non-PD matrix with a RuntimeError
            raise TransferError(
                f"the transfer normal matrix could not be factored ({exc}); a piece of the "
                "target may have no anchor and no regularization", prim=names) from exc
        t2 = time.perf_counter()
        self.timings = {"build_s": t1 - t0, "factorize_s": t2 - t1}
        self.stats = {
            "unknowns": int(len(self._free)), "pairs": int(len(pairs)),
            "anchors": int(len(anchors)), "uncovered_target_triangles": int(len(rest_tris)),
            "guided": 0 if self._guides is None else int(len(self._guides[0])),
            "contacts": 0 if self._contacts is None else int(len(contacts)),
            "unanchored_components": int((~anchored_comp[np.unique(comp[target.used_vertices])]
                                          ).sum()),
            "solver": self._factor.solver,
        }
        self._nvar = nvar
        log.debug("transfer %s: %s", names, self.stats)

    def _rhs(self, deformed: np.ndarray) -> np.ndarray:
        """(c, ns, 3) deformed source points -> (nvar, 3 c) right-hand sides."""
        s = deformation_gradients(self.source.points, deformed, self.source.triangles,
                                  self._src_inv)
        s -= np.eye(3)
        nc, ts = s.shape[:2]
        # (ts, 3 k, c, 3 d) -> mean over partners -> rows 3 t + k, columns (c, d)
        g = self._avg @ s.transpose(1, 3, 0, 2).reshape(ts, -1)
        b = self._a_t @ g.reshape(-1, nc * 3)
        if self._guides is not None:
            gid, gsv, gbw = self._guides
            off = deformed[:, gsv] - self.source.points[gsv]  # (c, h, 3, 3)
            want = (gbw[None, :, :, None] * off).sum(2)  # (c, h, 3) weighted targets
            np.add.at(b, gid, want.transpose(1, 0, 2).reshape(len(gid), nc * 3))
        if self._contacts is not None:
            ct, g, r_s, dr = self._contacts
            off = (deformed - self.source.points).transpose(1, 0, 2).reshape(len(
                self.source.points), nc * 3)
            rel = (g @ off).reshape(-1, nc, 3)  # (c, nc, 3) source relative displacement
            # closure: how much of its rest separation the source pair closes in this shape
            # (along the rest direction; 1 = touching, > 1 = pushed through). The target pair
            # moves like the source pair, plus the difference of the rest separations in
            # proportion to the closure (capped at 1): a source contact is a target contact,
            # an opening or a sliding pair just follows the source's relative motion
            close = np.clip(-(rel * r_s[:, None]).sum(-1) / np.maximum(
                (r_s * r_s).sum(-1), 1e-300)[:, None], 0.0, 1.0)
            want = rel - close[:, :, None] * dr[:, None]
            b += ct @ want.reshape(-1, nc * 3)
        return b

    def solve(self, source_deformed_points: np.ndarray, progress=None) -> np.ndarray:
        """Transfer shapes given as points.

        source_deformed_points : (s, ns, 3) or (ns, 3) float
            Deformed source points (rest + offsets) in the space of ``source``.
        progress : callable(stage, done, total), optional

        Returns (s, nt, 3) or (nt, 3) float64 target deformed points.
        """
        d = np.asarray(source_deformed_points, dtype=np.float64)
        return self.solve_offsets(d - self.source.points, progress) + self.target.points

    def solve_offsets(self, source_offsets: np.ndarray, progress=None) -> np.ndarray:
        """Transfer shapes given as offsets: (s, ns, 3) or (ns, 3) -> (s, nt, 3) or (nt, 3).

        Anchored target vertices get exact zeros.
        """
        d = np.asarray(source_offsets, dtype=np.float64)
        single = d.ndim == 2
        if single:
            d = d[None]
        ns, nt = self.source.n_points, self.target.n_points
        if d.ndim != 3 or d.shape[1:] != (ns, 3):
            raise TransferError(f"expected source shapes of shape (s, {ns}, 3), got {d.shape}",
                                prim=self.source.name)
        if not np.isfinite(d).all():
            raise TransferError("source shapes hold NaN or infinite values",
                                prim=self.source.name)
        out = np.empty((len(d), nt, 3))
        per_shape = []
        starts = list(range(0, len(d), _CHUNK))

        def rhs(lo):
            return self._rhs(d[lo:lo + _CHUNK] + self.source.points)[self._free]

        # the right-hand sides (deformation gradients of every source triangle) cost ~8x the
        # solve with the factor: build them on a second thread while the solves run here
        with ThreadPoolExecutor(max_workers=_THREADS) as pool:
            window = 2 * _THREADS  # chunks in flight: bounds memory for long point caches
            pending = {lo: pool.submit(rhs, lo) for lo in starts[:window]}
            for i, lo in enumerate(starts):
                tc = time.perf_counter()
                b = pending.pop(lo).result()
                if i + window < len(starts):
                    nxt = starts[i + window]
                    pending[nxt] = pool.submit(rhs, nxt)
                u = np.zeros((self._nvar, b.shape[1]))
                u[self._free] = self._factor.solve(b)
                if not np.isfinite(u).all():
                    raise TransferError("the transfer solve gave non-finite points",
                                        prim=self.target.name)
                k = min(_CHUNK, len(d) - lo)
                out[lo:lo + k] = u[:nt].reshape(nt, k, 3).transpose(1, 0, 2)
                per_shape += [(time.perf_counter() - tc) / k] * k
                if progress:
                    progress("transfer", lo + k, len(d))
        self.timings["solve_s_per_shape"] = per_shape  # batched: the batch time / its size
        return out[0] if single else out


# --------------------------------------------------------------------------- contacts

CONTACT_WEIGHT = 1.0  # relative to the mean diagonal of the transfer normal matrix
CONTACT_CLOSE = 0.5  # source separation (× local target edge) that counts as a contact
CONTACT_APART = 2.0  # rest separation (× local target edge) a contact pair needs
_TEAR = 2.5  # source/target edge length ratio above which the map tears
_CONTACT_SEARCH = 1.5  # candidate partners within this many local edges in the shape


@dataclass(frozen=True, eq=False)
class Contacts:
    """Soft contact constraints of a target (shape-independent rows, see ``contact_pairs``).

    Attributes
    ----------
    vertex : (c,) int64
        Target vertex ``p`` of every pair.
    partner : (c, 3) int64, partner_weights : (c, 3) float64
        Target surface point ``Q = Σ β_k x[partner_k]`` it touches.
    source : sp.csr_matrix (c, ns)
        Relative source displacement of the pair: ``(source @ offsets)[i]`` is the source
        motion of p's counterpart minus that of Q's counterpart.
    rest_source, rest_target : (c, 3) float64
        Rest separation vectors ``p - Q`` of the source counterparts and of the target.
    shape : (c,) int64
        Shape where the source contact is the tightest; ``gap`` (c,) its source separation.
    """

    vertex: np.ndarray
    partner: np.ndarray
    partner_weights: np.ndarray
    source: sp.csr_matrix
    rest_source: np.ndarray
    rest_target: np.ndarray
    shape: np.ndarray
    gap: np.ndarray

    def __len__(self):
        return len(self.vertex)


def local_edge(points, triangles):
    """(n,) mean length of the edges around every vertex (0 for unused ones).

    points : (n, 3) float, triangles : (t, 3) int.
    """
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    el = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    cnt = np.bincount(e.ravel(), minlength=len(points))
    return np.bincount(e.ravel(), np.repeat(el, 2), minlength=len(points)) / np.maximum(cnt, 1)


def contact_pairs(source: FaceMesh, target: FaceMesh, source_offsets: np.ndarray,
                  under, min_motion: float) -> Contacts:
    """Target vertex pairs whose source counterparts come into contact in some shape.

    source, target : rest skins; source_offsets : (s, ns, 3); under : ``(ids (nt, 3),
    bary (nt, 3))`` source surface point of every target vertex
    (:func:`facedt_usd.pieces.source_under`); min_motion : a vertex must move at least this
    much in a shape to start a contact in it.

    Every target vertex ``p`` is placed where its source counterpart is, in each shape (the
    target "posed by the source", ``Z_s``). A target surface point ``Q`` is p's contact
    partner when, in some shape, ``Z_s(p)`` comes within ``CONTACT_CLOSE`` local target edges
    of ``Z_s(Q)`` (closest point on the posed target's triangles around a vertex within
    ``_CONTACT_SEARCH`` edges) while at rest they are at least ``CONTACT_APART`` edges apart and
    the shape closed at least three quarters of the rest separation: an eyelid meeting the
    other lid, a lip meeting the other lip, whatever the two tessellations. Each p keeps the
    partner of its tightest contact.
    """
    from facedt_usd.correspondence import closest_on_triangles

    sv, bw = under
    nt, ns = target.n_points, source.n_points
    w = sp.csr_matrix((bw.ravel(), (np.repeat(np.arange(nt), 3), sv.ravel())), shape=(nt, ns))
    z0 = w @ source.points
    h = local_edge(target.points, target.triangles)
    # where the map from target to source tears (two neighbours land far apart on the source:
    # a vertex of one lip mapped onto the other lip) the source motion under the target says
    # nothing reliable about the pair: such vertices and their neighbours start no contact
    adj = target.adjacency.tocoo()
    stretch = np.linalg.norm(z0[adj.row] - z0[adj.col], axis=1) / np.maximum(
        np.linalg.norm(target.points[adj.row] - target.points[adj.col], axis=1), 1e-300)
    torn = np.zeros(nt, dtype=bool)
    torn[adj.row[stretch > _TEAR]] = True
    torn |= (target.adjacency @ torn.astype(np.float64)) > 0
    used = target.used_vertices & (h > 0)
    used_ids = np.flatnonzero(used)
    offs = np.asarray(source_offsets, dtype=np.float64)
    best_d = np.full(nt, np.inf)
    best_q = np.full(nt, -1, dtype=np.int64)
    best_s = np.full(nt, -1, dtype=np.int64)
    for s in range(len(offs)):
        d = w @ offs[s]
        mov = np.flatnonzero((np.linalg.norm(d, axis=1) > min_motion) & used & ~torn)
        if len(mov) == 0:
            continue
        zs = z0 + d
        tree = cKDTree(zs[used_ids])
        lists = tree.query_ball_point(zs[mov], _CONTACT_SEARCH * h[mov])
        for p, qs in zip(mov.tolist(), lists):
            if len(qs) < 2:
                continue
            q = used_ids[np.asarray(qs, dtype=np.int64)]
            rest = np.linalg.norm(z0[q] - z0[p], axis=1)
            now = np.linalg.norm(zs[q] - zs[p], axis=1)
            ok = (rest > CONTACT_APART * h[p]) & (now < 0.25 * rest) & ~torn[q]
            if not ok.any():
                continue
            k = int(np.argmin(np.where(ok, now, np.inf)))
            if now[k] < best_d[p]:
                best_d[p], best_q[p], best_s[p] = now[k], q[k], s
    cand = np.flatnonzero(best_q >= 0)
    # refine each partner vertex to the closest point of the triangles around it (posed)
    tri = target.triangles
    inc = sp.csr_matrix((np.ones(tri.size), (tri.ravel(), np.repeat(np.arange(len(tri)), 3))),
                        shape=(nt, len(tri)))
    rows, tris, cps, gaps = [], [], [], []
    for s in np.unique(best_s[cand]):
        ps = cand[best_s[cand] == s]
        zs = z0 + w @ offs[s]
        sub = inc[best_q[ps]].tocoo()
        pr, tr = ps[sub.row], sub.col
        cp = closest_on_triangles(zs[pr], *(zs[tri[tr, k]] for k in range(3)))
        dist = np.linalg.norm(cp - zs[pr], axis=1)
        order = np.lexsort((dist, pr))
        first = order[np.r_[True, pr[order[1:]] != pr[order[:-1]]]]
        rows.append(pr[first])
        tris.append(tr[first])
        cps.append(cp[first])
        gaps.append(dist[first])
    if not rows:
        return _no_contacts(ns)
    p = np.concatenate(rows)
    t = np.concatenate(tris)
    gap = np.concatenate(gaps)
    cp = np.concatenate(cps)
    keep = (gap <= CONTACT_CLOSE * h[p]) & ~torn[tri[t]].any(1)
    p, t, gap, cp = p[keep], t[keep], gap[keep], cp[keep]
    order = np.argsort(p, kind="stable")
    p, t, gap, cp = p[order], t[order], gap[order], cp[order]
    if len(p) == 0:
        return _no_contacts(ns)
    shp = best_s[p]
    # barycentric weights of the partner point in its (posed) triangle
    beta = np.empty((len(p), 3))
    for s in np.unique(shp):
        m = shp == s
        zs = z0 + w @ offs[s]
        beta[m] = barycentric(cp[m], *(zs[tri[t[m], k]] for k in range(3)))
    partner = tri[t]
    # source-side operator: counterpart of p minus Σ β counterpart of partner vertices
    c = len(p)
    g = sp.csr_matrix((np.ones(c), (np.arange(c), p)), shape=(c, nt))
    g = g - sp.csr_matrix((beta.ravel(), (np.repeat(np.arange(c), 3), partner.ravel())),
                          shape=(c, nt))
    g = (g @ w).tocsr()
    r_s = g @ source.points
    r_t = target.points[p] - (beta[:, :, None] * target.points[partner]).sum(1)
    return Contacts(p.astype(np.int64), partner.astype(np.int64), beta, g, r_s, r_t,
                    shp.astype(np.int64), gap)


def consistent_contacts(contacts: Contacts, plain: np.ndarray, source_offsets: np.ndarray,
                        tolerance: float = 0.5) -> Contacts:
    """The contact pairs whose source motion agrees with the plain transfer of the target.

    contacts : from :func:`contact_pairs`; plain : (s, nt, 3) the target transferred without
    contact rows; source_offsets : (s, ns, 3). A pair is kept when, in its tightest shape,
    the plain relative motion of ``p`` and ``Q`` differs from the source pair's relative motion
    by at most ``tolerance`` × its length. Where the map from target to source folds (a vertex
    of one lip mapped onto the other lip, as a fitted correspondence does at lips that touch
    at rest) the "source pair" moves apart while the target pair, carried by its own skin,
    moves together: a contact row there would drag one lip onto the other.
    """
    if len(contacts) == 0:
        return contacts
    plain = np.asarray(plain, dtype=np.float64)
    offs = np.asarray(source_offsets, dtype=np.float64)
    keep = np.zeros(len(contacts), dtype=bool)
    for s in np.unique(contacts.shape):
        m = np.flatnonzero(contacts.shape == s)
        rel_s = contacts.source[m] @ offs[s]
        u = plain[s]
        rel_t = u[contacts.vertex[m]] - (contacts.partner_weights[m][:, :, None]
                                         * u[contacts.partner[m]]).sum(1)
        dev = np.linalg.norm(rel_t - rel_s, axis=1)
        keep[m] = dev <= tolerance * np.linalg.norm(rel_s, axis=1)
    k = np.flatnonzero(keep)
    return Contacts(contacts.vertex[k], contacts.partner[k], contacts.partner_weights[k],
                    contacts.source[k], contacts.rest_source[k], contacts.rest_target[k],
                    contacts.shape[k], contacts.gap[k])


def _no_contacts(ns):
    return Contacts(np.zeros(0, np.int64), np.zeros((0, 3), np.int64), np.zeros((0, 3)),
                    sp.csr_matrix((0, ns)), np.zeros((0, 3)), np.zeros((0, 3)),
                    np.zeros(0, np.int64),
                    np.zeros(0))


