"""Train the built-in SDM landmark cascade on renders of ICT-FaceKit heads.

    python -m facedt_train.train --data ../shared/data/ict-facekit/ict_facekit.npz \\
        --out facedt_usd/landmarks/models/sdm68.npz [--workers 2] [-v]

(from the repository root; then :mod:`facedt_train.train_regions` adds the region stages).

Seeded and deterministic: the scenes are :func:`synth.make_scene` draws of
``synth.TRAIN_STREAM`` (index 0..renders-1), every perturbation comes from
``np.random.default_rng(seed)`` in the parent process. Each render is used as-is and mirrored
(iBUG permutation). Rendering and descriptors run in ``--workers`` forked processes (default 2);
each item's result depends only on the item, so the model is the same for any worker count.
Each fine stage trains on ``fine_starts`` starts per image (the coarse result and perturbed mean
shapes); the ridge factor of every stage is chosen among candidates on every 10th scene (and its
mirror) held out, then refitted on all. Same command, same bytes: the shipped model
(``sha256 a1e035f1...``) is what the two commands of the package docstring write.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import numpy as np

from facedt_train.parallel import SHARED, chunks, pmap, shared
from facedt_train.ridge import ridge
from facedt_usd.landmarks import sdm
from facedt_usd.landmarks.ibug import mirror_points
from facedt_usd.landmarks.sdm import (
    CROP,
    SDMModel,
    coarse_features,
    crop_transform,
    fine_features,
    similarity,
)
from facedt_usd.landmarks.warp import apply_affine, extent, invert_affine

__all__ = ["DEFAULTS", "RECORDED", "train", "fit_fine_stages", "render_scenes", "main"]

log = logging.getLogger(__name__)

DEFAULTS = {"renders": 2800, "resolution": 288, "seed": 7, "coarse_stages": 3,
            "patches": [40.0, 34.0, 28.0, 24.0, 20.0, 16.0], "ridge_coarse": [0.3, 1.0, 3.0],
            "ridge": [0.3, 1.0, 3.0], "rank": 80, "hypotheses": 3, "fine_starts": 2,
            "frame": 160, "mean_extent": 105.0}

#: Options of the training that were measured, not kept, and removed (pose-selected late stages,
#: extra near-frontal scenes, a share of large renders, prefiltered warps; the findings are in
#: docs/landmarks-detector.md). The shipped model's metadata records them with these values (the
#: ones it was trained with); they are written unchanged so the command reproduces its bytes.
RECORDED = {"large_every": 0, "large_factor": 1.75, "prefilter": False, "pose_split": 0,
            "pose_bin": 10.0, "pose_margin": 6.0, "frontal_extra": 0, "frontal_yaw": 22.0}


# ----------------------------------------------------------------------------- worker functions
def _render_one(i):
    from facedt_train.synth import SCAN_FIRST, SCAN_KIND, TRAIN_STREAM, make_scene

    if i >= SHARED["renders"]:  # the extra raw-scan scenes
        s = make_scene(SHARED["ict"], TRAIN_STREAM, SCAN_FIRST + i - SHARED["renders"],
                       resolution=SHARED["resolution"], kind=SCAN_KIND)
        return s.image, s.valid, s.truth
    s = make_scene(SHARED["ict"], TRAIN_STREAM, i, resolution=SHARED["resolution"],
                   stylized=SHARED["stylized"], accessories=SHARED["accessories"])
    return s.image, s.valid, s.truth


def _fine_chunk(ab):
    """Fine descriptors and targets of samples a..b-1 (shared: images, truths, owners, cur)."""
    a, b = ab
    d = SHARED
    X = np.empty((b - a, 68 * 128), np.float32)
    Y = np.empty((b - a, 136), np.float32)
    for q in range(a, b):
        i = d["owners"][q]
        f, m, local = fine_features(d["images"][i], d["cur"][q], d["mean_shape"], d["patch"],
                                    d["frame"])
        X[q - a] = f
        Y[q - a] = (apply_affine(m, d["truths"][i]) - local).ravel()
    return X, Y


def _coarse_chunk(ab):
    a, b = ab
    d = SHARED
    X = np.empty((b - a, d["coarse_dim"]), np.float32)
    Y = np.empty((b - a, 136), np.float32)
    for q in range(a, b):
        i = d["owners"][q]
        f, m = coarse_features(d["images"][i], d["cur"][q])
        X[q - a] = f
        Y[q - a] = ((apply_affine(m, d["truths"][i]) - apply_affine(m, d["cur"][q]))
                    / CROP).ravel()
    return X, Y


def _cls_chunk(ab):
    """Classifier descriptors of items a..b-1 (shared: images, items (i, shape, flip, label))."""
    a, b = ab
    d = SHARED
    X = np.empty((b - a, 68 * 128), np.float32)
    for q in range(a, b):
        i, shape, flip, _ = d["items"][q]
        img = np.ascontiguousarray(d["images"][i][::-1]) if flip else d["images"][i]
        X[q - a] = fine_features(img, shape, d["mean_shape"], d["patch"], d["frame"])[0]
    return X


def _features(kind, n, workers, **inputs):
    """Stacked (X (n, D) float32, Y (n, 136) float32) of all samples."""
    with shared(**inputs):
        parts = pmap(_fine_chunk if kind == "fine" else _coarse_chunk, chunks(n), workers)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


# ----------------------------------------------------------------------------- stages
def fit_fine_stages(images, truths, owners, starts, mean_shape, patches, ridge_factor=0.3,
                    rank=None, frame: int = 160, val=None, workers: int = 1):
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
            cur[q] = apply_affine(invert_affine(m), apply_affine(m, s) + upd[q])
        err = np.array([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        msg = ""
        if val is not None and val.any():
            msg = f", validation {err[val].mean():.4f}"
        log.info("fine stage %d (patch %.0f): NME mean %.4f median %.4f%s (%.1f s)", k, patch,
                 err.mean(), np.median(err), msg, time.perf_counter() - t0)
        del X, Y
    return stages, cur


def _mean_shape(truths, frame, mean_extent):
    norm = []
    for t in truths:
        c = 0.5 * (t.min(0) + t.max(0))
        norm.append((t - c) / extent(t))
    m = np.mean(norm, axis=0)
    m = m / extent(m) * mean_extent
    return m + (frame / 2.0 - 0.5)


def _hypotheses(truths, valids, k, rows_per_size: int = 1):
    """(k x rows_per_size, 3) face extent / box width, centre y below box top / width, centre x
    offset / width (set to 0): the medians of ``k`` groups by face size, each split into
    ``rows_per_size`` groups by the centre's height (ears, hair and hats above a head move the
    box's top, so one height per size does not fit every silhouette)."""
    rows = []
    for t, v in zip(truths, valids):
        r, c = np.nonzero(v)
        w = float(c.max() - c.min() + 1)
        cen = 0.5 * (t.min(0) + t.max(0))
        cx = 0.5 * (c.min() + c.max())
        rows.append([extent(t) / w, (cen[1] - r.min()) / w, (cen[0] - cx) / w])
    rows = np.array(rows)
    order = np.argsort(rows[:, 0], kind="stable")
    groups = []
    for g in np.array_split(order, k):
        by_y = g[np.argsort(rows[g, 1], kind="stable")]
        groups += np.array_split(by_y, rows_per_size)
    return np.array([np.median(rows[g], axis=0) for g in groups]) * [1, 1, 0]


