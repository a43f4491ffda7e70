"""Built-in 68-point detector: a Supervised Descent Method cascade (Xiong & De la Torre 2013).

Inference on ``(image, valid)``:

1. **Start hypotheses** from the silhouette's bounding box: the mean shape placed at a few face
   sizes along the top of the silhouette (a mask fills its box, a head with neck and shoulders
   does not). The silhouette only seeds the search; it does not fix the face box.
2. **Coarse stages**: a crop of twice the current face extent around the current shape is resized
   to 64 px; a global descriptor (orientation-histogram grid + thumbnail) drives linear stages
   trained on large offsets (face size x0.55..1.8, shifts of +/-30 %).
3. **Fine stages**: the image is warped into a ``model.frame`` px frame (160 for the shipped
   model) by the similarity that maps the current shape onto the mean shape; SIFT-like 4x4x8
   histograms at the 68 points (integral images) drive ridge-regressed shape updates, patch
   sizes shrinking per stage (40 -> 16 px). The warps only interpolate (no area-averaging), as
   in training.
4. **Choice and confidence**: each hypothesis is scored by a linear face/non-face classifier on
   the descriptors after ``select_after`` fine stages; the best one finishes. It is re-run from
   two perturbed starts (spread) and on the mirrored image (mirror agreement). The points
   returned are the mean of the direct result (averaged with the perturbed re-runs) and the
   un-mirrored result. ``confidence = sigmoid(classifier) * exp(-(spread/s0)^2) *
   exp(-(mirror/m0)^2)`` with spread and mirror distances as fractions of the outer-eye distance.
5. **Region stages** (``model.regions``, :mod:`regions`): the eyes, the mouth and the brows of
   that result are refined by small local cascades that read the image at 4x the fine frame's
   resolution (models without regions skip this). The confidence is the cascade's.

The detector's runtime settings are :class:`~facedt_usd.config.LandmarkConfig` keys
(``region_max_move``); what the model was trained with (frame, mean shape, patch sizes, crop)
is stored in the model file or fixed by its format version.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facedt_usd.errors import LandmarkError, UsageError
from facedt_usd.landmarks.detection import Detection
from facedt_usd.landmarks.features import grid_descriptor, local_descriptors, orientation_integrals
from facedt_usd.landmarks.ibug import mirror_points
from facedt_usd.landmarks.regions import Region, refine_regions
from facedt_usd.landmarks.warp import apply_affine, extent, invert_affine, similarity, warp_image

__all__ = ["SDMModel", "SDMDetector", "LinearStage", "DEFAULT_MODEL", "DEFAULT_STYLIZED",
           "FORMAT_VERSION", "CROP",
           "similarity", "fine_features", "coarse_features", "crop_transform", "nme"]

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "sdm68.npz"
#: the stylized cascade run when the human one refuses (``LandmarkConfig.stylized_fallback``)
DEFAULT_STYLIZED = Path(__file__).resolve().parent / "models" / "sdm68-stylized.npz"
#: coarse-stage crop side (px) and crop side / face extent: fixed by format version 1 (the coarse
#: stages of every model of this format were trained on this crop; the file does not store it)
CROP = 64
CONTEXT = 2.0


def nme(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean point error / outer-eye-corner distance (iBUG 36-45). (68, 2) each."""
    d = np.linalg.norm(truth[36] - truth[45])
    return float(np.linalg.norm(pred - truth, axis=1).mean() / max(d, 1e-9))


def crop_transform(shape: np.ndarray) -> np.ndarray:
    """(2, 3) axis-aligned map image -> coarse crop (CROP px) for the current shape (68, 2)."""
    c = 0.5 * (shape.min(axis=0) + shape.max(axis=0))
    side = CONTEXT * max(extent(shape), 4.0)
    s = CROP / side
    return np.array([[s, 0, CROP / 2 - 0.5 - s * c[0]], [0, s, CROP / 2 - 0.5 - s * c[1]]])


def coarse_features(image: np.ndarray, shape: np.ndarray):
    """Global descriptor of the context crop around ``shape`` (68, 2).

    Returns (features (D,) float32, transform (2, 3) image -> crop).
    """
    m = crop_transform(shape)
    crop = warp_image(image, m, CROP, prefilter=False)
    return grid_descriptor(crop), m


def fine_features(image: np.ndarray, shape: np.ndarray, mean_shape: np.ndarray, patch: float,
                  frame_size: int):
    """Local descriptors of ``shape`` (68, 2) in the similarity-normalised frame.

    ``frame_size`` is the side (px) of the square frame the mean shape lives in.
    Returns (features (68*128,) float32, transform (2, 3) image -> frame, shape in the frame).
    """
    m = similarity(shape, mean_shape)
    frame = warp_image(image, m, frame_size, prefilter=False)
    local = apply_affine(m, shape)
    integ = orientation_integrals(frame)
    return local_descriptors(integ, local, patch), m, local


