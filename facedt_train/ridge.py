"""Ridge regression of the cascade stages, with the factor chosen on held-out rows."""

from __future__ import annotations

import logging

import numpy as np
import scipy.linalg

from facedt_usd.landmarks.sdm import LinearStage

__all__ = ["ridge", "stage"]

log = logging.getLogger(__name__)


def stage(mu: np.ndarray, W: np.ndarray, b: np.ndarray, rank: int | None) -> LinearStage:
    """LinearStage ``(x - mu) @ W + b``; W (D, K) truncated to ``rank`` by SVD when smaller."""
    if rank is not None and rank < min(W.shape):
        U, S, Vt = np.linalg.svd(W.astype(np.float64), full_matrices=False)
        return LinearStage(mu.astype(np.float32), (U[:, :rank] * S[:rank]).astype(np.float32),
                           Vt[:rank].astype(np.float32), b.astype(np.float32))
    return LinearStage(mu.astype(np.float32), W.astype(np.float32),
                       np.eye(W.shape[1], dtype=np.float32), b.astype(np.float32))


def ridge(X: np.ndarray, Y: np.ndarray, factor, rank: int | None = None,
          val: np.ndarray | None = None) -> LinearStage:
    """Ridge regression Y ~ (X - mu) W + b with lambda = factor * mean Gram diagonal.

    X : (N, D) float32, Y : (N, K). ``factor`` is a float or a list of candidates; with several
    candidates and ``val`` ((N,) bool, validation rows) each candidate is fitted on the other
    rows, the one with the lowest validation error is kept and refitted on all rows. W is
    optionally truncated to ``rank`` by SVD. Uses the dual (N x N) system when N < D.
    Returns a LinearStage (the factor chosen is logged).
    """
    factors = [float(f) for f in np.atleast_1d(factor)]
    mu = X.mean(axis=0)
    Xc = np.asarray(X - mu, dtype=np.float32)
    b = Y.mean(axis=0)
    Yc = np.asarray(Y - b, dtype=np.float32)
    n, d = Xc.shape
    pick = len(factors) > 1 and val is not None and val.any() and (~val).any()
    if n < d:
        return _ridge_dual(Xc, Yc, mu, b, factors, rank, val if pick else None)
    if pick:
        G, XtY, errs = _validated_gram(Xc, Yc, val, factors)
        best = factors[int(np.argmin(errs))]
        log.info("ridge factors %s: validation error %s -> %.3g", factors,
                 [round(e, 4) for e in errs], best)
    else:
        best = factors[0]
        G = Xc.T @ Xc
        XtY = Xc.T @ Yc
    W = _solve(G, XtY, best * np.trace(G) / d)
    return stage(mu, W, b, rank)


def _validated_gram(Xc, Yc, val, factors):
    """Validation error of every candidate factor, and the Gram system of all rows.

    Xc : (N, D), Yc : (N, K) centred; val : (N,) bool validation rows. Each factor is fitted on
    the other rows; ``errs[f]`` is its error on the validation rows. Returns (G (D, D),
    XtY (D, K), errs) with G and XtY over all rows, ready for the refit.
    """
    d = Xc.shape[1]
    tr = ~val
    G = Xc[tr].T @ Xc[tr]
    XtY = Xc[tr].T @ Yc[tr]
    scale = np.trace(G) / d
    errs = []
    for f in factors:
        r = Xc[val] @ _solve(G, XtY, f * scale) - Yc[val]
        errs.append(_val_error(r))
    G += Xc[val].T @ Xc[val]
    XtY += Xc[val].T @ Yc[val]
    return G, XtY, errs


def _val_error(r):
    """Mean point error of residuals (m, K) (K even: 2D points), else the mean squared error."""
    if r.shape[1] % 2 == 0:
        return float(np.sqrt((r.reshape(len(r), -1, 2) ** 2).sum(-1)).mean())
    return float((r ** 2).mean())


def _ridge_dual(Xc, Yc, mu, b, factors, rank, val):
    """:func:`ridge` through the (N, N) kernel system (N < D), same factor selection."""
    X64 = Xc.astype(np.float64)
    Y64 = Yc.astype(np.float64)
    n, d = X64.shape
    K = X64 @ X64.T
    best = factors[0]
    if val is not None:
        tr = np.flatnonzero(~val)
        va = np.flatnonzero(val)
        Ktr = K[np.ix_(tr, tr)]
        scale = float(np.trace(Ktr)) / d
        errs = []
        for f in factors:
            Kl = Ktr.copy()
            Kl[np.diag_indices(len(tr))] += f * scale
            A = scipy.linalg.solve(Kl, Y64[tr], assume_a="pos")
            errs.append(_val_error(K[np.ix_(va, tr)] @ A - Y64[va]))
        best = factors[int(np.argmin(errs))]
        log.info("ridge factors %s (dual, n=%d): validation error %s -> %.3g", factors, n,
                 [round(e, 4) for e in errs], best)
    K[np.diag_indices(n)] += best * float(np.trace(K)) / d
    A = scipy.linalg.solve(K, Y64, assume_a="pos")
    return stage(mu, X64.T @ A, b, rank)


def _solve(G, rhs, lam):
    """(G + lam I)^-1 rhs by Cholesky; float32 G (d, d) is enough with the ridge term."""
    Gl = G + np.float32(lam) * np.eye(len(G), dtype=G.dtype)
    c = scipy.linalg.cho_factor(Gl, overwrite_a=True, check_finite=False)
    return scipy.linalg.cho_solve(c, rhs, check_finite=False).astype(np.float32)