def _perturb(unit, truth, rng, scale_sd, shift, rot_sd):
    c = 0.5 * (truth.min(0) + truth.max(0))
    ext = extent(truth)
    f = np.exp(rng.uniform(-scale_sd, scale_sd))
    a = np.radians(rng.normal(0, rot_sd))
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (unit @ r.T) * ext * f + c + rng.uniform(-shift, shift, 2) * ext


def render_scenes(data: str, renders: int, resolution: int, workers: int = 1,
                  stylized: float = 0.0, accessories: bool = False, scans: int = 0):
    """Training scenes 0..renders-1 of TRAIN_STREAM (a share ``stylized`` of them of the
    stylized kinds, with ``accessories`` ears, hair and hats, :func:`synth.make_scene`) and
    ``scans`` raw-scan scenes (indices ``synth.SCAN_FIRST`` on), each also mirrored.

    Returns (images list of (H, W) uint8, valids list of (H, W) bool, truths list of (68, 2)):
    image ``2 i`` is scene i, ``2 i + 1`` its mirror.
    """
    from facedt_train.synth import ICTModel

    with shared(ict=ICTModel(data), resolution=resolution, stylized=stylized,
                accessories=accessories, renders=renders):
        scenes = pmap(_render_one, range(renders + scans), workers)
    images, valids, truths = [], [], []
    for image, valid, truth in scenes:
        w = image.shape[1]
        images += [image, np.ascontiguousarray(image[:, ::-1])]
        valids += [valid, np.ascontiguousarray(valid[:, ::-1])]
        truths += [truth, mirror_points(truth, w)]
    return images, valids, truths


