"""Train the region stages (:mod:`facedt_usd.landmarks.regions`) of an SDM model.

    python -m facedt_train.train_regions \\
        --data ../shared/data/ict-facekit/ict_facekit.npz \\
        --base facedt_usd/landmarks/models/sdm68.npz --out facedt_usd/landmarks/models/sdm68.npz \\
        [--workers 2] [-v]

The base model's cascade is kept as it is (its arrays are copied); only the region stages are
(re)trained and stored beside it, on native-resolution renders. Seeded and deterministic, like
:mod:`facedt_train.train`:

* scenes ``first_index..first_index+scenes-1`` of ``synth.TRAIN_STREAM`` (never used by the base
  training, which draws indices below 10 000), each at a resolution drawn in
  ``[res_min, res_max]`` (so the region warps see the range of scales of real renders), each
  also mirrored;
* the start of every sample is what the pipeline gives the regions: the base detector's result
  on that render (its mirror for the mirrored render), plus two jittered copies (the detection
  and the truth, the region's points moved by a random similarity and per-point noise);
* every stage's ridge factor is chosen among candidates on every 10th scene held out, then the
  stage is refitted on all samples.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from facedt_train.parallel import SHARED, chunks, pmap, shared
from facedt_train.ridge import ridge
from facedt_usd.landmarks.features import local_descriptors
from facedt_usd.landmarks.ibug import mirror_points
from facedt_usd.landmarks.regions import Region, region_frame, region_integrals
from facedt_usd.landmarks.warp import apply_affine, extent

__all__ = ["DEFAULTS", "REGION_DEFS", "frame_size", "jitter", "fit_region", "render_detect",
           "fit_regions", "train_regions", "main"]

log = logging.getLogger(__name__)

#: name -> (iBUG indices on the subject's right / self-symmetric, mirrored pair, default scale,
#: RNG stream of its jitter). The stream numbers are fixed (they were the region's position in a
#: longer list that also held nose and jaw regions, measured and dropped:
#: docs/landmarks-detector.md), so the shipped model's regions reproduce.
REGION_DEFS = {
    "eye": (tuple(range(36, 42)), True, 4.0, 1),
    "brow": (tuple(range(17, 22)), True, 4.0, 2),
    "mouth": (tuple(range(48, 68)), False, 4.0, 4),
}

DEFAULTS = {"scenes": 4000, "first_index": 100_000, "res_min": 384, "res_max": 640, "seed": 11,
            "regions": ["eye", "mouth", "brow"], "stages": 4, "scales": {},
            "patches_fine": [16.0, 12.0, 9.0, 7.0], "ridge": [0.1, 0.3, 1.0, 3.0, 10.0],
            "shift": 0.02, "scale_sd": 0.04, "rot_sd": 3.0, "point_sd": 0.01}


def _render_detect(i):
    """Scene ``first_index + i``: (image, truth (68, 2), base detection (68, 2))."""
    from facedt_train.synth import SCAN_FIRST, SCAN_KIND, TRAIN_STREAM, make_scene

    d = SHARED
    rng = np.random.default_rng([d["seed"], 0, i])
    res = int(rng.integers(d["res_min"], d["res_max"] + 1))
    if i >= d["scenes"]:  # the extra raw-scan scenes, after the cascade's
        s = make_scene(d["ict"], TRAIN_STREAM, SCAN_FIRST + d["first_index"] + i - d["scenes"],
                       resolution=res, kind=SCAN_KIND)
    else:
        s = make_scene(d["ict"], TRAIN_STREAM, d["first_index"] + i, resolution=res,
                       stylized=d["stylized"])
    det = d["detector"].detect(s.image, s.valid)
    return s.image, s.truth, det.points


def frame_size(mean_shape, idx, scale: float, patch_max: float) -> int:
    """Side (px, even) of a region's frame: the region's points of ``mean_shape`` (68, 2) at
    ``scale`` plus the largest patch on each side and a small border."""
    side = scale * extent(mean_shape[np.asarray(idx)]) + 2.0 * patch_max + 8.0
    return int(2 * np.ceil(side / 2.0))


def jitter(points, eye: float, rng, cfg: dict) -> np.ndarray:
    """``points`` (k, 2) moved by a random similarity about their centroid plus noise.

    eye : outer-eye distance (px), the unit of ``cfg["shift"]`` and ``cfg["point_sd"]``;
    ``cfg["scale_sd"]``, ``cfg["rot_sd"]`` (degrees) draw the similarity.
    """
    c = points.mean(axis=0)
    s = 1.0 + rng.normal(0.0, cfg["scale_sd"])
    a = np.radians(rng.normal(0.0, cfg["rot_sd"]))
    r = s * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    out = (points - c) @ r.T + c + rng.normal(0.0, cfg["shift"], 2) * eye
    return out + rng.normal(0.0, cfg["point_sd"], points.shape) * eye


def _image(j):
    img = SHARED["images"][j // 2]
    return np.ascontiguousarray(img[:, ::-1]) if j % 2 else img


def _region_chunk(ab):
    """Descriptors and targets of samples a..b-1 (shared: owners, frames, cur, goal, size...)."""
    a, b = ab
    d = SHARED
    k = len(d["idx"])
    X = np.empty((b - a, k * 128), np.float32)
    Y = np.empty((b - a, 2 * k), np.float32)
    last = None
    for q in range(a, b):
        j = d["owners"][q]
        if j != last:
            img, last = _image(j), j
        integ = region_integrals(img, d["frames"][q], d["size"])
        X[q - a] = local_descriptors(integ, d["cur"][q], d["patch"])
        Y[q - a] = (d["goal"][q] - d["cur"][q]).ravel()
    return X, Y


def fit_region(name, images, truths, dets, mean_shape, cfg, workers, val_scene):
    """Train region ``name`` on images (2 per scene: render, mirror) -> :class:`Region`.

    truths, dets : (2 S, 68, 2) ground truth and base detections per image; ``val_scene``
    (S,) bool: scenes held out for the ridge choice.
    """
    idx, paired, scale, stream = REGION_DEFS[name]
    scale = float(cfg["scales"].get(name, scale))
    idx = np.asarray(idx)
    patches = [float(p) * scale for p in cfg["patches_fine"]]
    size = frame_size(mean_shape, idx, scale, max(patches))
    owners, frames, cur, goal = [], [], [], []
    for j in range(len(truths)):
        truth, det = truths[j], dets[j]
        eye = float(np.linalg.norm(truth[36] - truth[45]))
        rng = np.random.default_rng([cfg["seed"], stream, j])
        for base, jit in ((det, False), (det, True), (truth, True)):
            start = np.array(base)
            if jit:
                start[idx] = jitter(start[idx], eye, rng, cfg)
            m = region_frame(start, mean_shape, idx, scale, size)
            owners.append(j)
            frames.append(m)
            cur.append(apply_affine(m, start[idx]))
            goal.append(apply_affine(m, truth[idx]))
    owners = np.asarray(owners)
    cur = np.asarray(cur)
    goal = np.asarray(goal)
    val = val_scene[owners // 2]
    region = Region(name=name, idx=idx, scale=scale, size=size, paired=paired)
    with shared(images=images, owners=owners, frames=frames, goal=goal, idx=idx, size=size,
                cur=cur, patch=patches[0]):
        for k, patch in enumerate(patches):
            SHARED.update(cur=cur, patch=patch)
            parts = pmap(_region_chunk, chunks(len(owners)), workers)
            X = np.concatenate([p[0] for p in parts])
            Y = np.concatenate([p[1] for p in parts])
            before = np.linalg.norm(Y[val].reshape(-1, len(idx), 2), axis=2).mean()
            st = ridge(X, Y, cfg["ridge"], val=val)
            cur = cur + st(X).reshape(cur.shape)
            after = np.linalg.norm((goal - cur)[val], axis=2).mean()
            log.info("region %s stage %d (patch %.1f px, frame %d px, %d samples x %d): "
                     "held-out starts %.3f px -> %.3f px after the refit on all", name, k,
                     patch, size, len(X), X.shape[1], before, after)
            region.patches.append(patch)
            region.stages.append(st)
    return region


def render_detect(data: str, model, cfg: dict, workers: int = 2):
    """The training renders and the base detections: list of (image, truth, detection)."""
    from facedt_train.synth import ICTModel
    from facedt_usd.landmarks.sdm import SDMDetector

    detector = SDMDetector(model, use_regions=False)
    t0 = time.perf_counter()
    with shared(ict=ICTModel(data), detector=detector, seed=cfg["seed"],
                res_min=cfg["res_min"], res_max=cfg["res_max"],
                first_index=cfg["first_index"], stylized=cfg.get("stylized", 0.0),
                scenes=cfg["scenes"]):
        scenes = pmap(_render_detect, range(cfg["scenes"] + cfg.get("scans", 0)), workers)
    log.info("%d scenes rendered and detected in %.0f s", len(scenes), time.perf_counter() - t0)
    return scenes


def fit_regions(model, scenes, cfg: dict, workers: int = 2) -> list:
    """Every region of ``cfg["regions"]`` trained on ``scenes`` (from :func:`render_detect`)."""
    images = [s[0] for s in scenes]
    truths, dets = [], []
    for image, truth, det in scenes:
        w = image.shape[1]
        truths += [truth, mirror_points(truth, w)]
        dets += [det, mirror_points(det, w)]
    val_scene = np.arange(len(scenes)) % 10 == 0
    regions = []
    for name in cfg["regions"]:
        t1 = time.perf_counter()
        regions.append(fit_region(name, images, np.asarray(truths), np.asarray(dets),
                                  model.mean_shape, cfg, workers, val_scene))
        log.info("region %s trained in %.0f s", name, time.perf_counter() - t1)
    return regions


def train_regions(data: str, base: str, cfg: dict, workers: int = 2):
    """Base model (path) + trained regions -> :class:`sdm.SDMModel`."""
    from facedt_usd.landmarks.sdm import SDMModel

    model = SDMModel.load(base)
    model.regions = []
    scenes = render_detect(data, model, cfg, workers)
    model.regions = fit_regions(model, scenes, cfg, workers)
    model.config = dict(model.config, regions=cfg)
    return model


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m facedt_train.train_regions",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="ict_facekit.npz")
    ap.add_argument("--base", required=True, help="SDM model whose cascade is kept")
    ap.add_argument("--out", required=True, help="output model (.npz)")
    ap.add_argument("--scenes", type=int, default=DEFAULTS["scenes"])
    ap.add_argument("--regions", nargs="+", choices=list(REGION_DEFS),
                    default=DEFAULTS["regions"])
    ap.add_argument("--patches", type=float, nargs="+", default=DEFAULTS["patches_fine"],
                    help="patch side per stage in fine-frame px (x region scale)")
    ap.add_argument("--stylized", type=float, default=0.0,
                    help="share of stylized scenes (synth.STYLE_KINDS); 0 (default) = the scenes "
                         "of the shipped model (key then left out of the stored config)")
    ap.add_argument("--scans", type=int, default=0,
                    help="raw-scan scenes added to the others (synth.SCAN_KIND); 0 (default) "
                         "leaves the key out of the stored config")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s: %(message)s")
    cfg = dict(DEFAULTS, scenes=args.scenes, regions=list(args.regions),
               patches_fine=list(args.patches), stages=len(args.patches))
    if args.stylized > 0:
        cfg["stylized"] = args.stylized
    if args.scans > 0:
        cfg["scans"] = args.scans
    t0 = time.perf_counter()
    model = train_regions(args.data, args.base, cfg, workers=args.workers)
    model.save(args.out)
    log.info("saved %s in %.0f s", args.out, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
