"""Pure-numpy evaluation of UsdSkel blend shapes (Pixar's weight and inbetween semantics).

Used to check our reading of a stage against Pixar's baked baselines and to compute what the
authored shapes must evaluate to. No pxr here (it only lives in ``facedt_usd.usd`` because it
serves that layer).

Semantics (UsdSkelBlendShapeQuery): a shape with inbetweens is a piecewise-linear curve through
the sub-shapes sorted by weight, including the implicit rest shape (weight 0, zero offsets) and
the primary shape (weight 1). A weight between two sub-shapes interpolates them; a weight outside
the range extrapolates the first or last segment. Without inbetweens this is ``w * offsets``.
"""

from __future__ import annotations

import numpy as np

from facedt_usd.job import BlendShapeData

__all__ = ["sub_shape_weights", "shape_offsets_at", "evaluate_points"]


def sub_shape_weights(weight: float, inbetween_weights) -> list[tuple[int, float]]:
    """Weights of the sub-shapes a blend shape weight resolves to.

    Parameters
    ----------
    weight : float
    inbetween_weights : sequence of float
        The inbetweens' weights (any order; 0 and 1 are not allowed).

    Returns
    -------
    list of (sub-shape, weight): sub-shape -1 is the primary shape, i >= 0 the i-th inbetween
    (the rest shape contributes nothing and is left out).
    """
    w = float(weight)
    ib = [float(x) for x in inbetween_weights]
    if not ib:
        return [(-1, w)] if w != 0.0 else []
    # sorted sub-shapes: (weight, id); id None = rest shape
    subs = sorted([(0.0, None), (1.0, -1)] + [(x, i) for i, x in enumerate(ib)],
                  key=lambda t: t[0])
    ws = [s[0] for s in subs]
    if w <= ws[0]:
        lo, hi = 0, 1
    elif w >= ws[-1]:
        lo, hi = len(subs) - 2, len(subs) - 1
    else:
        hi = next(k for k in range(1, len(ws)) if ws[k] >= w)
        lo = hi - 1
    w_lo, w_hi = ws[lo], ws[hi]
    t = (w - w_lo) / (w_hi - w_lo)
    out = []
    for sub, f in ((subs[lo][1], 1.0 - t), (subs[hi][1], t)):
        if sub is not None and f != 0.0:
            out.append((sub, f))
    return out


def shape_offsets_at(shape: BlendShapeData, weight: float) -> np.ndarray:
    """Dense offsets of one blend shape at ``weight``.

    Returns
    -------
    (n, 3) float64
    """
    total = np.zeros_like(np.asarray(shape.offsets, dtype=np.float64))
    for sub, f in sub_shape_weights(weight, [ib.weight for ib in shape.inbetweens]):
        off = shape.offsets if sub == -1 else shape.inbetweens[sub].offsets
        total += f * np.asarray(off, dtype=np.float64)
    return total


def evaluate_points(rest_points: np.ndarray, shapes, weights) -> np.ndarray:
    """Rest points plus every shape's offsets at its weight.

    Parameters
    ----------
    rest_points : (n, 3) float
    shapes : sequence of BlendShapeData
    weights : (len(shapes),) float

    Returns
    -------
    (n, 3) float64
    """
    pts = np.array(rest_points, dtype=np.float64, copy=True)
    weights = np.asarray(weights, dtype=np.float64).ravel()
    if weights.size != len(shapes):
        raise ValueError(f"{weights.size} weights for {len(shapes)} shapes")
    for shape, w in zip(shapes, weights):
        if w != 0.0:
            pts += shape_offsets_at(shape, w)
    return pts