def _fit_coarse(proto, images, valids, truths, unit, rng, n_stages, ridge_factor, img_val,
                workers, t0):
    """Coarse stages (appended to ``proto.coarse``) from the nearest silhouette hypothesis and
    two large perturbations per image. Returns (owners (3 N,), shapes (3 N, 68, 2)) after them."""
    owners, cur = [], []
    for i in range(len(images)):
        starts = proto.start_shapes(valids[i])
        ci = 0.5 * (truths[i].min(0) + truths[i].max(0))
        near = min(starts, key=lambda s: abs(np.log(extent(s) / extent(truths[i])))
                   + np.linalg.norm(s.mean(0) - ci) / extent(truths[i]))
        cur += [near, _perturb(unit, truths[i], rng, 0.6, 0.3, 6),
                _perturb(unit, truths[i], rng, 0.6, 0.3, 6)]
        owners += [i, i, i]
    owners = np.array(owners)
    cur = np.array(cur)
    coarse_dim = len(coarse_features(images[0], cur[0])[0])
    for j in range(n_stages):
        X, Y = _features("coarse", len(cur), workers, images=images, truths=truths,
                         owners=owners, cur=cur, coarse_dim=coarse_dim)
        st = ridge(X, Y, ridge_factor, val=img_val[owners])
        proto.coarse.append(st)
        upd = st(X).reshape(-1, 68, 2) * CROP
        for k, s in enumerate(cur):
            m = crop_transform(s)
            cur[k] = apply_affine(invert_affine(m), apply_affine(m, s) + upd[k])
        err = np.mean([sdm.nme(c, truths[i]) for c, i in zip(cur, owners)])
        log.info("coarse stage %d: NME %.4f (%.1f s)", j, err, time.perf_counter() - t0)
    return owners, cur


def _fit_classifier(proto, images, truths, f_cur, f_owner, fine_starts, unit, rng, patch,
                    ridge_factor, frame, workers):
    """Face / non-face classifier on the last descriptors: the cascade's results (+1), shifted
    and upside-down shapes (-1). Sets ``proto.classifier``; returns (pos, neg) scores."""
    mean_shape = proto.mean_shape
    items = [(i, c, False, 1.0) for c, i in zip(f_cur[::fine_starts], f_owner[::fine_starts])]
    for i in range(len(images)):
        t = truths[i]
        ext = extent(t)
        ang = rng.uniform(0, 2 * np.pi)
        bad = _perturb(unit, apply_affine(similarity(unit, t), unit), rng, 0.5, 0.0, 8)
        bad = bad + np.array([np.cos(ang), np.sin(ang)]) * ext * rng.uniform(0.3, 0.7)
        items.append((i, bad, False, -1.0))
        if i % 2 == 0:  # upside down: flip vertically, upright shape at the flipped face
            h = images[i].shape[0]
            ft = t.copy()
            ft[:, 1] = h - 1 - ft[:, 1]
            up = t - t.mean(0) + ft.mean(0)
            up = _perturb(unit, apply_affine(similarity(unit, up), unit), rng, 0.1, 0.05, 5)
            items.append((i, up, True, -1.0))
    with shared(images=images, items=items, mean_shape=mean_shape, patch=patch, frame=frame):
        X = np.concatenate(pmap(_cls_chunk, chunks(len(items)), workers))
    Y = np.array([it[3] for it in items])[:, None]
    cls = ridge(X, Y, np.atleast_1d(ridge_factor)[0])
    s = cls(X)[:, 0]
    proto.classifier = cls
    return s[Y[:, 0] > 0], s[Y[:, 0] < 0]


