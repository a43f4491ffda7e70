"""Landmark stage: 68-point detection on renders, refinement and mapping to vertices.

This package's ``__init__`` stays light: it re-exports the detector API only. The built-in SDM
detector is imported lazily by :func:`get_detector`.
"""

from facedt_usd.landmarks.detector import (
    MIRROR_68,
    Detection,
    Detector,
    available_detectors,
    get_detector,
    mirror_points,
    register_detector,
)

__all__ = [
    "MIRROR_68",
    "Detection",
    "Detector",
    "available_detectors",
    "get_detector",
    "mirror_points",
    "register_detector",
]
