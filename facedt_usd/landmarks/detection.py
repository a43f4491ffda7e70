"""What a landmark detector returns and the protocol it follows (no dependencies on detectors).

Kept apart from the registry (:mod:`detector`), which imports the built-in detectors, so that a
detector module can import these types without an import circle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Detection", "Detector"]


@dataclass(frozen=True, eq=False)
class Detection:
    """68 landmarks found on one image.

    points : (68, 2) float64
        x = column, y = row, iBUG 68 order.
    confidence : float
        In [0, 1]; higher = more trustworthy.
    details : dict
        The detector's own JSON-able figures (per-start spread, mirror agreement, residual...),
        reported as they are; their keys are the detector's business, the pipeline reads none.
    """

    points: np.ndarray
    confidence: float
    details: dict = field(default_factory=dict)


@runtime_checkable
class Detector(Protocol):
    """What the pipeline needs from a landmark detector."""

    name: str

    def detect(self, image: np.ndarray, valid: np.ndarray) -> Detection:
        """image : (H, W) uint8, valid : (H, W) bool -> Detection."""
        ...
