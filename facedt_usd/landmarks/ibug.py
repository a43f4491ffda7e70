"""The iBUG-68 tables: point groups, the left/right mirror permutation, the named subsets.

The one home of these tables (the detector, its region stages, the correction, the training and
the benchmarks all read them here). Indices follow the standard iBUG / Multi-PIE 68-point
order. "Right" and "left" are the subject's: the right eye (36-41) is on the image's left, at
canonical -X.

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

__all__ = [
    "N_LANDMARKS", "JAW", "BROWS", "NOSE", "EYE_RIGHT", "EYE_LEFT", "MOUTH_OUTER", "MOUTH_INNER",
    "MIRROR", "mirror_points", "INNER", "SUBSETS", "select", "mask",
]

N_LANDMARKS = 68
JAW = np.arange(0, 17, dtype=np.int64)
BROWS = np.arange(17, 27, dtype=np.int64)
NOSE = np.arange(27, 36, dtype=np.int64)
EYE_RIGHT = np.arange(36, 42, dtype=np.int64)
EYE_LEFT = np.arange(42, 48, dtype=np.int64)
MOUTH_OUTER = np.arange(48, 60, dtype=np.int64)
MOUTH_INNER = np.arange(60, 68, dtype=np.int64)

#: left/right permutation: point i of a mirrored face is point MIRROR[i] of the original
MIRROR = np.array(
    list(range(16, -1, -1))  # jaw 0..16
    + list(range(26, 16, -1))  # brows 17..26
    + [27, 28, 29, 30]  # nose bridge
    + [35, 34, 33, 32, 31]  # nostrils
    + [45, 44, 43, 42, 47, 46]  # right eye <- left eye
    + [39, 38, 37, 36, 41, 40]  # left eye <- right eye
    + [54, 53, 52, 51, 50, 49, 48]  # outer lip top
    + [59, 58, 57, 56, 55]  # outer lip bottom
    + [64, 63, 62, 61, 60]  # inner lip top
    + [67, 66, 65],  # inner lip bottom
    dtype=np.int64,
)
MIRROR.setflags(write=False)


def mirror_points(points: np.ndarray, width: int) -> np.ndarray:
    """Mirror 68 points found on a horizontally flipped image back onto the original.

    points : (68, 2) or (k, 68, 2) float, x = col on the flipped image; width : image width
    (px), a scalar or broadcastable to ``points[..., 0]`` -> same shape, x on the original
    image, iBUG order restored.
    """
    p = np.array(points, dtype=np.float64)
    p[..., 0] = (width - 1) - p[..., 0]
    return p[..., MIRROR, :]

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
