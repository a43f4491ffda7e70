"""iBUG-68 landmark groups and the subset that feeds the correspondence.

Indices follow the standard iBUG / Multi-PIE 68-point order. "Right" and "left" are the
subject's: the right eye (36-41) is on the image's left, at canonical -X.

The ``"inner"`` subset (46 points, the count the paper uses) drops the points whose definition
changes from one rig, mesh or detector to the next, so that they do not pull the correspondence:

* the jaw line 0-16: on a mask the jaw points sit on the silhouette border, and a point a few
  pixels inside maps to a cheek vertex 15-30 mm forward (FINDINGS.md); detectors disagree most
  there (definition, not failure);
* the brow tips 17 and 26: the temple end of the brow is where every rig draws its brow
  differently; the other eight brow points stay, on the brow ridge, so brow shapes keep markers;
* the outer mouth corners 48 and 54: on a mesh the outer and inner lip corners are the same
  commissure, and the inner corners 60/64 are the ones the eye/mouth correction snaps to the
  mouth loop's corners, so 48/54 would only add detector noise to the same place;
* the nose-ridge point 29: halfway between 28 and 30 on a ridge with no feature of its own; the
  ridge stays held by 27, 28 and 30. Dropping one midline point keeps the set left/right
  symmetric (9 midline points otherwise force an odd count).

``"all"`` keeps the 68.
"""

from __future__ import annotations

import numpy as np

from facedt_usd.errors import UsageError
from facedt_usd.landmarks.detector import MIRROR_68

__all__ = [
    "N_LANDMARKS", "JAW", "BROWS", "NOSE", "EYE_RIGHT", "EYE_LEFT", "MOUTH_OUTER", "MOUTH_INNER",
    "MIRROR", "INNER", "SUBSETS", "select", "mask",
]

N_LANDMARKS = 68
JAW = np.arange(0, 17, dtype=np.int64)
BROWS = np.arange(17, 27, dtype=np.int64)
NOSE = np.arange(27, 36, dtype=np.int64)
EYE_RIGHT = np.arange(36, 42, dtype=np.int64)
EYE_LEFT = np.arange(42, 48, dtype=np.int64)
MOUTH_OUTER = np.arange(48, 60, dtype=np.int64)
MOUTH_INNER = np.arange(60, 68, dtype=np.int64)

#: left/right permutation: point i of the mirrored face is point MIRROR[i] of the original
MIRROR = MIRROR_68.copy()
MIRROR.setflags(write=False)

_DROPPED_INNER = np.concatenate([JAW, [17, 26], [48, 54], [29]]).astype(np.int64)
#: the 46 landmarks used by default (sorted)
INNER = np.setdiff1d(np.arange(N_LANDMARKS, dtype=np.int64), _DROPPED_INNER)
INNER.setflags(write=False)

SUBSETS = {"inner": INNER, "all": np.arange(N_LANDMARKS, dtype=np.int64)}


def select(subset_name: str) -> np.ndarray:
    """Landmark indices of a named subset.

    subset_name : ``"inner"`` (46 points) or ``"all"`` (68) -> (k,) int64 sorted indices.

    Raises
    ------
    UsageError
        Unknown name.
    """
    if subset_name not in SUBSETS:
        raise UsageError(
            f"unknown landmark subset {subset_name!r}; use one of {', '.join(sorted(SUBSETS))}"
        )
    return SUBSETS[subset_name].copy()


def mask(subset_name: str) -> np.ndarray:
    """(68,) bool: True for the landmarks of ``subset_name``."""
    m = np.zeros(N_LANDMARKS, dtype=bool)
    m[select(subset_name)] = True
    return m