@dataclass
class LinearStage:
    """Update = ((x - mu) @ C) @ B + b. mu (D,), C (D, r), B (r, out), b (out,)."""

    mu: np.ndarray
    C: np.ndarray
    B: np.ndarray
    b: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x (D,) or (N, D) -> (out,) or (N, out).

        One vector goes through ``einsum`` (single-threaded, no BLAS): a threaded BLAS
        matrix-vector product stalls for milliseconds when the cores are busy.
        """
        if np.ndim(x) == 1:
            h = np.einsum("i,ij->j", x - self.mu, self.C)
            return np.einsum("i,ij->j", h, self.B) + self.b
        return ((x - self.mu) @ self.C) @ self.B + self.b


@dataclass
class SDMModel:
    """Trained cascade (see module docstring)."""

    mean_shape: np.ndarray            # (68, 2) in the fine frame
    coarse: list                      # LinearStage, output: delta / crop side (136,)
    fine: list                        # LinearStage, output: delta in the frame (136,)
    patches: list                     # fine patch size per stage
    classifier: LinearStage           # output (1,): ~+1 face, ~-1 not a face
    hypotheses: np.ndarray            # (h, 3): face extent / box width, centre y offset / width
    calibration: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)   # how it was trained (JSON-able)
    frame: int = 160                  # fine frame side (px)
    regions: list = field(default_factory=list)  # regions.Region, run after the cascade
    sha256: str = ""                  # of the file it was loaded from ("" if built in memory)

    # ------------------------------------------------------------------ io
    def save(self, path) -> None:
        """Write the model (.npz). Same model, same bytes.

        ``pose_bin`` is a format-1 field of the pose-selected late stages, which were removed
        (docs/landmarks-detector.md): it is still written, with its old default, so the training
        command reproduces the shipped file byte for byte, and ignored on load.
        """
        arrays = {"format_version": np.array(FORMAT_VERSION), "mean_shape": self.mean_shape,
                  "patches": np.asarray(self.patches, np.float64),
                  "hypotheses": np.asarray(self.hypotheses, np.float64),
                  "frame": np.array(int(self.frame)),
                  "pose_bin": np.array(10.0),
                  "config": np.array(json.dumps({"config": self.config,
                                                 "calibration": self.calibration},
                                                sort_keys=True))}
        groups = [("coarse", self.coarse), ("fine", self.fine), ("cls", [self.classifier])]
        for r in self.regions:
            arrays[f"reg_{r.name}_meta"] = np.array(
                [float(r.scale), float(r.size), float(r.paired)] + [float(p) for p in r.patches])
            arrays[f"reg_{r.name}_idx"] = np.asarray(r.idx, np.int64)
            groups.append((f"reg_{r.name}_", r.stages))
        if self.regions:
            arrays["region_names"] = np.array(json.dumps([r.name for r in self.regions]))
        for name, stages in groups:
            arrays[f"{name}_n"] = np.array(len(stages))
            for i, st in enumerate(stages):
                arrays[f"{name}{i}_mu"] = st.mu.astype(np.float32)
                arrays[f"{name}{i}_C"] = st.C.astype(np.float16 if name == "fine"
                                                 else np.float32)
                arrays[f"{name}{i}_B"] = st.B.astype(np.float32)
                arrays[f"{name}{i}_b"] = st.b.astype(np.float32)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path) -> "SDMModel":
        """Read a model file; UsageError if it is missing or of another format."""
        path = Path(path)
        if not path.is_file():
            raise UsageError(f"SDM model file {str(path)!r} does not exist; pass an existing "
                             "file or retrain with `python -m facedt_train.train` from a "
                             "source checkout", prim=str(path))
        data = path.read_bytes()  # read once: hashed and parsed from memory
        digest = hashlib.sha256(data).hexdigest()
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            ver = int(z["format_version"]) if "format_version" in z else -1
            if ver != FORMAT_VERSION or "frame" not in z or "side_n" in z:
                why = (f"format {ver} is not the supported {FORMAT_VERSION}"
                       if ver != FORMAT_VERSION else
                       "it predates the stored frame size" if "frame" not in z else
                       "it has pose-selected late stages, which this version does not run")
                raise UsageError(f"SDM model {str(path)!r} cannot be used: {why}; retrain "
                                 "with `python -m facedt_train.train`", prim=str(path))

            def stages(name):
                return [LinearStage(z[f"{name}{i}_mu"], z[f"{name}{i}_C"].astype(np.float32),
                                    z[f"{name}{i}_B"], z[f"{name}{i}_b"])
                        for i in range(int(z[f"{name}_n"]))]

            meta = json.loads(str(z["config"]))
            regions = []
            for name in json.loads(str(z["region_names"])) if "region_names" in z else []:
                mt = z[f"reg_{name}_meta"]
                regions.append(Region(name=name, idx=z[f"reg_{name}_idx"], scale=float(mt[0]),
                                      size=int(mt[1]), paired=bool(mt[2]),
                                      patches=[float(p) for p in mt[3:]],
                                      stages=stages(f"reg_{name}_")))
            return cls(mean_shape=z["mean_shape"].astype(np.float64), coarse=stages("coarse"),
                       fine=stages("fine"), patches=[float(p) for p in z["patches"]],
                       classifier=stages("cls")[0], hypotheses=z["hypotheses"],
                       calibration=meta["calibration"], config=meta["config"],
                       frame=int(z["frame"]), regions=regions, sha256=digest)

    # ------------------------------------------------------------------ cascade
    def start_shapes(self, valid: np.ndarray) -> list:
        """Mean shape placed at each hypothesis on the silhouette box -> list of (68, 2)."""
        rows, cols = np.nonzero(valid)
        x0, x1, y0 = cols.min(), cols.max(), rows.min()
        w = max(float(x1 - x0 + 1), 4.0)
        unit = self.mean_shape - 0.5 * (self.mean_shape.min(0) + self.mean_shape.max(0))
        unit = unit / extent(self.mean_shape)
        out = []
        for ext, cy, cx in self.hypotheses:
            c = np.array([0.5 * (x0 + x1) + cx * w, y0 + cy * w])
            out.append(unit * (ext * w) + c)
        return out

    def run_coarse(self, image, shape):
        """The coarse stages from ``shape`` (68, 2) on ``image`` (H, W) uint8 -> (68, 2)."""
        for st in self.coarse:
            f, m = coarse_features(image, shape)
            local = apply_affine(m, shape) + st(f).reshape(68, 2) * CROP
            shape = apply_affine(invert_affine(m), local)
        return shape

    def fine_step(self, stage: LinearStage, k: int, image, shape):
        """One fine stage (patch ``patches[k]``) on ``shape`` (68, 2) -> (68, 2)."""
        f, m, local = fine_features(image, shape, self.mean_shape, self.patches[k], self.frame)
        return apply_affine(invert_affine(m), local + stage(f).reshape(68, 2))

    def run_fine(self, image, shape, start: int = 0, stop: int | None = None):
        """Fine stages ``start..stop-1`` from ``shape`` (68, 2) -> (68, 2)."""
        stop = len(self.fine) if stop is None else stop
        for k in range(start, stop):
            shape = self.fine_step(self.fine[k], k, image, shape)
        return shape

    def score(self, image, shape) -> float:
        """Face/non-face classifier on the last stage's descriptors of ``shape`` (68, 2)."""
        f, _, _ = fine_features(image, shape, self.mean_shape, self.patches[-1], self.frame)
        return float(self.classifier(f)[0])


