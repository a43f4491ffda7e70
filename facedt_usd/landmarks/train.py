"""Train the built-in SDM landmark model on renders of ICT-FaceKit heads.

    python -m facedt_usd.landmarks.train --data ../shared/data/ict-facekit/ict_facekit.npz \\
        --out facedt_usd/landmarks/models/sdm68.npz

Seeded and deterministic: the scenes are :func:`synth.make_scene` draws of
``synth.TRAIN_STREAM`` (index 0..renders-1), every perturbation comes from
``np.random.default_rng(seed)``. Each render is used as-is and mirrored (iBUG permutation).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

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

DEFAULTS = {"renders": 1400, "resolution": 288, "seed": 7, "coarse_stages": 3,
            "patches": [32.0, 28.0, 22.0, 18.0, 16.0], "ridge": 0.3, "rank": 48,
            "hypotheses": 3}


def ridge(X: np.ndarray, Y: np.ndarray, factor: float, rank: int | None = None) -> LinearStage:
    """Ridge regression Y ~ (X - mu) W + b with lambda = factor * mean Gram diagonal.

    X : (N, D) float32, Y : (N, K) -> LinearStage (W optionally truncated to ``rank`` by SVD).
    Uses the dual (N x N) system when N < D.
    """
    mu = X.mean(axis=0)
    Xc = (X - mu).astype(np.float32)
    b = Y.mean(axis=0)
    Yc = (Y - b).astype(np.float64)
    n, d = Xc.shape
    lam = factor * float((Xc.astype(np.float64) ** 2).sum()) / d
    if n < d:
        K = (Xc @ Xc.T).astype(np.float64)
        K[np.diag_indices(n)] += lam
        A = scipy.linalg.solve(K, Yc, assume_a="pos")
        W = Xc.T.astype(np.float64) @ A
    else:
        G = (Xc.T @ Xc).astype(np.float64)
        G[np.diag_indices(d)] += lam
        W = scipy.linalg.solve(G, Xc.T.astype(np.float64) @ Yc, assume_a="pos")
    if rank is not None and rank < min(W.shape):
        U, S, Vt = np.linalg.svd(W, full_matrices=False)
        return LinearStage(mu.astype(np.float32), (U[:, :rank] * S[:rank]).astype(np.float32),
                           Vt[:rank].astype(np.float32), b.astype(np.float32))
    return LinearStage(mu.astype(np.float32), W.astype(np.float32),
                       np.eye(W.shape[1], dtype=np.float32), b.astype(np.float32))


def fit_fine_stages(images, truths, owners, starts, mean_shape, patches, ridge_factor=0.3,
                    rank=None):
    """Train the fine SDM stages.

    images : list of (H, W) uint8; truths : list of (68, 2); owners : (N,) image index of each
    start; starts : (N, 68, 2) initial shapes. Returns (list of LinearStage, (N, 68, 2) shapes
    after the last stage).
    """
    cur = np.array(starts, dtype=np.float64)
    stages = []
    t0 = time.perf_counter()
    for k, patch in enumerate(patches):
        X, Y = [], []
        for s, i in zip(cur, owners):
            f, m, local = fine_features(images[i], s, mean_shape, patch)
            X.append(f)
            Y.append((_apply(m, truths[i]) - local).ravel())
        X = np.array(X)
        st = ridge(X, np.array(Y), ridge_factor, rank=rank)
        stages.append(st)
        upd = st(X).reshape(-1, 68, 2)
        for q, (s, i) in enumerate(zip(cur, owners)):
            m = similarity(s, mean_shape)
            cur[q] = _apply(_invert(m), _apply(m, s) + upd[q])
        err = np.array([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        log.info("fine stage %d: NME mean %.4f median %.4f (%.1f s)", k, err.mean(),
                 np.median(err), time.perf_counter() - t0)
        del X
    return stages, cur


def _mean_shape(truths):
    norm = []
    for t in truths:
        c = 0.5 * (t.min(0) + t.max(0))
        norm.append((t - c) / _extent(t))
    m = np.mean(norm, axis=0)
    m = m / _extent(m) * MEAN_EXTENT
    return m + (FRAME / 2.0 - 0.5)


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


def train(data: str, renders: int, resolution: int, seed: int, coarse_stages: int,
          patches, ridge_factor: float, rank: int, n_hyp: int) -> SDMModel:
    from facedt_usd.landmarks.synth import TRAIN_STREAM, ICTModel, make_scene

    t0 = time.perf_counter()
    ict = ICTModel(data)
    images, valids, truths = [], [], []
    for i in range(renders):
        s = make_scene(ict, TRAIN_STREAM, i, resolution=resolution)
        w = s.image.shape[1]
        images += [s.image, np.ascontiguousarray(s.image[:, ::-1])]
        valids += [s.valid, np.ascontiguousarray(s.valid[:, ::-1])]
        truths += [s.truth, mirror_points(s.truth, w)]
    log.info("rendered %d scenes in %.1f s", renders, time.perf_counter() - t0)
    rng = np.random.default_rng(seed)
    mean_shape = _mean_shape(truths)
    unit = mean_shape - 0.5 * (mean_shape.min(0) + mean_shape.max(0))
    unit = unit / _extent(unit)
    hyp = _hypotheses(truths, valids, n_hyp)
    proto = SDMModel(mean_shape=mean_shape, coarse=[], fine=[], patches=list(patches),
                     classifier=None, hypotheses=hyp)
    n = len(images)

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
    for j in range(coarse_stages):
        X, Y = [], []
        for s, i in zip(cur, owners):
            f, m = coarse_features(images[i], s)
            X.append(f)
            Y.append(((_apply(m, truths[i]) - _apply(m, s)) / CROP).ravel())
        st = ridge(np.array(X), np.array(Y), ridge_factor)
        proto.coarse.append(st)
        for k, (s, i) in enumerate(zip(cur, owners)):
            f, m = coarse_features(images[i], s)
            cur[k] = _apply(_invert(m), _apply(m, s) + st(X[k]).reshape(68, 2) * CROP)
        err = np.mean([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        log.info("coarse stage %d: NME %.4f (%.1f s)", j, err, time.perf_counter() - t0)

    # ---- fine stages: starts = coarse result of the hypothesis start + a perturbed mean shape
    f_owner, f_cur = [], []
    for k in range(0, len(cur), 3):
        i = owners[k]
        f_cur.append(cur[k])
        f_owner.append(i)
        m = similarity(unit, truths[i])
        base = _apply(m, unit)
        f_cur.append(_perturb(unit, base, rng, 0.12, 0.07, 6))
        f_owner.append(i)
    f_owner = np.array(f_owner)
    f_cur = np.array(f_cur)
    stages, f_cur = fit_fine_stages(images, truths, f_owner, f_cur, mean_shape, patches,
                                    ridge_factor, rank)
    proto.fine.extend(stages)
    err = np.array([sdm.nme(c, truths[i]) for c, i in zip(f_cur, f_owner)])

    # ---- face / non-face classifier on the last descriptors
    X, Y = [], []
    for s, i in zip(f_cur[::2], f_owner[::2]):
        X.append(fine_features(images[i], s, mean_shape, patches[-1])[0])
        Y.append(1.0)
    for i in range(n):
        t = truths[i]
        ext = _extent(t)
        ang = rng.uniform(0, 2 * np.pi)
        bad = _perturb(unit, _apply(similarity(unit, t), unit), rng, 0.5, 0.0, 8)
        bad = bad + np.array([np.cos(ang), np.sin(ang)]) * ext * rng.uniform(0.3, 0.7)
        X.append(fine_features(images[i], bad, mean_shape, patches[-1])[0])
        Y.append(-1.0)
        if i % 2 == 0:  # upside down: flip vertically, upright shape at the flipped face
            img = np.ascontiguousarray(images[i][::-1])
            h = img.shape[0]
            ft = t.copy()
            ft[:, 1] = h - 1 - ft[:, 1]
            up = t - t.mean(0) + ft.mean(0)
            up = _perturb(unit, _apply(similarity(unit, up), unit), rng, 0.1, 0.05, 5)
            X.append(fine_features(img, up, mean_shape, patches[-1])[0])
            Y.append(-1.0)
    X = np.array(X)
    Y = np.array(Y)[:, None]
    cls = ridge(X, Y, ridge_factor)
    s = cls(X)[:, 0]
    pos, neg = s[Y[:, 0] > 0], s[Y[:, 0] < 0]
    proto.classifier = cls
    proto.calibration = {"cls_mid": float(0.5 * (np.median(pos) + np.median(neg))),
                         "cls_width": float((np.median(pos) - np.median(neg)) / 10.0),
                         "spread0": 0.05, "mirror0": 0.06,
                         "train_cls_pos_p05": float(np.percentile(pos, 5)),
                         "train_cls_neg_p95": float(np.percentile(neg, 95)),
                         "train_fine_nme_mean": float(err.mean())}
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
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(message)s", stream=sys.stderr)
    cfg = dict(DEFAULTS, renders=a.renders, resolution=a.resolution, seed=a.seed)
    t0 = time.perf_counter()
    model = train(a.data, cfg["renders"], cfg["resolution"], cfg["seed"], cfg["coarse_stages"],
                  cfg["patches"], cfg["ridge"], cfg["rank"], cfg["hypotheses"])
    from facedt_usd.landmarks.synth import HELDOUT_STREAM, TRAIN_STREAM

    model.config = dict(cfg, train_stream=TRAIN_STREAM, heldout_stream=HELDOUT_STREAM,
                        format_version=sdm.FORMAT_VERSION)
    model.save(a.out)
    print(f"trained in {time.perf_counter() - t0:.0f} s; fine NME on training starts "
          f"{model.calibration['train_fine_nme_mean']:.4f}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
