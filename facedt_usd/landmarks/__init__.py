"""Landmark stage: 68-point detection on renders, refinement and mapping to vertices.

This package's ``__init__`` stays light: it re-exports the detector API only. The built-in SDM
detector is imported lazily by :func:`get_detector`. The iBUG tables (groups, mirror
permutation, subsets) are in :mod:`facedt_usd.landmarks.ibug`. Training lives outside the
installed package, in the repository's ``facedt_train/``.
"""

from facedt_usd.landmarks.detector import (
    Detection,
    Detector,
    available_detectors,
    get_detector,
    register_detector,
)

__all__ = [
    "Detection",
    "Detector",
    "available_detectors",
    "get_detector",
    "register_detector",
]