class SDMDetector:
    """The built-in ``sdm`` detector (see the module docstring).

    model : SDMModel (the human cascade)
    config : LandmarkConfig or None (defaults); reads ``region_max_move`` and
        ``min_confidence`` (the fallback's trigger).
    use_regions : run a model's region stages (if it has any) on the final points; the
        region training turns them off to get the cascade's own result.
    fallback : SDMModel or None, the stylized cascade: run in the same image only when
        ``model``'s confidence is below ``config.min_confidence``; its result replaces the
        human one only if it reaches ``min_confidence`` itself (``details["cascade"] ==
        "stylized"``). A face the human cascade accepts is returned exactly as without it.
    """

    name = "sdm"

    def __init__(self, model: SDMModel, config=None, use_regions: bool = True,
                 fallback: SDMModel | None = None):
        from facedt_usd.config import LandmarkConfig

        self.model = model
        self.config = config if config is not None else LandmarkConfig()
        self.use_regions = bool(use_regions)
        self.fallback = fallback

    @classmethod
    def load(cls, path=None, config=None) -> "SDMDetector":
        """The detector of the model file ``path`` (None = the shipped model), with the
        stylized fallback of ``config`` (``stylized_fallback``, ``stylized_model``)."""
        from facedt_usd.config import LandmarkConfig

        cfg = config if config is not None else LandmarkConfig()
        fallback = None
        if cfg.stylized_fallback:
            fb = Path(cfg.stylized_model) if cfg.stylized_model else DEFAULT_STYLIZED
            if not fb.is_file():
                raise UsageError(f"stylized SDM model {str(fb)!r} does not exist; set "
                                 "landmarks.stylized_model to an existing file or "
                                 "landmarks.stylized_fallback to false", prim=str(fb))
            fallback = SDMModel.load(fb)
        return cls(SDMModel.load(DEFAULT_MODEL if path is None else path), cfg,
                   fallback=fallback)

    def _best(self, m: SDMModel, image, valid, only: int | None = None):
        """Run every start hypothesis of ``m`` (or only hypothesis ``only``) through its
        cascade.

        Hypotheses are compared by the classifier after the first fine stage; the best one
        finishes.
        Returns (shape (68, 2), classifier score, hypothesis index).
        """
        early = min(1, len(m.fine))
        best = None
        for h, start in enumerate(m.start_shapes(valid)):
            if only is not None and h != only:
                continue
            s = m.run_fine(image, m.run_coarse(image, start), 0, early)
            sc = m.score(image, s)
            if best is None or sc > best[1]:
                best = (s, sc, h)
        shape = m.run_fine(image, best[0], early)
        return shape, m.score(image, shape), best[2]

    @staticmethod
    def _inputs(image, valid):
        image = np.ascontiguousarray(image, dtype=np.uint8)
        valid = np.asarray(valid, dtype=bool)
        if image.ndim != 2 or image.shape != valid.shape:
            raise LandmarkError(f"detector needs a (H, W) grey image and mask of the same shape, "
                                f"got {image.shape} and {valid.shape}")
        if valid.sum() < 64:
            raise LandmarkError("the render covers almost no pixels: nothing to detect on")
        return image, valid

    def _cascade(self, m: SDMModel, image, valid, fimg, fval, t0, defer: bool = False):
        """Detection of cascade ``m`` (or, with ``defer``, see :meth:`_finish`)."""
        shape, sc, hyp = self._best(m, image, valid)
        fshape, fsc, _ = self._best(m, fimg, fval, only=hyp)
        return self._finish(m, image, fimg, shape, sc, fshape, fsc, {"hypothesis": int(hyp)},
                            t0, defer)

    def _choose(self, conf: float, complete, run_stylized, t0) -> Detection:
        """The human detection ``complete()`` (confidence ``conf``) if it reaches
        ``min_confidence`` (or there is no fallback), else the stylized detection
        ``run_stylized()`` if that does; else the human one."""
        threshold = self.config.min_confidence
        if self.fallback is None or conf >= threshold:
            return complete()
        alt = run_stylized()
        if alt.confidence < threshold:
            kept = complete()
            ms = round((time.perf_counter() - t0) * 1e3, 2)
            return Detection(points=kept.points, confidence=kept.confidence,
                             details=dict(kept.details, ms=ms,
                                          stylized_confidence=round(alt.confidence, 4)))
        ms = round((time.perf_counter() - t0) * 1e3, 2)
        return Detection(points=alt.points, confidence=alt.confidence,
                         details=dict(alt.details, ms=ms, cascade="stylized",
                                      human_confidence=round(conf, 4)))

    def detect(self, image: np.ndarray, valid: np.ndarray) -> Detection:
        """image (H, W) uint8, valid (H, W) bool -> Detection (68 points, confidence)."""
        t0 = time.perf_counter()
        image, valid = self._inputs(image, valid)
        fimg = np.ascontiguousarray(image[:, ::-1])
        fval = np.ascontiguousarray(valid[:, ::-1])
        conf, complete = self._cascade(self.model, image, valid, fimg, fval, t0, defer=True)
        return self._choose(conf, complete, lambda: self._cascade(self.fallback, image, valid,
                                                                  fimg, fval, t0), t0)

    def detect_seeded(self, image: np.ndarray, valid: np.ndarray, seeds: dict,
                      tolerance: float = 0.25) -> Detection:
        """Detection started from seed points instead of the silhouette hypotheses.

        seeds : {name: (x, y) pixel} with names of :data:`facedt_usd.landmarks.seeds.SEED_NAMES`
        (two or more). The mean shape is placed on them by the least-squares similarity of its
        own seed points (eye centroids, nose tip 30, mouth corners 48/54) and the fine stages
        run from there (the coarse stages, trained for far starts, are skipped); the mirrored
        run starts from the mirrored placement. If the result's seed points stray from the
        seeds by more than ``tolerance`` x the seeds' scale (mean), the placed mean shape is
        returned instead (``details["seed_fallback"]``: the face is unlike what the cascade
        learned, the seeds are trusted). Confidence as in :meth:`detect`; the stylized
        fallback runs from the same seeds when the human result is below ``min_confidence``.
        """
        t0 = time.perf_counter()
        image, valid = self._inputs(image, valid)
        fimg = np.ascontiguousarray(image[:, ::-1])
        human = self._seeded(self.model, image, fimg, seeds, tolerance, t0)
        return self._choose(human.confidence, lambda: human,
                            lambda: self._seeded(self.fallback, image, fimg, seeds, tolerance,
                                                 t0), t0)

    def _seeded(self, m: SDMModel, image, fimg, seeds, tolerance, t0) -> Detection:
        from facedt_usd.landmarks.seeds import seed_anchors, seed_error

        names = [n for n in seeds]
        src = seed_anchors(m.mean_shape, names)
        dst = np.array([seeds[n] for n in names], dtype=np.float64)
        start = apply_affine(similarity(src, dst), m.mean_shape)
        shape = m.run_fine(image, start)
        sc = m.score(image, shape)
        w = image.shape[1]
        fshape = m.run_fine(fimg, mirror_points(start, w))
        fsc = m.score(fimg, fshape)
        det = self._finish(m, image, fimg, shape, sc, fshape, fsc, {"seeded": names}, t0)
        err = seed_error(det.points, seeds)
        det.details["seed_error"] = round(err, 4)
        if err > tolerance:
            det.details["seed_fallback"] = True
            return Detection(points=start, confidence=det.confidence, details=det.details)
        return det

    def _finish(self, m: SDMModel, image, fimg, shape, sc, fshape, fsc, details,
                t0, defer: bool = False):
        """Spread, mirror agreement, averaging, region stages and confidence of a result
        ``shape`` (68, 2) of the cascade ``m`` (classifier ``sc``) and its mirrored run
        ``fshape`` (on ``fimg``, the flipped image; classifier ``fsc``) -> Detection.

        ``defer``: return ``(confidence, complete)`` instead, ``complete()`` giving the same
        Detection later (:meth:`_choose` calls it only if this result is kept: the region
        stages only move points, ~1 % of the eye distance, and a refused view whose stylized
        reading wins needs none of them).
        """
        cal = m.calibration
        # spread: re-run the later fine stages from perturbed starts
        c = shape.mean(axis=0)
        ext = extent(shape)
        runs = []
        for f, dx, dy in ((1.06, 0.03, -0.02), (0.94, -0.025, 0.03)):
            runs.append(m.run_fine(image, (shape - c) * f + c + np.array([dx, dy]) * ext,
                                   1))
        eye = max(np.linalg.norm(shape[36] - shape[45]), 1e-6)
        spread = float(np.mean([np.linalg.norm(r - shape, axis=1).mean() for r in runs]) / eye)
        # mirror agreement
        w = image.shape[1]
        back = mirror_points(fshape, w)
        mirror = float(np.linalg.norm(back - shape, axis=1).mean() / eye)
        direct = np.mean([shape] + runs, axis=0)
        points = 0.5 * (direct + back)
        s_cls = 0.5 * (sc + fsc)
        z = (s_cls - cal.get("cls_mid", 0.0)) / cal.get("cls_width", 0.15)
        p_cls = 1.0 / (1.0 + np.exp(-z))
        p_spread = float(np.exp(-((spread / cal.get("spread0", 0.05)) ** 2)))
        p_mirror = float(np.exp(-((mirror / cal.get("mirror0", 0.06)) ** 2)))
        conf = float(np.clip(p_cls * p_spread * p_mirror, 0.0, 1.0))

        def complete() -> Detection:
            pts = points
            regions = [r.name for r in m.regions] if self.use_regions else []
            skipped = []
            if regions:
                pts = refine_regions(m.regions, image, points, m.mean_shape, flipped=fimg,
                                     skipped=skipped, max_move=self.config.region_max_move)
            ms = (time.perf_counter() - t0) * 1e3
            out = dict(details, classifier=round(float(s_cls), 4),
                       spread=round(spread, 5),
                       mirror=round(mirror, 5), p_classifier=round(float(p_cls), 4),
                       p_spread=round(p_spread, 4), p_mirror=round(p_mirror, 4),
                       ms=round(ms, 2), model_version=FORMAT_VERSION,
                       model_sha256=m.sha256[:12], regions=regions,
                       regions_skipped=skipped)
            log.debug("sdm detection: %s", out)
            return Detection(points=pts, confidence=conf, details=out)

        return (conf, complete) if defer else complete()
