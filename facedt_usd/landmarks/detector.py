"""Landmark detector protocol and registry.

A detector takes the grey render and its coverage mask and returns 68 iBUG points with a
confidence. Built-ins: ``sdm`` (the project's cascaded regression, model shipped in
``landmarks/models/sdm68.npz``) and, when ``cv2.face`` exists, ``lbf`` (OpenCV's FacemarkLBF with a
user-supplied model file). Third-party detectors register through the entry-point group
``facedt_usd.detectors``: the entry point loads a factory ``factory(model_path: str) -> Detector``.
"""

from __future__ import annotations

import logging
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

from facedt_usd.errors import LandmarkError, UsageError
from facedt_usd.landmarks.detection import Detection, Detector

__all__ = [
    "Detection",
    "Detector",
    "register_detector",
    "get_detector",
    "available_detectors",
    "ENTRY_POINT_GROUP",
]

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "facedt_usd.detectors"

_FACTORIES: dict[str, Callable[..., Detector]] = {}
_TAKES_CONFIG: set[str] = set()  # factories called as factory(model_path, LandmarkConfig)
_ENTRY_POINTS_LOADED = False


def register_detector(name: str, factory: Callable[..., Detector],
                      takes_config: bool = False) -> None:
    """Register ``factory(model_path) -> Detector`` under ``name`` (replaces an existing one).

    ``takes_config``: the factory is called as ``factory(model_path, config)`` with the run's
    :class:`~facedt_usd.config.LandmarkConfig` (or None), for detectors with config keys.
    """
    if not name or not isinstance(name, str):
        raise UsageError(f"detector name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise UsageError(f"detector factory for {name!r} is not callable")
    _FACTORIES[name] = factory
    if takes_config:
        _TAKES_CONFIG.add(name)
    else:
        _TAKES_CONFIG.discard(name)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    try:
        eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception as exc:  # broken metadata must not break the built-ins
        log.warning("cannot read entry points %s: %s", ENTRY_POINT_GROUP, exc)
        return
    for ep in sorted(eps, key=lambda e: e.name):
        if ep.name in _FACTORIES:
            continue
        try:
            _FACTORIES[ep.name] = ep.load()
        except Exception as exc:
            log.warning("detector entry point %r (%s) failed to load: %s", ep.name, ep.value, exc)


def available_detectors() -> list[str]:
    """Sorted names of the registered detectors (built-ins and entry points)."""
    _load_entry_points()
    return sorted(_FACTORIES)


def get_detector(name: str = "sdm", model: str = "", config=None) -> Detector:
    """Instantiate the detector ``name`` with ``model`` (a path; "" = the detector's default).

    ``config`` (a :class:`~facedt_usd.config.LandmarkConfig`, None = defaults) reaches the
    detectors registered with ``takes_config`` (the built-in ``sdm``).

    Raises
    ------
    UsageError
        Unknown name (the message lists the available ones) or an unusable model file.
    """
    _load_entry_points()
    if name not in _FACTORIES:
        raise UsageError(
            f"unknown landmark detector {name!r}; available: {', '.join(available_detectors())}"
        )
    if name in _TAKES_CONFIG:
        return _FACTORIES[name](model, config)
    return _FACTORIES[name](model)


# ----------------------------------------------------------------------------- built-ins


def _sdm_factory(model: str = "", config=None) -> Detector:
    from facedt_usd.landmarks.sdm import SDMDetector

    return SDMDetector.load(model or None, config)


class LBFDetector:
    """OpenCV FacemarkLBF (``cv2.face.createFacemarkLBF``) with a user-supplied model file.

    The face box is taken from the coverage mask's bounding box (the upper part, where the face
    is, for tall silhouettes). Confidence is not available from LBF: a fixed 0.5 is reported.
    """

    name = "lbf"

    def __init__(self, model: str):
        import cv2

        if not model:
            raise UsageError(
                "the 'lbf' detector needs a model file: download lbfmodel.yaml (e.g. from "
                "https://github.com/kurnianggoro/GSOC2017/blob/master/data/lbfmodel.yaml) and "
                "pass it with the detector model option"
            )
        path = Path(model)
        if not path.is_file():
            raise UsageError(f"LBF model file {model!r} does not exist", prim=str(model))
        self._facemark = cv2.face.createFacemarkLBF()
        try:
            self._facemark.loadModel(str(path))
        except cv2.error as exc:
            raise UsageError(f"cannot load LBF model: {exc}", prim=str(model)) from exc

    def detect(self, image: np.ndarray, valid: np.ndarray) -> Detection:
        rows, cols = np.nonzero(valid)
        if len(rows) == 0:
            raise LandmarkError("empty render: nothing to detect landmarks on")
        x0, x1, y0, y1 = cols.min(), cols.max(), rows.min(), rows.max()
        side = min(x1 - x0, y1 - y0)
        box = np.array([[x0, y0, x1 - x0 + 1, min(y1 - y0 + 1, int(side * 1.1) + 1)]], np.int32)
        ok, shapes = self._facemark.fit(np.ascontiguousarray(image), box)
        if not ok or len(shapes) == 0:
            raise LandmarkError("FacemarkLBF found no landmarks")
        pts = np.asarray(shapes[0], dtype=np.float64).reshape(68, 2)
        return Detection(points=pts, confidence=0.5, details={"box": box[0].tolist()})


register_detector("sdm", _sdm_factory, takes_config=True)
try:  # pragma: no cover - depends on the OpenCV build
    import cv2 as _cv2

    if hasattr(_cv2, "face") and hasattr(_cv2.face, "createFacemarkLBF"):
        register_detector("lbf", LBFDetector)
except ImportError:  # pragma: no cover
    pass
