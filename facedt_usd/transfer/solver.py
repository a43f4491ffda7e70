"""Deformation transfer (Sumner & Popović 2004, §3-4), fourth-vertex formulation.

Each target triangle paired with source triangles should deform like them: with ``A`` the
target's gradient operator (:func:`facedt_usd.transfer.sparse.gradient_operator`), the target
displacements ``u`` (vertices and fourth vertices) minimize

    Σ_(s, t) in pairs w_t ‖ A_t u_d - (S_s - I)[d, :] ‖²      (d = x, y, z)

plus, for target triangles no pair covers, ‖A_t u_d‖² (they stay undeformed). Each fourth
vertex enters only its own triangle's rows, so it is eliminated exactly
(:func:`facedt_usd.transfer.sparse.vertex_gradient_operator`): the unknowns are the target
vertices alone (a third of the paper's), the solution the same up to round-off. The normal matrix
depends only on the target and the map: :class:`TransferSolver` builds and factors it
once and then solves any number of shapes, batched (3 right-hand sides per shape).

Translation: hard anchors (target vertices held at rest, eliminated from the system) fix it;
components without an anchor get a vanishing pull towards the rest shape (1e-10 of the mean
diagonal), so the system stays positive definite and their free translation is the one of least
mean displacement instead of an arbitrary pin.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from facedt_usd.errors import TransferError
from facedt_usd.geometry import deformation_gradients, inverse_frames, usable_threads
from facedt_usd.mesh import FaceMesh, put_rows
from facedt_usd.transfer.sparse import factorize, vertex_gradient_operator

__all__ = ["TransferSolver", "TargetOperator", "target_operator"]

log = logging.getLogger(__name__)

_CHUNK = 8  # shapes per batched solve (bounds memory: 3 * 8 right-hand sides)


@dataclass(frozen=True)
class TargetOperator:
    """The parts of a :class:`TransferSolver` that depend on the target mesh alone, built
    once and shared by the solvers of one target (the skin's and the seal's re-solve):

    gradient : (3 t, n) csr, valid : (t,) bool, full_diag : (n + t,) float — the
        :func:`~facedt_usd.transfer.sparse.vertex_gradient_operator` of the target;
    normal : (n, n) csr ``gradientᵀ gradient``; transposed : (n, 3 t) csr ``gradientᵀ``;
    target : the FaceMesh they were built from (a solver of another mesh builds its own).

    Read only: every solver builds its own matrices from these (sums, row subsets).
    """

    gradient: sp.csr_matrix
    valid: np.ndarray
    full_diag: np.ndarray
    normal: sp.csr_matrix
    transposed: sp.csr_matrix
    target: FaceMesh


def target_operator(target: FaceMesh) -> TargetOperator:
    """:class:`TargetOperator` of a target mesh."""
    a, valid, full_diag = vertex_gradient_operator(target.points, target.triangles)
    return TargetOperator(a, valid, full_diag, (a.T @ a).tocsr(), a.T.tocsr(), target)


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
        :func:`facedt_usd.transfer.pieces.low_motion_guides`). Changes the matrix only on the
        diagonal.
    regularization : float
        Pull to rest of unanchored components, relative to the mean diagonal
        (``TransferConfig.regularization``).
    contacts : ContactRows, optional
        Lid and lip rows (:func:`facedt_usd.transfer.contacts.contact_rows`): the relative
        motion of each target margin pair follows the source pair's, mapped through the pair's
        proportions, weight ``contact_weight`` relative to the mean diagonal. The rows are the
        same for every shape (one factorization); only the right-hand side changes.
    operator : TargetOperator, optional
        The target's own matrices (:func:`target_operator`), when another solver of the same
        target already built them (its ``operator`` attribute); built here otherwise.
    threads : int
        Threads building the right-hand sides while the solves run (default 2, at most the
        machine's cores; ``TransferConfig.threads``); the offsets are the same whatever it is.

    Attributes
    ----------
    timings : dict
        ``build_s``, ``factorize_s``; after a solve ``solve_s_per_shape`` (list: each batch's
        time divided among its shapes).
    stats : dict
        unknowns, pairs, anchors, unanchored_components, solver.
    operator : TargetOperator
        The target's matrices, for another solver of the same target.
    """

    def __init__(self, source: FaceMesh, target: FaceMesh, triangle_pairs: np.ndarray,
                 anchors: np.ndarray | None = None, solver: str = "auto", guides=None,
                 regularization: float = 1e-10, contacts=None, contact_weight: float = 0.0,
                 operator: "TargetOperator | None" = None, threads: int = 2):
        t0 = time.perf_counter()
        self.source, self.target = source, target
        self.threads = usable_threads(threads)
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
        # the fourth vertices appear in no term but their triangle's rows: eliminated exactly
        # (sparse.vertex_gradient_operator), the unknowns are the target vertices alone
        if operator is None or operator.target is not target:  # another mesh's: not used
            operator = target_operator(target)
        self.operator = operator
        a, valid, full_diag = operator.gradient, operator.valid, operator.full_diag
        # every target triangle's goal is the mean affine map of its source partners; target
        # triangles without a partner keep their shape (goal = identity)
        cnt = np.bincount(pairs[:, 1], minlength=tt).astype(np.float64)
        self._avg = sp.csr_matrix((1.0 / cnt[pairs[:, 1]], (pairs[:, 1], pairs[:, 0])),
                                  shape=(tt, ts))
        covered = cnt > 0
        rest_tris = np.flatnonzero(~covered & valid)
        m = operator.normal
        # regularize vertex unknowns of components without any anchor, and unused points
        comp = target.components
        anchored_comp = np.zeros(comp.max() + 1, dtype=bool)
        anchored_comp[comp[anchors]] = True
        weak = ~anchored_comp[comp] | ~target.used_vertices
        # the scale of the paper's system (vertices and fourth vertices), as before the
        # elimination: the weights relative to it stay the same
        diag_scale = float(np.abs(full_diag).mean()) or 1.0
        reg = np.zeros(nt)
        reg[weak] = regularization * diag_scale
        self._guides = None
        if guides is not None and len(guides[0]):
            gid, gsv, gbw, gw = (np.asarray(x) for x in guides)
            gw = np.asarray(gw, dtype=np.float64) * diag_scale
            np.add.at(reg, gid.astype(np.int64), gw)
            self._guides = [gid.astype(np.int64), gsv.astype(np.int64),
                            gbw.astype(np.float64) * gw[:, None]]
        self._contacts = None
        if contacts is not None and len(contacts) and contact_weight > 0:
            cw = contact_weight * diag_scale
            ct = contacts.target.tocsr()
            m = m + cw * (ct.T @ ct)
            self._contacts = [contacts, cw * ct.T.tocsr()]
        m = (m + sp.diags(reg)).tocsr()
        free = np.ones(nt, dtype=bool)
        free[anchors] = False
        self._free = np.flatnonzero(free)
        # right-hand sides are built on the free rows only (a row subset of a CSR product is
        # the same row sums): no (nt, 3 c) array is made and then cut
        # one operator from the source triangles' gradients to the right-hand side: the
        # (free rows of) Rᵀ times the partner mean, so no per-target-triangle goals are built
        # (a target finer than the source has many triangles per source triangle)
        avg3 = sp.kron(self._avg, sp.eye(3), format="csr")  # rows 3 t + k, columns 3 s + k
        self._rhs_op = (operator.transposed[self._free] @ avg3).tocsr()
        del a, avg3
        self._free_vertices = self._free  # the unknowns are the vertices
        self._src_inv = inverse_frames(source.points, source.triangles)
        n_guided = 0 if self._guides is None else int(len(self._guides[0]))
        if self._guides is not None:  # guide rows on the free unknowns (anchored ones drop)
            pos = np.full(nt, -1, dtype=np.int64)
            pos[self._free] = np.arange(len(self._free))
            keep = pos[self._guides[0]] >= 0
            self._guides = [pos[self._guides[0]][keep], self._guides[1][keep],
                            self._guides[2][keep]]
        if self._contacts is not None:
            self._contacts[1] = self._contacts[1][self._free]
        t1 = time.perf_counter()
        mff = m[self._free][:, self._free]
        del m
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
            "guided": n_guided,
            "contacts": 0 if self._contacts is None else int(len(contacts)),
            "unanchored_components": int((~anchored_comp[np.unique(comp[target.used_vertices])]
                                          ).sum()),
            "solver": self._factor.solver,
        }
        self._nvar = nt
        log.debug("transfer %s: %s", names, self.stats)

    def _rhs(self, deformed: np.ndarray) -> np.ndarray:
        """(c, ns, 3) deformed source points -> (free unknowns, 3 c) right-hand sides."""
        s = deformation_gradients(self.source.points, deformed, self.source.triangles,
                                  self._src_inv)
        s -= np.eye(3)
        nc, ts = s.shape[:2]
        # (c, ts, d, k) -> rows 3 s + k, columns (c, d)
        b = self._rhs_op @ s.transpose(1, 3, 0, 2).reshape(3 * ts, nc * 3)
        if self._guides is not None:
            gid, gsv, gbw = self._guides
            off = deformed[:, gsv] - self.source.points[gsv]  # (c, h, 3, 3)
            want = (gbw[None, :, :, None] * off).sum(2)  # (c, h, 3) weighted targets
            np.add.at(b, gid, want.transpose(1, 0, 2).reshape(len(gid), nc * 3))
        if self._contacts is not None:
            rows, ct_t = self._contacts
            want = rows.want(deformed - self.source.points)  # (c, r, 3)
            b += ct_t @ want.transpose(1, 0, 2).reshape(len(rows), nc * 3)
        return b

    def solve_contact_bias(self, bias: np.ndarray) -> np.ndarray:
        """(c, nt, 3) displacement that extra wanted contact motions add to a solve.

        bias : (c, r, 3) added to the wanted target relative motions of the contact rows (the
        system is linear: a shape solved with ``want + bias`` is ``solve_offsets(d) +
        solve_contact_bias(bias)``). Needs the contact rows (``contacts=``,
        ``contact_weight > 0``).
        """
        if self._contacts is None:
            raise TransferError("solve_contact_bias needs contact rows", prim=self.target.name)
        rows, ct_t = self._contacts
        b = np.asarray(bias, dtype=np.float64)
        if b.ndim != 3 or b.shape[1:] != (len(rows), 3):
            raise TransferError(f"contact bias must be (c, {len(rows)}, 3), got {b.shape}",
                                prim=self.target.name)
        nc, nt = len(b), self.target.n_points
        rhs = ct_t @ b.transpose(1, 0, 2).reshape(len(rows), nc * 3)  # on the free rows
        x = self._factor.solve(rhs)
        u = np.zeros((nt, nc * 3))
        u[self._free_vertices] = x[:len(self._free_vertices)]
        return u.reshape(nt, nc, 3).transpose(1, 0, 2)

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
            return self._rhs(d[lo:lo + _CHUNK] + self.source.points)

        nv = len(self._free_vertices)
        fixed = np.setdiff1d(np.arange(nt), self._free_vertices)
        # the right-hand sides (deformation gradients of every source triangle) cost ~8x the
        # solve with the factor: build them on a second thread while the solves run here
        with ThreadPoolExecutor(max_workers=self.threads) as pool:
            # chunks in flight: one per builder thread (each holds a (free, 3 c) array; on a
            # 500k-vertex target that is 140 MB a chunk)
            window = self.threads
            pending = {lo: pool.submit(rhs, lo) for lo in starts[:window]}
            for i, lo in enumerate(starts):
                tc = time.perf_counter()
                b = pending.pop(lo).result()
                if i + window < len(starts):
                    nxt = starts[i + window]
                    pending[nxt] = pool.submit(rhs, nxt)
                x = self._factor.solve(b)
                del b
                if not np.isfinite(x).all():
                    raise TransferError("the transfer solve gave non-finite points",
                                        prim=self.target.name)
                k = min(_CHUNK, len(d) - lo)
                xs = x[:nv].reshape(nv, k, 3)
                for j in range(k):  # each shape's rows put straight into its output
                    put_rows(out[lo + j], self._free_vertices, np.ascontiguousarray(xs[:, j]))
                    out[lo + j][fixed] = 0.0  # anchored vertices: exact zeros
                del x, xs
                per_shape += [(time.perf_counter() - tc) / k] * k
                if progress:
                    progress("transfer", lo + k, len(d))
        self.timings["solve_s_per_shape"] = per_shape  # batched: the batch time / its size
        return out[0] if single else out