def train(data: str, renders: int, resolution: int, seed: int, coarse_stages: int,
          patches, ridge_factor, rank: int, n_hyp: int, fine_starts: int = 3,
          frame: int = 160, mean_extent: float = 105.0, workers: int = 1,
          ridge_coarse=None, stylized: float = 0.0, accessories: bool = False,
          hyp_rows: int = 1, scans: int = 0) -> SDMModel:
    """Render the training scenes and fit the whole cascade (see the module docstring)."""
    t0 = time.perf_counter()
    images, valids, truths = render_scenes(data, renders, resolution, workers, stylized,
                                           accessories, scans)
    log.info("rendered %d scenes in %.1f s", len(images) // 2, time.perf_counter() - t0)
    rng = np.random.default_rng(seed)
    mean_shape = _mean_shape(truths, frame, mean_extent)
    unit = mean_shape - 0.5 * (mean_shape.min(0) + mean_shape.max(0))
    unit = unit / extent(unit)
    hyp = _hypotheses(truths, valids, n_hyp, hyp_rows)
    proto = SDMModel(mean_shape=mean_shape, coarse=[], fine=[], patches=list(patches),
                     classifier=None, hypotheses=hyp, frame=int(frame))
    n = len(images)
    # validation rows for the ridge factor: every 10th scene (with its mirror)
    img_val = (np.arange(n) // 2) % 10 == 9
    owners, cur = _fit_coarse(proto, images, valids, truths, unit, rng, coarse_stages,
                              ridge_factor if ridge_coarse is None else ridge_coarse, img_val,
                              workers, t0)
    # ---- fine stages: starts = coarse result of the hypothesis start + perturbed mean shapes
    f_owner, f_cur = [], []
    for k in range(0, len(cur), 3):
        i = owners[k]
        f_cur.append(cur[k])
        f_owner.append(i)
        base = apply_affine(similarity(unit, truths[i]), unit)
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
    pos, neg = _fit_classifier(proto, images, truths, f_cur, f_owner, fine_starts, unit, rng,
                               patches[-1], ridge_factor, frame, workers)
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
    ap = argparse.ArgumentParser(prog="python -m facedt_train.train",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="ict_facekit.npz")
    ap.add_argument("--out", required=True, help="output model .npz")
    ap.add_argument("--renders", type=int, default=DEFAULTS["renders"])
    ap.add_argument("--resolution", type=int, default=DEFAULTS["resolution"])
    ap.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    ap.add_argument("--patches", type=float, nargs="+", default=DEFAULTS["patches"],
                    help="fine stage patch sizes (px in the fine frame), one per stage")
    ap.add_argument("--ridge", type=float, nargs="+", default=DEFAULTS["ridge"],
                    help="ridge factor candidates of the fine stages")
    ap.add_argument("--stylized", type=float, default=0.0,
                    help="share of stylized scenes (synth.STYLE_KINDS); 0 (default) = the scenes "
                         "of the shipped model (the key is then left out of the model's config, "
                         "so the command still writes its bytes)")
    ap.add_argument("--accessories", action="store_true",
                    help="stylized heads may wear ears, hair and hats (stylize.add_accessories)")
    ap.add_argument("--scans", type=int, default=0,
                    help="raw-scan scenes added to the others (synth.SCAN_KIND); 0 (default) "
                         "leaves the key out of the model's config")
    ap.add_argument("--rank", type=int, default=DEFAULTS["rank"],
                    help="rank of each fine stage's stored matrix (SVD)")
    ap.add_argument("--hyp-rows", type=int, default=1,
                    help="start hypotheses per face size, by height below the box's top")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes for rendering and descriptors (output does not depend on it)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(message)s", stream=sys.stderr)
    cfg = dict(DEFAULTS, renders=a.renders, resolution=a.resolution, seed=a.seed,
               patches=list(a.patches), ridge=list(a.ridge), rank=a.rank)
    if a.stylized > 0:  # keys left out at their defaults: the command still writes old bytes
        cfg["stylized"] = a.stylized
    if a.accessories:
        cfg["accessories"] = True
    if a.scans > 0:
        cfg["scans"] = a.scans
    if a.hyp_rows != 1:
        cfg["hyp_rows"] = a.hyp_rows
    t0 = time.perf_counter()
    model = train(a.data, cfg["renders"], cfg["resolution"], cfg["seed"],
                  cfg["coarse_stages"], cfg["patches"], cfg["ridge"], cfg["rank"],
                  cfg["hypotheses"], cfg["fine_starts"], cfg["frame"], cfg["mean_extent"],
                  workers=a.workers, ridge_coarse=cfg["ridge_coarse"],
                  stylized=cfg.get("stylized", 0.0), accessories=cfg.get("accessories", False),
                  hyp_rows=cfg.get("hyp_rows", 1), scans=cfg.get("scans", 0))
    from facedt_train.synth import HELDOUT_STREAM, TRAIN_STREAM

    model.config = dict(cfg, **RECORDED, train_stream=TRAIN_STREAM,
                        heldout_stream=HELDOUT_STREAM, format_version=sdm.FORMAT_VERSION)
    model.save(a.out)
    print(f"trained in {time.perf_counter() - t0:.0f} s; fine NME on training starts "
          f"{model.calibration['train_fine_nme_mean']:.4f}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
