"""Sparse operators of the deformation-gradient formulation (Sumner & Popović 2004).

The fourth-vertex frames themselves are in :mod:`facedt_usd.geometry`. With the deformed
vertices (and fourth vertices) as unknowns ``x`` (``n`` vertices then ``t`` fourth vertices),
``T`` is linear in ``x`` and, coordinate by coordinate, ``T[d, k] = (A x[:, d])[3 j + k]``:
one sparse matrix ``A`` serves the three coordinates, so one factorization serves three
right-hand sides per shape.

Also here: the sparse symmetric positive-definite factorization used by the correspondence and
the transfer (CHOLMOD through the optional ``cholespy`` package, SciPy's SuperLU otherwise).
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from facedt_usd.geometry import inverse_frames, triangle_frames
from facedt_usd.mesh import unique_rows

__all__ = ["gradient_operator", "vertex_gradient_operator", "surface_gradient_operator",
           "triangle_adjacency", "available_solvers", "factorize", "Factor"]

log = logging.getLogger(__name__)


def gradient_operator(points: np.ndarray, triangles: np.ndarray):
    """Linear map from unknown positions to per-triangle affine maps.

    points : (n, 3) float rest positions, triangles : (t, 3) int

    Returns
    -------
    A : (3 t, n + t) csr_matrix
        ``(A @ x)[3 j + k] = T_j[d, k]`` for ``x = deformed[:, d]`` of the stacked vertices and
        fourth vertices. Rows of degenerate triangles are zero.
    valid : (t,) bool
        Triangles with an invertible frame.
    """
    pts = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n, t = len(pts), len(tri)
    winv, valid = inverse_frames(pts, tri)
    # T[d, k] = sum_m W[m, k] (x_{m+1} - x_1), m over (v2, v3, v4)
    cols = np.stack([tri[:, 1], tri[:, 2], n + np.arange(t)], axis=1)  # (t, 3)
    rows = 3 * np.arange(t)[:, None] + np.arange(3)[None, :]  # (t, 3) row of (j, k)
    r_list = [np.repeat(rows[:, :, None], 3, axis=2).transpose(0, 2, 1)]  # (t, m, k)
    c_list = [np.repeat(cols[:, :, None], 3, axis=2)]  # (t, m, k)
    v_list = [winv]
    r_list.append(rows)
    c_list.append(np.repeat(tri[:, :1], 3, axis=1))
    v_list.append(-winv.sum(axis=1))  # (t, k)
    r = np.concatenate([x.ravel() for x in r_list])
    c = np.concatenate([x.ravel() for x in c_list])
    v = np.concatenate([x.ravel() for x in v_list])
    a = sp.csr_matrix((v, (r, c)), shape=(3 * t, n + t))
    a.sum_duplicates()
    return a, valid


def vertex_gradient_operator(points: np.ndarray, triangles: np.ndarray):
    """:func:`gradient_operator` with the fourth vertices eliminated exactly, for energies
    ``‖A x - g‖²`` in which each fourth vertex is free and appears in no other term.

    Fourth vertex ``j`` only enters triangle ``j``'s three rows (column ``c_j``), so its block
    of ``AᵀA`` is the scalar ``d_j = |c_j|²`` and minimizing over it replaces the triangle's
    rows by their projection ``P_j = I - c_j c_jᵀ / d_j`` (Botsch et al. 2006 show the same for
    deformation transfer): ``min over f ‖A [v; f] - g‖² = ‖P (A_v v - g)‖²`` with ``P``
    block-diagonal and idempotent. So with ``R = P A_v`` the vertex solution of
    ``RᵀR v = Rᵀ g`` (plus any terms on the vertices alone) is the vertex part of the full
    solution (equal up to round-off), with a third of the unknowns and the vertices' own
    sparsity pattern (their one-ring).

    points : (n, 3) float rest positions, triangles : (t, 3) int

    Returns
    -------
    R : (3 t, n) csr_matrix
        ``P A_v``; ``Rᵀ g`` is the reduced right-hand side of goals ``g`` (3 t, k).
    valid : (t,) bool
        Triangles with an invertible frame.
    diagonal : (n + t,) float64
        The diagonal of the full ``AᵀA`` (vertices then fourth vertices), for scales that
        should not change with the elimination.
    """
    pts = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n, t = len(pts), len(tri)
    winv, valid = inverse_frames(pts, tri)
    # as gradient_operator: row (j, k) is sum_m W[m, k] (x_{m+1} - x_1), m over (v2, v3, v4);
    # B (t, k, 3) its coefficients on (v1, v2, v3), c (t, k) the fourth vertex's
    b = np.stack([-winv.sum(axis=1), winv[:, 0], winv[:, 1]], axis=2)
    c = winv[:, 2]
    d = (c * c).sum(axis=1)  # (t,) |c_j|², the fourth vertex's diagonal
    dinv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    r = b - c[:, :, None] * (np.einsum("tk,tkv->tv", c, b) * dinv[:, None])[:, None, :]
    cols = np.repeat(tri[:, None, :], 3, axis=1)  # (t, k, 3)
    red = sp.csr_matrix((r.ravel(), cols.ravel(), np.arange(0, 9 * t + 1, 3)),
                        shape=(3 * t, n))
    red.sum_duplicates()
    diagonal = np.concatenate([np.bincount(tri.ravel(), weights=(b * b).sum(axis=1).ravel(),
                                           minlength=n), d])
    return red, valid, diagonal


def surface_gradient_operator(points: np.ndarray, triangles: np.ndarray):
    """Linear map from vertex positions alone to per-triangle in-plane affine maps.

    The vertex-only counterpart of :func:`gradient_operator` (no fourth vertices): triangle
    ``j`` with rest edges ``E = [v2 - v1, v3 - v1]`` (3, 2) gets ``T_j = Ẽ E⁺`` with
    ``E⁺ = (EᵀE)⁻¹Eᵀ`` (2, 3), the map of its own tangent plane (``T_j n = 0``), so that
    ``|T_j - I|²`` and ``|T_i - T_j|²`` measure the same in-plane stretch and the rotation
    of the in-plane edges as the fourth-vertex maps do, with a third of the unknowns.

    points : (n, 3) float rest positions, triangles : (t, 3) int

    Returns
    -------
    A : (3 t, n) csr_matrix
        ``(A @ x)[3 j + k] = T_j[d, k]`` for ``x = deformed[:, d]``. Rows of degenerate
        triangles are zero.
    valid : (t,) bool
        Triangles with a non-degenerate frame.
    """
    pts = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n, t = len(pts), len(tri)
    _, valid = triangle_frames(pts, tri)
    e = np.stack([pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]]],
                 axis=2)  # (t, 3, 2)
    g = np.einsum("tdm,tdk->tmk", e, e)  # (t, 2, 2) EᵀE
    det = g[:, 0, 0] * g[:, 1, 1] - g[:, 0, 1] * g[:, 1, 0]
    det = np.where(valid, det, 1.0)
    ginv = np.stack([np.stack([g[:, 1, 1], -g[:, 0, 1]], 1),
                     np.stack([-g[:, 1, 0], g[:, 0, 0]], 1)], 1) / det[:, None, None]
    pinv = np.einsum("tmq,tdq->tmd", ginv, e)  # (t, 2, 3) E⁺
    pinv[~valid] = 0.0
    # T[d, k] = sum_m E⁺[m, k] (x_{m+1} - x_1)[d], m over (v2, v3)
    rows = 3 * np.arange(t)[:, None] + np.arange(3)[None, :]  # (t, 3) row of (j, k)
    r = np.concatenate([np.repeat(rows[:, None, :], 2, axis=1).ravel(), rows.ravel()])
    c = np.concatenate([np.repeat(tri[:, 1:, None], 3, axis=2).ravel(),
                        np.repeat(tri[:, :1], 3, axis=1).ravel()])
    v = np.concatenate([pinv.ravel(), -pinv.sum(axis=1).ravel()])
    a = sp.csr_matrix((v, (r, c)), shape=(3 * t, n))
    a.sum_duplicates()
    return a, valid


def triangle_adjacency(triangles: np.ndarray) -> np.ndarray:
    """(a, 2) int64 pairs of triangles sharing an edge (each pair once, i < j)."""
    tri = np.asarray(triangles, dtype=np.int64)
    t = len(tri)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e = np.sort(e, axis=1)
    owner = np.tile(np.arange(t), 3)
    order = np.lexsort((owner, e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    pairs = np.stack([owner[:-1][same], owner[1:][same]], axis=1)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return unique_rows(pairs)


# --------------------------------------------------------------------------- factorization


def available_solvers() -> list[str]:
    """Solver names usable here, fastest first (``"cholmod"`` needs the cholespy package)."""
    out = []
    try:
        import cholespy  # noqa: F401

        out.append("cholmod")
    except ImportError:
        pass
    out.append("superlu")
    return out


class Factor:
    """A factorized symmetric positive-definite sparse matrix.

    Attributes
    ----------
    solver : str
        ``"cholmod"`` or ``"superlu"``.
    n : int
    factor_seconds : float
    """

    def __init__(self, matrix: sp.spmatrix, solver: str = "auto"):
        m = sp.csc_matrix(matrix, dtype=np.float64)
        self.n = m.shape[0]
        names = available_solvers()
        if solver == "auto":
            solver = names[0]
        if solver not in ("cholmod", "superlu"):
            raise ValueError(f"unknown solver {solver!r}; use auto, cholmod or superlu")
        if solver == "cholmod" and "cholmod" not in names:
            log.warning("cholespy is not installed; falling back to SuperLU")
            solver = "superlu"
        self.solver = solver
        t0 = time.perf_counter()
        if self.n == 0:  # nothing to solve (every unknown anchored: no shape moves the skin)
            self.factor_seconds = 0.0
            return
        if solver == "cholmod":
            import cholespy

            coo = m.tocoo()
            self._chol = cholespy.CholeskySolverD(
                self.n, coo.row.astype(np.int32), coo.col.astype(np.int32),
                np.ascontiguousarray(coo.data), cholespy.MatrixType.COO)
        else:
            # COLAMD (SciPy's default): MMD on AᵀA + symmetric mode filled 6x more and took
            # minutes on the fourth-vertex systems
            self._lu = spla.splu(m, permc_spec="COLAMD")
        self.factor_seconds = time.perf_counter() - t0

    def solve(self, b: np.ndarray) -> np.ndarray:
        """b : (n,) or (n, k) float -> x of the same shape with ``M x = b``."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if self.n == 0:
            return np.zeros_like(b)
        if self.solver == "cholmod":
            x = np.zeros_like(b)
            self._chol.solve(b, x)
            return x
        return self._lu.solve(b)


def factorize(matrix: sp.spmatrix, solver: str = "auto") -> Factor:
    """Factor an SPD sparse matrix with ``solver`` (``auto``, ``cholmod``, ``superlu``)."""
    return Factor(matrix, solver)
