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
            "prefilter": False}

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
    s = make_scene(_SHARED["ict"], TRAIN_STREAM, i, resolution=res)
    return s.image, s.valid, s.truth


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
          val: np.ndarray | None = None) -> LinearStage:
    """Ridge regression Y ~ (X - mu) W + b with lambda = factor * mean Gram diagonal.

    X : (N, D) float32, Y : (N, K). ``factor`` is a float or a list of candidates; with several
    candidates and ``val`` ((N,) bool, validation rows) each candidate is fitted on the other
    rows, the one with the lowest validation error is kept and refitted on all rows. W is
    optionally truncated to ``rank`` by SVD. Uses the dual (N x N) system when N < D.
    Returns a LinearStage (its ``factor`` chosen is logged).
    """
    factors = [float(f) for f in np.atleast_1d(factor)]
    mu = X.mean(axis=0)
    Xc = np.asarray(X - mu, dtype=np.float32)
    b = Y.mean(axis=0)
    Yc = np.asarray(Y - b, dtype=np.float32)
    n, d = Xc.shape
    if n < d:
        Xc64 = Xc.astype(np.float64)
        lam = factors[0] * float((Xc64 ** 2).sum()) / d
        K = Xc64 @ Xc64.T
        K[np.diag_indices(n)] += lam
        A = scipy.linalg.solve(K, Yc.astype(np.float64), assume_a="pos")
        return _stage(mu, Xc64.T @ A, b, rank)
    if len(factors) > 1 and val is not None and val.any() and (~val).any():
        tr = ~val
        G = Xc[tr].T @ Xc[tr]
        XtY = Xc[tr].T @ Yc[tr]
        scale = np.trace(G) / d
        errs = []
        for f in factors:
            W = _solve(G, XtY, f * scale)
            r = Xc[val] @ W - Yc[val]
            errs.append(float(np.sqrt((r.reshape(len(r), -1, 2) ** 2).sum(-1)).mean())
                        if r.shape[1] % 2 == 0 else float((r ** 2).mean()))
        best = factors[int(np.argmin(errs))]
        log.info("ridge factors %s: validation error %s -> %.3g", factors,
                 [round(e, 4) for e in errs], best)
        G += Xc[val].T @ Xc[val]
        XtY += Xc[val].T @ Yc[val]
    else:
        best = factors[0]
        G = Xc.T @ Xc
        XtY = Xc.T @ Yc
    W = _solve(G, XtY, best * np.trace(G) / d)
    return _stage(mu, W, b, rank)


def _solve(G, rhs, lam):
    """(G + lam I)^-1 rhs by Cholesky; float32 G (d, d) is enough with the ridge term."""
    Gl = G + np.float32(lam) * np.eye(len(G), dtype=G.dtype)
    c = scipy.linalg.cho_factor(Gl, overwrite_a=True, check_finite=False)
    return scipy.linalg.cho_solve(c, rhs, check_finite=False).astype(np.float32)


def fit_fine_stages(images, truths, owners, starts, mean_shape, patches, ridge_factor=0.3,
                    rank=None, frame: int = FRAME, val=None, workers: int = 1):
    """Train the fine SDM stages.

    images : list of (H, W) uint8; truths : list of (68, 2); owners : (N,) image index of each
    start; starts : (N, 68, 2) initial shapes; ``frame`` the fine frame side (px) the mean shape
    (68, 2) lives in; ``ridge_factor`` a float or candidates chosen per stage on ``val`` ((N,)
    bool). Returns (list of LinearStage, (N, 68, 2) shapes after the last stage).
    """
    cur = np.array(starts, dtype=np.float64)
    owners = np.asarray(owners)
    stages = []
    t0 = time.perf_counter()
    for k, patch in enumerate(patches):
        X, Y = _features("fine", len(cur), workers, images=images, truths=truths, owners=owners,
                         cur=cur, mean_shape=mean_shape, patch=patch, frame=frame)
        st = ridge(X, Y, ridge_factor, rank=rank, val=val)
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
                  large_every: int = 0, large_factor: float = 1.75):
    """Training scenes 0..renders-1 of TRAIN_STREAM, each also mirrored.

    Every ``large_every``-th scene is rendered at ``resolution * large_factor`` (0 = never), so
    the cascade also learns from faces it must shrink, as at inference on 512 px renders.

    Returns (images list of (H, W) uint8, valids list of (H, W) bool, truths list of (68, 2)),
    image ``2 i`` is scene i, ``2 i + 1`` its mirror.
    """
    from facedt_usd.landmarks.synth import ICTModel

    _SHARED.update(ict=ICTModel(data), resolution=resolution, large_every=large_every,
                   large_factor=large_factor)
    try:
        scenes = _pmap(_render_one, range(renders), workers)
    finally:
        _SHARED.pop("ict", None)
    images, valids, truths = [], [], []
    for image, valid, truth in scenes:
        w = image.shape[1]
        images += [image, np.ascontiguousarray(image[:, ::-1])]
        valids += [valid, np.ascontiguousarray(valid[:, ::-1])]
        truths += [truth, mirror_points(truth, w)]
    return images, valids, truths


def train(data: str, renders: int, resolution: int, seed: int, coarse_stages: int,
          patches, ridge_factor, rank: int, n_hyp: int, fine_starts: int = 3,
          frame: int = FRAME, mean_extent: float = MEAN_EXTENT, workers: int = 1,
          large_every: int = 0, large_factor: float = 1.75, ridge_coarse=None) -> SDMModel:
    """Render the training scenes and fit the whole model (see the module docstring).

    Descriptors are computed with ``sdm.PREFILTER`` as set by the caller (:func:`main` turns it
    off: the shipped model was trained on plain bilinear warps; inference prefilters).
    """
    t0 = time.perf_counter()
    images, valids, truths = render_scenes(data, renders, resolution, workers, large_every,
                                           large_factor)
    log.info("rendered %d scenes in %.1f s", renders, time.perf_counter() - t0)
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
    stages, f_cur = fit_fine_stages(images, truths, f_owner, f_cur, mean_shape, patches,
                                    ridge_factor, rank, frame, val=img_val[f_owner],
                                    workers=workers)
    proto.fine.extend(stages)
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
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes for rendering and descriptors (output does not depend on it)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(message)s", stream=sys.stderr)
    cfg = dict(DEFAULTS, renders=a.renders, resolution=a.resolution, seed=a.seed)
    t0 = time.perf_counter()
    prefilter = sdm.PREFILTER
    sdm.PREFILTER = bool(cfg["prefilter"])
    try:
        model = train(a.data, cfg["renders"], cfg["resolution"], cfg["seed"],
                      cfg["coarse_stages"], cfg["patches"], cfg["ridge"], cfg["rank"],
                      cfg["hypotheses"], cfg["fine_starts"], cfg["frame"], cfg["mean_extent"],
                      workers=a.workers, large_every=cfg["large_every"],
                      large_factor=cfg["large_factor"], ridge_coarse=cfg["ridge_coarse"])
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
