"""Train the built-in SDM landmark model on renders of ICT-FaceKit heads.

    python -m facedt_usd.landmarks.train --data ../shared/data/ict-facekit/ict_facekit.npz \\
        --out facedt_usd/landmarks/models/sdm68.npz [--workers 2] [-v]

Seeded and deterministic: the scenes are :func:`synth.make_scene` draws of
``synth.TRAIN_STREAM`` (index 0..renders-1, every 5th rendered 1.75x larger), every perturbation
comes from ``np.random.default_rng(seed)`` in the parent process. Each render is used as-is and
mirrored (iBUG permutation). Rendering and descriptors run in ``--workers`` forked processes
(default 2); each item's result depends only on the item, so the model is the same for any
worker count. Each fine stage trains on ``fine_starts`` starts per image (the coarse result and
perturbed mean shapes); the ridge factor of every stage is chosen among candidates on every 10th
scene (and its mirror) held out, then refitted on all.

Options measured but off by default (see docs/landmarks-detector.md): ``--pose-split K`` trains
pose-selected late stages (centre / side branches from fine stage K, see
``sdm.SDMModel.side``), ``--frontal-extra N`` adds N scenes with yaw within +/-22 deg,
``--ridge-per-group`` picks each fine stage's ridge factor per point group (:data:`POINT_GROUPS`).
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import sys
import time

import cv2
import numpy as np
import scipy.linalg

from facedt_usd.landmarks import sdm
from facedt_usd.landmarks.detector import mirror_points
from facedt_usd.landmarks.sdm import (
    CROP,
    FRAME,
    MEAN_EXTENT,
    LinearStage,
    SDMModel,
    _apply,
    _extent,
    _invert,
    coarse_features,
    fine_features,
    similarity,
)

log = logging.getLogger(__name__)

DEFAULTS = {"renders": 2800, "resolution": 288, "large_every": 0, "large_factor": 1.75,
            "seed": 7, "coarse_stages": 3, "patches": [40.0, 34.0, 28.0, 24.0, 20.0, 16.0],
            "ridge_coarse": [0.3, 1.0, 3.0], "ridge": [0.3, 1.0, 3.0], "rank": 80,
            "hypotheses": 3, "fine_starts": 2, "frame": FRAME, "mean_extent": MEAN_EXTENT,
            "prefilter": False, "pose_split": 0, "pose_bin": 10.0, "pose_margin": 6.0,
            "frontal_extra": 0, "frontal_yaw": 22.0}

# ----------------------------------------------------------------------------- parallel helpers
# Work is split over ``workers`` forked processes; each item's result depends only on the item, so
# the output is identical for any number of workers.
_SHARED: dict = {}


def _pool(workers: int):
    return multiprocessing.get_context("fork").Pool(workers, initializer=cv2.setNumThreads,
                                                    initargs=(1,))


def _pmap(func, items, workers: int):
    """[func(item) for item in items], over ``workers`` processes when > 1 (order kept)."""
    items = list(items)
    if workers <= 1 or len(items) < 2:
        return [func(it) for it in items]
    with _pool(workers) as pool:
        return pool.map(func, items, chunksize=max(1, len(items) // (8 * workers)))


def _chunks(n: int, size: int = 256):
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _render_one(i):
    from facedt_usd.landmarks.synth import TRAIN_STREAM, make_scene

    res = _SHARED["resolution"]
    every = _SHARED.get("large_every", 0)
    if every and i % every == every - 1:  # a share of large renders (shrunk at inference)
        res = int(round(res * _SHARED["large_factor"]))
    # scenes past the base set: near-frontal yaw (what the canonical +Z view mostly shows)
    yr = 32.0 if i < _SHARED.get("base", i + 1) else _SHARED["frontal_yaw"]
    s = make_scene(_SHARED["ict"], TRAIN_STREAM, i, resolution=res, yaw_range=yr)
    return s.image, s.valid, s.truth, float(s.params["yaw"])


def _fine_chunk(ab):
    """Fine descriptors and targets of samples a..b-1 (shared: images, truths, owners, cur)."""
    a, b = ab
    d = _SHARED
    X = np.empty((b - a, 68 * 128), np.float32)
    Y = np.empty((b - a, 136), np.float32)
    for q in range(a, b):
        i = d["owners"][q]
        f, m, local = fine_features(d["images"][i], d["cur"][q], d["mean_shape"], d["patch"],
                                    d["frame"])
        X[q - a] = f
        Y[q - a] = (_apply(m, d["truths"][i]) - local).ravel()
    return X, Y


def _coarse_chunk(ab):
    a, b = ab
    d = _SHARED
    X = np.empty((b - a, d["coarse_dim"]), np.float32)
    Y = np.empty((b - a, 136), np.float32)
    for q in range(a, b):
        i = d["owners"][q]
        f, m = coarse_features(d["images"][i], d["cur"][q])
        X[q - a] = f
        Y[q - a] = ((_apply(m, d["truths"][i]) - _apply(m, d["cur"][q])) / CROP).ravel()
    return X, Y


def _cls_chunk(ab):
    """Classifier descriptors of items a..b-1 (shared: images, items (i, shape, flip, label))."""
    a, b = ab
    d = _SHARED
    X = np.empty((b - a, 68 * 128), np.float32)
    for q in range(a, b):
        i, shape, flip, _ = d["items"][q]
        img = np.ascontiguousarray(d["images"][i][::-1]) if flip else d["images"][i]
        X[q - a] = fine_features(img, shape, d["mean_shape"], d["patch"], d["frame"])[0]
    return X


def _features(kind, n, workers, **shared):
    """Stacked (X (n, D) float32, Y (n, 136) float32) of all samples."""
    _SHARED.update(shared)
    try:
        parts = _pmap(_fine_chunk if kind == "fine" else _coarse_chunk, _chunks(n), workers)
    finally:
        for k in shared:
            _SHARED.pop(k, None)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


# ----------------------------------------------------------------------------- regression


def _stage(mu, W, b, rank):
    if rank is not None and rank < min(W.shape):
        U, S, Vt = np.linalg.svd(W.astype(np.float64), full_matrices=False)
        return LinearStage(mu.astype(np.float32), (U[:, :rank] * S[:rank]).astype(np.float32),
                           Vt[:rank].astype(np.float32), b.astype(np.float32))
    return LinearStage(mu.astype(np.float32), W.astype(np.float32),
                       np.eye(W.shape[1], dtype=np.float32), b.astype(np.float32))


def ridge(X: np.ndarray, Y: np.ndarray, factor, rank: int | None = None,
          val: np.ndarray | None = None, groups=None) -> LinearStage:
    """Ridge regression Y ~ (X - mu) W + b with lambda = factor * mean Gram diagonal.

    X : (N, D) float32, Y : (N, K). ``factor`` is a float or a list of candidates; with several
    candidates and ``val`` ((N,) bool, validation rows) each candidate is fitted on the other
    rows, the one with the lowest validation error is kept and refitted on all rows. W is
    optionally truncated to ``rank`` by SVD. Uses the dual (N x N) system when N < D.
    ``groups`` (list of int arrays of output columns covering all K, e.g. :data:`POINT_GROUPS`
    through :func:`group_columns`): the factor is chosen per group, on that group's validation
    error, and each group's columns come from the solve with its own factor (one solve per
    distinct factor, the Gram matrix is shared). None: one factor for all columns.
    Returns a LinearStage (its ``factor`` chosen is logged).
    """
    factors = [float(f) for f in np.atleast_1d(factor)]
    mu = X.mean(axis=0)
    Xc = np.asarray(X - mu, dtype=np.float32)
    b = Y.mean(axis=0)
    Yc = np.asarray(Y - b, dtype=np.float32)
    n, d = Xc.shape
    pick = len(factors) > 1 and val is not None and val.any() and (~val).any()
    if n < d:
        return _ridge_dual(Xc, Yc, mu, b, factors, rank, val if pick else None,
                           groups if pick else None)
    if pick and groups is not None:
        return _ridge_groups(Xc, Yc, mu, b, factors, rank, val, groups)
    if pick:
        G, XtY, errs = _validated_gram(Xc, Yc, val, factors, [slice(None)])
        errs = [e[0] for e in errs]
        best = factors[int(np.argmin(errs))]
        log.info("ridge factors %s: validation error %s -> %.3g", factors,
                 [round(e, 4) for e in errs], best)
    else:
        best = factors[0]
        G = Xc.T @ Xc
        XtY = Xc.T @ Yc
    W = _solve(G, XtY, best * np.trace(G) / d)
    return _stage(mu, W, b, rank)


POINT_GROUPS = {"jaw": range(0, 17), "brows": range(17, 27), "nose": range(27, 36),
                "eyes": range(36, 48), "mouth": range(48, 68)}


def group_columns(groups=POINT_GROUPS):
    """Output columns (x, y of point i = 2 i, 2 i + 1) of each point group: list of int arrays."""
    return [np.array([c for i in pts for c in (2 * i, 2 * i + 1)]) for pts in groups.values()]


def _pick_per_group(factors, errs, groups):
    """Per-group factor: errs[f][g] validation error of group g with factor f -> (G,) floats."""
    e = np.asarray(errs)
    best = [factors[int(np.argmin(e[:, g]))] for g in range(len(groups))]
    log.info("ridge factors %s per group: validation error %s -> %s", factors,
             [[round(float(x), 4) for x in row] for row in e.T], best)
    return best


def _validated_gram(Xc, Yc, val, factors, groups):
    """Validation errors of every candidate factor, and the Gram system of all rows.

    Xc : (N, D), Yc : (N, K) centred; val : (N,) bool validation rows; groups : list of column
    selections of Yc. Each factor is fitted on the other rows; ``errs[f][g]`` is the error of
    group ``g``'s columns on the validation rows. Returns (G (D, D), XtY (D, K), errs) with G
    and XtY over all rows, ready for the refit.
    """
    d = Xc.shape[1]
    tr = ~val
    G = Xc[tr].T @ Xc[tr]
    XtY = Xc[tr].T @ Yc[tr]
    scale = np.trace(G) / d
    errs = []
    for f in factors:
        r = Xc[val] @ _solve(G, XtY, f * scale) - Yc[val]
        errs.append([_val_error(r[:, cols]) for cols in groups])
    G += Xc[val].T @ Xc[val]
    XtY += Xc[val].T @ Yc[val]
    return G, XtY, errs


def _ridge_groups(Xc, Yc, mu, b, factors, rank, val, groups):
    """Primal :func:`ridge` with the factor picked per output group (see ``groups`` there)."""
    d = Xc.shape[1]
    G, XtY, errs = _validated_gram(Xc, Yc, val, factors, groups)
    best = _pick_per_group(factors, errs, groups)
    scale = np.trace(G) / d
    W = np.empty((d, Yc.shape[1]), np.float32)
    for f in sorted(set(best)):
        cols = np.concatenate([c for c, g in zip(groups, best) if g == f])
        W[:, cols] = _solve(G, XtY[:, cols], f * scale)
    return _stage(mu, W, b, rank)


def _val_error(r):
    """Mean point error of residuals (m, K) (K even: 2D points), else the mean squared error."""
    if r.shape[1] % 2 == 0:
        return float(np.sqrt((r.reshape(len(r), -1, 2) ** 2).sum(-1)).mean())
    return float((r ** 2).mean())


def _ridge_dual(Xc, Yc, mu, b, factors, rank, val, groups=None):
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
            r = K[np.ix_(va, tr)] @ A - Y64[va]
            errs.append(_val_error(r) if groups is None
                        else [_val_error(r[:, cols]) for cols in groups])
        if groups is not None:
            best = _pick_per_group(factors, errs, groups)
            scale = float(np.trace(K)) / d
            A = np.empty_like(Y64)
            for f in sorted(set(best)):
                cols = np.concatenate([c for c, g in zip(groups, best) if g == f])
                Kl = K.copy()
                Kl[np.diag_indices(n)] += f * scale
                A[:, cols] = scipy.linalg.solve(Kl, Y64[:, cols], assume_a="pos")
            return _stage(mu, X64.T @ A, b, rank)
        best = factors[int(np.argmin(errs))]
        log.info("ridge factors %s (dual, n=%d): validation error %s -> %.3g", factors, n,
                 [round(e, 4) for e in errs], best)
    K[np.diag_indices(n)] += best * float(np.trace(K)) / d
    A = scipy.linalg.solve(K, Y64, assume_a="pos")
    return _stage(mu, X64.T @ A, b, rank)


def _solve(G, rhs, lam):
    """(G + lam I)^-1 rhs by Cholesky; float32 G (d, d) is enough with the ridge term."""
    Gl = G + np.float32(lam) * np.eye(len(G), dtype=G.dtype)
    c = scipy.linalg.cho_factor(Gl, overwrite_a=True, check_finite=False)
    return scipy.linalg.cho_solve(c, rhs, check_finite=False).astype(np.float32)


def fit_fine_stages(images, truths, owners, starts, mean_shape, patches, ridge_factor=0.3,
                    rank=None, frame: int = FRAME, val=None, workers: int = 1,
                    per_group: bool = False):
    """Train the fine SDM stages.

    images : list of (H, W) uint8; truths : list of (68, 2); owners : (N,) image index of each
    start; starts : (N, 68, 2) initial shapes; ``frame`` the fine frame side (px) the mean shape
    (68, 2) lives in; ``ridge_factor`` a float or candidates chosen per stage on ``val`` ((N,)
    bool), per point group (:data:`POINT_GROUPS`) when ``per_group``. Returns (list of
    LinearStage, (N, 68, 2) shapes after the last stage).
    """
    cur = np.array(starts, dtype=np.float64)
    groups = group_columns() if per_group else None
    owners = np.asarray(owners)
    stages = []
    t0 = time.perf_counter()
    for k, patch in enumerate(patches):
        X, Y = _features("fine", len(cur), workers, images=images, truths=truths, owners=owners,
                         cur=cur, mean_shape=mean_shape, patch=patch, frame=frame)
        st = ridge(X, Y, ridge_factor, rank=rank, val=val, groups=groups)
        stages.append(st)
        upd = st(X).reshape(-1, 68, 2)
        for q, s in enumerate(cur):
            m = similarity(s, mean_shape)
            cur[q] = _apply(_invert(m), _apply(m, s) + upd[q])
        err = np.array([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        msg = ""
        if val is not None and val.any():
            msg = f", validation {err[val].mean():.4f}"
        log.info("fine stage %d (patch %.0f): NME mean %.4f median %.4f%s (%.1f s)", k, patch,
                 err.mean(), np.median(err), msg, time.perf_counter() - t0)
        del X, Y
    return stages, cur


def fit_pose(shapes, yaws, mean_shape, val=None) -> LinearStage:
    """Linear yaw estimator: pose_features of ``shapes`` (N, 68, 2) -> ``yaws`` (N,) degrees."""
    X = np.array([sdm.pose_features(s, mean_shape) for s in shapes], np.float32)
    st = ridge(X, np.asarray(yaws, np.float64)[:, None], [1e-4, 1e-3, 1e-2, 1e-1], val=val)
    err = np.abs(st(X)[:, 0] - yaws)
    log.info("yaw estimator: mean abs error %.2f deg, p95 %.2f deg", err.mean(),
             np.percentile(err, 95))
    return st


def fit_pose_stages(images, truths, owners, cur, est, mean_shape, patches, split, ridge_factor,
                    rank, frame, val, workers, pose_bin=10.0, margin=6.0, per_group=False):
    """Pose-selected late fine stages ``split..len(patches)-1`` (see ``sdm.SDMModel.side``).

    ``cur`` (N, 68, 2) shapes after stage ``split - 1``, ``est`` (N,) their estimated yaw. The
    centre branch trains on samples with ``|est| <= pose_bin + margin``, the side branch on
    ``|est| > pose_bin - margin`` turned to positive yaw (a negative-yaw sample is replaced by
    the mirror image ``owner ^ 1`` and its mirrored shape), each on its own trajectory, as at
    inference. Returns (centre stages, side stages, (N, 68, 2) shapes after the branch each
    sample takes at inference: side when ``|est| > pose_bin``).
    """
    owners = np.asarray(owners)
    flip = est < 0
    widths = np.array([images[i].shape[1] for i in owners])
    out = np.array(cur, dtype=np.float64)
    branches = {}
    for name, rows in (("centre", np.abs(est) <= pose_bin + margin),
                       ("side", np.abs(est) > pose_bin - margin)):
        idx = np.flatnonzero(rows)
        own = owners[idx]
        start = out[idx].copy()
        if name == "side":
            f = flip[idx]
            own = np.where(f, own ^ 1, own)
            start[f] = mirror_points(start[f], widths[idx][f][:, None])
        log.info("%s branch: %d samples", name, len(idx))
        st, res = fit_fine_stages(images, truths, own, start, mean_shape, patches[split:],
                                  ridge_factor, rank, frame, val=val[idx], workers=workers,
                                  per_group=per_group)
        if name == "side":
            res[f] = mirror_points(res[f], widths[idx][f][:, None])
        branches[name] = (st, idx, res)
    use_side = np.abs(est) > pose_bin
    for name, (st, idx, res) in branches.items():
        take = use_side[idx] if name == "side" else ~use_side[idx]
        out[idx[take]] = res[take]
    err = np.array([sdm.nme(c, truths[i]) for c, i in zip(out, owners)])
    log.info("pose stages: %d side / %d centre; NME mean %.4f, validation %.4f",
             use_side.sum(), (~use_side).sum(), err.mean(), err[val].mean())
    return branches["centre"][0], branches["side"][0], out


def _mean_shape(truths, frame=FRAME, mean_extent=MEAN_EXTENT):
    norm = []
    for t in truths:
        c = 0.5 * (t.min(0) + t.max(0))
        norm.append((t - c) / _extent(t))
    m = np.mean(norm, axis=0)
    m = m / _extent(m) * mean_extent
    return m + (frame / 2.0 - 0.5)


def _hypotheses(truths, valids, k):
    """(k, 3) face extent / box width, centre y below box top / width, centre x offset / width."""
    rows = []
    for t, v in zip(truths, valids):
        r, c = np.nonzero(v)
        w = float(c.max() - c.min() + 1)
        cen = 0.5 * (t.min(0) + t.max(0))
        cx = 0.5 * (c.min() + c.max())
        rows.append([_extent(t) / w, (cen[1] - r.min()) / w, (cen[0] - cx) / w])
    rows = np.array(rows)
    order = np.argsort(rows[:, 0], kind="stable")
    groups = np.array_split(order, k)
    return np.array([np.median(rows[g], axis=0) for g in groups]) * [1, 1, 0]


def _perturb(unit, truth, rng, scale_sd, shift, rot_sd):
    c = 0.5 * (truth.min(0) + truth.max(0))
    ext = _extent(truth)
    f = np.exp(rng.uniform(-scale_sd, scale_sd))
    a = np.radians(rng.normal(0, rot_sd))
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (unit @ r.T) * ext * f + c + rng.uniform(-shift, shift, 2) * ext


def render_scenes(data: str, renders: int, resolution: int, workers: int = 1,
                  large_every: int = 0, large_factor: float = 1.75, frontal_extra: int = 0,
                  frontal_yaw: float = 22.0):
    """Training scenes 0..renders+frontal_extra-1 of TRAIN_STREAM, each also mirrored.

    Scenes ``renders..`` (``frontal_extra`` of them) draw their yaw in +/-``frontal_yaw``
    degrees instead of +/-32 (every other factor drawn as usual).

    Every ``large_every``-th scene is rendered at ``resolution * large_factor`` (0 = never), so
    the cascade also learns from faces it must shrink, as at inference on 512 px renders.

    Returns (images list of (H, W) uint8, valids list of (H, W) bool, truths list of (68, 2),
    yaws (2 renders,) float64 degrees), image ``2 i`` is scene i, ``2 i + 1`` its mirror (yaw
    negated).
    """
    from facedt_usd.landmarks.synth import ICTModel

    _SHARED.update(ict=ICTModel(data), resolution=resolution, large_every=large_every,
                   large_factor=large_factor, base=renders, frontal_yaw=frontal_yaw)
    try:
        scenes = _pmap(_render_one, range(renders + frontal_extra), workers)
    finally:
        for k in ("ict", "base", "frontal_yaw"):
            _SHARED.pop(k, None)
    images, valids, truths, yaws = [], [], [], []
    for image, valid, truth, yaw in scenes:
        w = image.shape[1]
        images += [image, np.ascontiguousarray(image[:, ::-1])]
        valids += [valid, np.ascontiguousarray(valid[:, ::-1])]
        truths += [truth, mirror_points(truth, w)]
        yaws += [yaw, -yaw]
    return images, valids, truths, np.array(yaws)


def train(data: str, renders: int, resolution: int, seed: int, coarse_stages: int,
          patches, ridge_factor, rank: int, n_hyp: int, fine_starts: int = 3,
          frame: int = FRAME, mean_extent: float = MEAN_EXTENT, workers: int = 1,
          large_every: int = 0, large_factor: float = 1.75, ridge_coarse=None,
          pose_split: int = 0, pose_bin: float = 10.0, pose_margin: float = 6.0,
          frontal_extra: int = 0, frontal_yaw: float = 22.0,
          ridge_per_group: bool = False) -> SDMModel:
    """Render the training scenes and fit the whole model (see the module docstring).

    Descriptors are computed with ``sdm.PREFILTER`` as set by the caller (:func:`main` turns it
    off: the shipped model was trained on plain bilinear warps; inference prefilters).
    """
    t0 = time.perf_counter()
    images, valids, truths, yaws = render_scenes(data, renders, resolution, workers,
                                                 large_every, large_factor, frontal_extra,
                                                 frontal_yaw)
    log.info("rendered %d scenes in %.1f s", len(images) // 2, time.perf_counter() - t0)
    rng = np.random.default_rng(seed)
    mean_shape = _mean_shape(truths, frame, mean_extent)
    unit = mean_shape - 0.5 * (mean_shape.min(0) + mean_shape.max(0))
    unit = unit / _extent(unit)
    hyp = _hypotheses(truths, valids, n_hyp)
    proto = SDMModel(mean_shape=mean_shape, coarse=[], fine=[], patches=list(patches),
                     classifier=None, hypotheses=hyp, frame=int(frame))
    n = len(images)
    # validation rows for the ridge factor: every 10th scene (with its mirror)
    img_val = (np.arange(n) // 2) % 10 == 9

    # ---- coarse stages: starts = nearest silhouette hypothesis + 2 large perturbations
    owners, cur = [], []
    for i in range(n):
        starts = proto.start_shapes(valids[i])
        ci = 0.5 * (truths[i].min(0) + truths[i].max(0))
        near = min(starts, key=lambda s: abs(np.log(_extent(s) / _extent(truths[i])))
                   + np.linalg.norm(s.mean(0) - ci) / _extent(truths[i]))
        cur += [near, _perturb(unit, truths[i], rng, 0.6, 0.3, 6),
                _perturb(unit, truths[i], rng, 0.6, 0.3, 6)]
        owners += [i, i, i]
    owners = np.array(owners)
    cur = np.array(cur)
    coarse_dim = len(coarse_features(images[0], cur[0])[0])
    for j in range(coarse_stages):
        X, Y = _features("coarse", len(cur), workers, images=images, truths=truths,
                         owners=owners, cur=cur, coarse_dim=coarse_dim)
        st = ridge(X, Y, ridge_factor if ridge_coarse is None else ridge_coarse,
                   val=img_val[owners])
        proto.coarse.append(st)
        upd = st(X).reshape(-1, 68, 2) * CROP
        for k, s in enumerate(cur):
            m = sdm._crop_transform(s)
            cur[k] = _apply(_invert(m), _apply(m, s) + upd[k])
        err = np.mean([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        log.info("coarse stage %d: NME %.4f (%.1f s)", j, err, time.perf_counter() - t0)

    # ---- fine stages: starts = coarse result of the hypothesis start + perturbed mean shapes
    f_owner, f_cur = [], []
    for k in range(0, len(cur), 3):
        i = owners[k]
        f_cur.append(cur[k])
        f_owner.append(i)
        base = _apply(similarity(unit, truths[i]), unit)
        for _ in range(fine_starts - 1):
            f_cur.append(_perturb(unit, base, rng, 0.12, 0.07, 6))
            f_owner.append(i)
    f_owner = np.array(f_owner)
    f_cur = np.array(f_cur)
    split = pose_split if 0 < pose_split < len(patches) else len(patches)
    stages, f_cur = fit_fine_stages(images, truths, f_owner, f_cur, mean_shape, patches[:split],
                                    ridge_factor, rank, frame, val=img_val[f_owner],
                                    workers=workers, per_group=ridge_per_group)
    proto.fine.extend(stages)
    if split < len(patches):
        proto.pose = fit_pose(f_cur, yaws[f_owner], mean_shape, img_val[f_owner])
        proto.pose_bin = float(pose_bin)
        est = np.array([proto.yaw(c) for c in f_cur])
        centre, side, f_cur = fit_pose_stages(images, truths, f_owner, f_cur, est, mean_shape,
                                              patches, split, ridge_factor, rank, frame,
                                              img_val[f_owner], workers, pose_bin, pose_margin,
                                              ridge_per_group)
        proto.fine.extend(centre)
        proto.side = side
    err = np.array([sdm.nme(c, truths[i]) for c, i in zip(f_cur, f_owner)])
    val_err = err[img_val[f_owner]]

    # ---- face / non-face classifier on the last descriptors
    items = [(i, c, False, 1.0) for c, i in zip(f_cur[::fine_starts], f_owner[::fine_starts])]
    for i in range(n):
        t = truths[i]
        ext = _extent(t)
        ang = rng.uniform(0, 2 * np.pi)
        bad = _perturb(unit, _apply(similarity(unit, t), unit), rng, 0.5, 0.0, 8)
        bad = bad + np.array([np.cos(ang), np.sin(ang)]) * ext * rng.uniform(0.3, 0.7)
        items.append((i, bad, False, -1.0))
        if i % 2 == 0:  # upside down: flip vertically, upright shape at the flipped face
            h = images[i].shape[0]
            ft = t.copy()
            ft[:, 1] = h - 1 - ft[:, 1]
            up = t - t.mean(0) + ft.mean(0)
            up = _perturb(unit, _apply(similarity(unit, up), unit), rng, 0.1, 0.05, 5)
            items.append((i, up, True, -1.0))
    _SHARED.update(images=images, items=items, mean_shape=mean_shape, patch=patches[-1],
                   frame=frame)
    try:
        X = np.concatenate(_pmap(_cls_chunk, _chunks(len(items)), workers))
    finally:
        for k in ("images", "items", "mean_shape", "patch", "frame"):
            _SHARED.pop(k, None)
    Y = [it[3] for it in items]
    Y = np.array(Y)[:, None]
    cls = ridge(X, Y, np.atleast_1d(ridge_factor)[0])
    s = cls(X)[:, 0]
    pos, neg = s[Y[:, 0] > 0], s[Y[:, 0] < 0]
    proto.classifier = cls
    proto.calibration = {"cls_mid": float(0.5 * (np.median(pos) + np.median(neg))),
                         "cls_width": float((np.median(pos) - np.median(neg)) / 10.0),
                         "spread0": 0.05, "mirror0": 0.06,
                         "train_cls_pos_p05": float(np.percentile(pos, 5)),
                         "train_cls_neg_p95": float(np.percentile(neg, 95)),
                         "train_fine_nme_mean": float(err.mean()),
                         "val_fine_nme_mean": float(val_err.mean()) if len(val_err) else None}
    log.info("classifier: pos median %.3f neg median %.3f (%.1f s)", np.median(pos),
             np.median(neg), time.perf_counter() - t0)
    return proto


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="ict_facekit.npz")
    ap.add_argument("--out", required=True, help="output model .npz")
    ap.add_argument("--renders", type=int, default=DEFAULTS["renders"])
    ap.add_argument("--resolution", type=int, default=DEFAULTS["resolution"])
    ap.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    ap.add_argument("--frontal-extra", type=int, default=DEFAULTS["frontal_extra"],
                    help="extra scenes with yaw within +/-frontal_yaw (after the --renders ones)")
    ap.add_argument("--pose-split", type=int, default=DEFAULTS["pose_split"],
                    help="first pose-selected fine stage (0: one cascade, no pose branches)")
    ap.add_argument("--patches", type=float, nargs="+", default=DEFAULTS["patches"],
                    help="fine stage patch sizes (px in the fine frame), one per stage")
    ap.add_argument("--ridge", type=float, nargs="+", default=DEFAULTS["ridge"],
                    help="ridge factor candidates of the fine stages")
    ap.add_argument("--ridge-per-group", action=argparse.BooleanOptionalAction,
                    default=DEFAULTS.get("ridge_per_group", False),
                    help="choose the fine stages' ridge factor per point group (jaw, brows, "
                         "nose, eyes, mouth) instead of one per stage")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes for rendering and descriptors (output does not depend on it)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(message)s", stream=sys.stderr)
    cfg = dict(DEFAULTS, renders=a.renders, resolution=a.resolution, seed=a.seed,
               frontal_extra=a.frontal_extra, pose_split=a.pose_split,
               patches=list(a.patches), ridge=list(a.ridge))
    if a.ridge_per_group or "ridge_per_group" in DEFAULTS:  # key absent: older models' config
        cfg["ridge_per_group"] = bool(a.ridge_per_group)
    t0 = time.perf_counter()
    prefilter = sdm.PREFILTER
    sdm.PREFILTER = bool(cfg["prefilter"])
    try:
        model = train(a.data, cfg["renders"], cfg["resolution"], cfg["seed"],
                      cfg["coarse_stages"], cfg["patches"], cfg["ridge"], cfg["rank"],
                      cfg["hypotheses"], cfg["fine_starts"], cfg["frame"], cfg["mean_extent"],
                      workers=a.workers, large_every=cfg["large_every"],
                      large_factor=cfg["large_factor"], ridge_coarse=cfg["ridge_coarse"],
                      pose_split=cfg["pose_split"], pose_bin=cfg["pose_bin"],
                      pose_margin=cfg["pose_margin"], frontal_extra=cfg["frontal_extra"],
                      frontal_yaw=cfg["frontal_yaw"],
                      ridge_per_group=cfg.get("ridge_per_group", False))
    finally:
        sdm.PREFILTER = prefilter
    from facedt_usd.landmarks.synth import HELDOUT_STREAM, TRAIN_STREAM

    model.config = dict(cfg, train_stream=TRAIN_STREAM, heldout_stream=HELDOUT_STREAM,
                        format_version=sdm.FORMAT_VERSION)
    model.save(a.out)
    print(f"trained in {time.perf_counter() - t0:.0f} s; fine NME on training starts "
          f"{model.calibration['train_fine_nme_mean']:.4f}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
