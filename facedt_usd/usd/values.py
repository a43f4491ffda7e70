"""Attribute values read the way every stage of the USD layer reads them (pxr).

``points`` at the default time, else at the first time sample: some DCC exports write a
mesh's points at frame 1 only, and the reader, the author and the output checks must agree on
which points are the rest pose.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd

__all__ = ["points_at_default"]


def points_at_default(attr) -> np.ndarray | None:
    """(n, 3) float64 points of a ``points`` attribute at the default time, else at its first
    time sample, else None."""
    value = attr.Get(Usd.TimeCode.Default())
    if value is None:
        samples = attr.GetTimeSamples()
        if samples:
            value = attr.Get(samples[0])
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(-1, 3)
