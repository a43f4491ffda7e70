"""Values read the way every stage of the USD layer reads them (pxr).

``points`` at the default time, else at the first time sample: some DCC exports write a
mesh's points at frame 1 only, and the reader, the author and the output checks must agree on
which points are the rest pose. The SkelAnimation that drives a mesh's blend shapes, found
alike by the reader (a target's own channels), the author (the source's weights) and the
checks (our channels). The instance a prim lies in, found alike by the input rule that warns
of it and the author that makes it editable.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdSkel

__all__ = ["points_at_default", "inherited_animation", "enclosing_instance"]


def points_at_default(attr) -> np.ndarray | None:
    """(n, 3) float64 points of a ``points`` attribute at the default time, else at its first
    time sample, else None."""
    value = attr.Get(Usd.TimeCode.Default())
    if value is None:
        samples = attr.GetTimeSamples()
        if samples:
            value = attr.Get(samples[0])
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(-1, 3)


def inherited_animation(prim):
    """The ``UsdSkel.Animation`` driving a mesh prim's blend shapes (the animation source of
    its inherited skeleton), or None when there is no skeleton or no animation."""
    skel = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    if not skel:
        return None
    source = UsdSkel.BindingAPI(skel.GetPrim()).GetInheritedAnimationSource()
    return UsdSkel.Animation(source) if source and source.IsA(UsdSkel.Animation) else None


def enclosing_instance(prim):
    """The outermost instance prim (``instanceable``, not itself inside an instance) that an
    instance proxy ``prim`` lies in, or None for a prim outside instances."""
    found = None
    p = prim
    while p and not p.IsPseudoRoot():
        if p.IsInstance() and not p.IsInstanceProxy():
            found = p
        p = p.GetParent()
    return found if prim.IsInstanceProxy() else None
