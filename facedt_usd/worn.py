"""Pieces worn on a face, not part of it: glasses' lenses and rims, a visor.

A face mesh is made of pieces (connected components): the skin, and eyeballs, teeth, lashes,
brows, pupils... Each of those touches the skin or a piece that does (an eyeball sits in its
socket, a pupil on its eyeball, a brow strip lies on the brow). A lens held in front of an eye
touches nothing of the face: it hangs on its rims, and the rims on the nose and the ears, often
with a gap. Such a piece must not be taken for the face: a landmark lifted onto it lies a lens'
distance in front of the lid, and a closed lens hides the lid margins the contacts look for
(docs/landmarks.md "Worn pieces"). Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np

from facedt_usd.geometry import closest_points_on_mesh, triangle_normals

__all__ = ["worn_pieces", "eye_distance"]


def worn_pieces(points: np.ndarray, triangles: np.ndarray, components: np.ndarray,
                skin: np.ndarray, touch: float, lying: float) -> np.ndarray:
    """(c,) bool per component: worn, i.e. drawn but attached to nothing of the face.

    points (n, 3); triangles (t, 3); components (n,) int64 the component of every vertex (c
    components); skin (c,) bool the skin's components; ``touch`` and ``lying``: distances in
    the points' units. A piece is attached when one of its vertices lies within ``touch`` of
    the skin (a tongue, an eyeball in its socket), or when at least half of its area lies
    within ``lying`` of the skin or of a piece attached to it (a pupil on a cartoon eyeball,
    teeth in their gums, a brow strip or an ear modelled a few millimetres off the skin, a
    highlight in front of an iris). The pieces left are worn: a lens held in front of an eye
    lies a lens' distance from the face over most of its area; its rim touches only the arm
    that rests on an ear, at a hinge. Components without triangles (loose points) are never
    worn.
    """
    comp = np.asarray(components, dtype=np.int64)
    n_comp = int(comp.max()) + 1 if len(comp) else 0
    tris = np.asarray(triangles, dtype=np.int64)
    tri_comp = comp[tris[:, 0]]
    drawn = np.bincount(tri_comp, minlength=n_comp) > 0
    attached = np.zeros(n_comp, dtype=bool)
    attached[np.asarray(skin, dtype=bool)] = True
    left = drawn & ~attached
    if not attached.any() or not (touch > 0 and lying > 0) or not left.any():
        return np.zeros(n_comp, dtype=bool)
    # touching the skin itself (not a chain: a rim touches the arm that rests on an ear)
    query = np.flatnonzero(left[comp])
    near = np.isfinite(_distance(points, tris[attached[tri_comp]], points[query], touch))
    attached[comp[query[near]]] = True
    left &= ~attached
    area = np.linalg.norm(triangle_normals(points, tris, normalize=False), axis=1)
    while left.any():  # lying on the skin or on a piece attached to it
        rows = np.flatnonzero(left[tri_comp])
        close = np.isfinite(_distance(points, tris[attached[tri_comp]],
                                      points[tris[rows]].mean(axis=1), lying))
        on = np.bincount(tri_comp[rows], weights=area[rows] * close, minlength=n_comp)
        whole = np.bincount(tri_comp[rows], weights=area[rows], minlength=n_comp)
        new = left & (on >= 0.5 * np.maximum(whole, 1e-300))
        if not new.any():
            break
        attached |= new
        left &= ~new
    return left


def _distance(points, surface, query, gap):
    """(q,) distance of every query point to the ``surface`` triangles, inf beyond ``gap``."""
    return closest_points_on_mesh(query, None, points, surface,
                                  triangle_normals(points, surface), max_distance=float(gap))[2]


def eye_distance(eye_right: np.ndarray, eye_left: np.ndarray) -> float:
    """Distance between the centres of two eyes' points ((6, d) each, d = 2 or 3; rows with a
    NaN are left out); NaN when an eye has no point."""
    a, b = (np.asarray(e, dtype=np.float64) for e in (eye_right, eye_left))
    a, b = a[np.isfinite(a).all(axis=1)], b[np.isfinite(b).all(axis=1)]
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return float(np.linalg.norm(a.mean(axis=0) - b.mean(axis=0)))
